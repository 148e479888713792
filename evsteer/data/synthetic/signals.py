"""CAN-bus (OpenXC) vehicle signals of a synthetic drive, on the host clock like the real recorder logged them.

Fast signals come at ~10 Hz with a few ms of bus jitter, GPS at ~1 Hz. Names and units follow DDD17; the
steering wheel angle is + for left (counter-clockwise) turns. The recorder keeps only whole 128-row blocks of a
signal, so each one is logged on past the end of the drive (the car's final state held) until its samples fill
whole blocks: none of the drive's samples is lost.
"""

from __future__ import annotations

import math

import numpy as np

from evsteer.data.ddd17 import ClockModel
from evsteer.data.ddd17.caer import CHUNK_ROWS
from evsteer.data.synthetic.vehicle import DriverParams, Trajectory

ORIGIN_LAT, ORIGIN_LON = 47.3769, 8.5417  # deg, where the synthetic world's (0, 0) lies
EARTH_M_PER_DEG = 111_320.0


def _sample_times(seconds: float, rate_hz: float, rng: np.random.Generator) -> np.ndarray:
    """Sample times (s) from 0 with a random phase, on past ``seconds`` to a whole number of 128-sample blocks."""
    period = 1.0 / rate_hz
    phase = rng.uniform(0, period)
    in_drive = max(1, math.ceil((seconds - phase) / period))
    n = -(-in_drive // CHUNK_ROWS) * CHUNK_ROWS
    t = np.arange(n) * period + phase + rng.uniform(-0.004, 0.004, n)
    return np.sort(np.clip(t, 0, None))


def vehicle_signals(
    traj: Trajectory,
    seconds: float,
    device_start_us: int,
    clock: ClockModel,
    headlamps: bool,
    rng: np.random.Generator,
    driver: DriverParams | None = None,
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """name -> (host µs, value) for the recording's CAN signals (``driver``: default ``DriverParams()``).

    Each signal runs on past ``seconds`` to whole 128-sample blocks (holding the drive's last state), so that the
    recorder's trimming leaves every sample of the drive.
    """
    driver = DriverParams() if driver is None else driver

    def host(t: np.ndarray) -> np.ndarray:
        return clock.to_host(device_start_us + np.rint(t * 1e6).astype(np.int64))

    fast = _sample_times(seconds, 10.0, rng)
    slow = _sample_times(seconds, 1.0, rng)
    v = np.interp(fast, traj.t, traj.v)
    accel = np.interp(fast, traj.t, traj.accel)
    delta = np.interp(fast, traj.t, traj.delta)
    pedal = np.where(accel > -0.3, np.clip(12.0 + 55.0 * accel / driver.accel, 0, 100), 0.0) * (v > 0.05)
    brake = ((accel < -0.5) | (v < 0.05)).astype(float)
    x, y = np.interp(slow, traj.t, traj.x), np.interp(slow, traj.t, traj.y)
    lat = ORIGIN_LAT + y / EARTH_M_PER_DEG
    lon = ORIGIN_LON + x / (EARTH_M_PER_DEG * np.cos(np.radians(ORIGIN_LAT)))
    h_fast, h_slow = host(fast), host(slow)
    return {
        "steering_wheel_angle": (h_fast, np.round(np.degrees(delta) * traj.steering_ratio, 1)),
        "vehicle_speed": (h_fast, np.round(v * 3.6, 2)),
        "accelerator_pedal_position": (h_fast, np.round(pedal, 1)),
        "brake_pedal_status": (h_fast, brake),
        "lateral_acceleration": (h_fast, v**2 * np.tan(delta) / driver.wheelbase),
        "longitudinal_acceleration": (h_fast, accel),
        "headlamp_status": (h_slow, np.full(len(slow), float(headlamps))),
        "latitude": (h_slow, lat),
        "longitude": (h_slow, lon),
    }
