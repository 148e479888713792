"""The car: kinematic bicycle model driven by a pure-pursuit driver with human-like lag and noise.

The driver keeps its lane (changing lanes where the road says so), slows for curves (lateral acceleration limit)
and comes to full stops at the road's traffic lights, waits, and pulls away again; so the speed and steering
signals look like real driving.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evsteer.data.synthetic.road import DS, Road

SIM_HZ = 100.0


@dataclass(frozen=True)
class DriverParams:
    """Vehicle and driver constants (SI units unless the name says otherwise)."""

    wheelbase: float = 2.7  # m
    steering_ratio: float = 15.0  # steering wheel angle / front wheel angle
    lookahead_s: float = 1.0  # pure-pursuit look-ahead time
    lookahead_min: float = 5.0  # m
    lag_s: float = 0.25  # first-order lag of the driver's hands
    steer_noise: float = 0.0015  # rad, std of the front-wheel noise (slow, Ornstein-Uhlenbeck)
    lat_accel: float = 2.2  # m/s^2, comfortable lateral acceleration in curves
    accel: float = 1.6  # m/s^2, pulling away
    decel: float = 2.2  # m/s^2, braking for stops and curves
    stop_wait: tuple[float, float] = (3.0, 8.0)  # s standing at a stop


@dataclass
class Trajectory:
    """Vehicle state sampled at ``SIM_HZ`` from t = 0."""

    t: np.ndarray  # s
    x: np.ndarray  # m, rear axle in world frame
    y: np.ndarray
    psi: np.ndarray  # heading rad
    v: np.ndarray  # m/s
    accel: np.ndarray  # m/s^2
    delta: np.ndarray  # front wheel angle rad, + = left
    station: np.ndarray  # arc length of the nearest road sample, m
    steering_ratio: float

    @property
    def steering_wheel_deg(self) -> np.ndarray:
        return np.degrees(self.delta) * self.steering_ratio

    def at(self, t: float | np.ndarray) -> dict[str, np.ndarray]:
        """State interpolated at time(s) ``t`` (heading unwrapped, so interpolation is safe)."""
        return {name: np.interp(t, self.t, getattr(self, name)) for name in ("x", "y", "psi", "v", "station")}


def speed_limits(road: Road, params: DriverParams) -> np.ndarray:
    """Highest speed per road sample that lets the driver brake in time for every curve ahead (m/s)."""
    v = np.minimum(road.cruise_kmh / 3.6, np.sqrt(params.lat_accel / np.maximum(np.abs(road.k), 1e-6)))
    for i in range(len(v) - 2, -1, -1):  # backward pass: braking distance
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2 * params.decel * DS))
    return v


def drive(
    road: Road,
    seconds: float,
    rng: np.random.Generator,
    params: DriverParams = DriverParams(),
    speed_kmh: float | None = None,
) -> Trajectory:
    """Simulate the car along ``road`` for ``seconds``; ``speed_kmh`` fixes the speed (and skips stops)."""
    n = int(round(seconds * SIM_HZ)) + 1
    dt = 1.0 / SIM_HZ
    v_lim = speed_limits(road, params)
    lane_x, lane_y = road.offset_point(road.s, road.lane)
    out = np.zeros((8, n))
    x, y, psi = lane_x[0], lane_y[0], road.theta[0]
    v = v_lim[0] if speed_kmh is None else speed_kmh / 3.6
    delta, noise, i_near = 0.0, 0.0, 0
    stops = list(road.stops) if speed_kmh is None else []
    wait = 0.0
    accel = 0.0
    for j in range(n):
        window = slice(i_near, min(i_near + 80, len(road.s)))
        i_near = window.start + int(np.argmin((lane_x[window] - x) ** 2 + (lane_y[window] - y) ** 2))
        s = road.s[i_near]
        out[:, j] = (j * dt, x, y, psi, v, accel, delta, s)
        lookahead = max(params.lookahead_min, params.lookahead_s * v)
        i_target = min(road.index(s + lookahead), len(road.s) - 1)
        dx, dy = lane_x[i_target] - x, lane_y[i_target] - y
        alpha = np.arctan2(dy, dx) - psi
        dist = max(np.hypot(dx, dy), 1.0)
        delta_cmd = np.arctan(2 * params.wheelbase * np.sin(alpha) / dist)
        noise += -noise * dt / 2.0 + params.steer_noise * np.sqrt(2 * dt / 2.0) * rng.standard_normal()
        delta += (delta_cmd + noise - delta) * dt / params.lag_s
        if speed_kmh is None:
            while stops and stops[0] < s - 1.0:
                stops.pop(0)
            accel = float(np.clip((v_lim[i_near] - v) / 0.8, -params.decel * 1.3, params.accel))
            if stops:
                gap = stops[0] - s
                braking = v * v / (2 * max(gap - 1.5, 0.05))  # deceleration that stops the car at the line
                if braking > 0.6 * params.decel:
                    accel = min(accel, -braking)
                if gap < 3.0 and v < 0.5:  # standing at the stop line
                    if wait <= 0:
                        wait = rng.uniform(*params.stop_wait)
                    wait -= dt
                    accel = -v / dt
                    if wait <= 0:
                        stops.pop(0)
            v = max(v + accel * dt, 0.0)
        x += v * np.cos(psi) * dt
        y += v * np.sin(psi) * dt
        psi += v / params.wheelbase * np.tan(delta) * dt
    t, x, y, psi, v, a, d, s = out
    return Trajectory(t=t, x=x, y=y, psi=psi, v=v, accel=a, delta=d, station=s, steering_ratio=params.steering_ratio)


def body_pitch(
    t: np.ndarray,
    v: np.ndarray,
    rng: np.random.Generator,
    std_deg: float,
    hz: float,
    damping: float = 0.3,
    ref_mps: float = 50 / 3.6,
) -> np.ndarray:
    """Pitch of the car body (deg, nose up) at times ``t``: the suspension's pitch mode (a damped oscillator at
    ``hz``) driven by road unevenness, with a standard deviation of ``std_deg`` at ``ref_mps`` that grows with the
    square root of the speed (none standing still). The camera pitches with the body, so every horizontal edge,
    lane markings and road borders included, keeps making events, as on real roads."""
    if std_deg <= 0 or len(t) < 2:
        return np.zeros(len(t))
    dt = float(t[1] - t[0])
    w = 2 * np.pi * hz
    drive = rng.standard_normal(len(t)) * np.sqrt(np.maximum(v, 0.0) / ref_mps)
    angle, rate = 0.0, 0.0
    out = np.empty(len(t))
    for i, force in enumerate(drive):  # semi-implicit Euler, stable for w dt << 1
        rate += (-2 * damping * w * rate - w * w * angle) * dt + force * np.sqrt(dt)
        angle += rate * dt
        out[i] = angle
    # stationary std of this oscillator for unit white noise: 1 / (2 sqrt(damping w^3))
    return out * std_deg * 2 * np.sqrt(damping * w**3)
