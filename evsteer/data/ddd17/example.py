"""A small recording with known content (a bar sweeping across the sensor), for trying the reader and for tests.

The device clock starts half the duration before a 2^31 µs wrap, so every example exercises wrap unwrapping. As the
recorder did, the writer keeps whole 128-row blocks only: the last packets (under 128) are lost, and the signals are
logged on past the events until they fill whole blocks, so that they cover every event written.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from evsteer.data.ddd17 import caer
from evsteer.data.ddd17.caer import CHUNK_ROWS, EVENT_DTYPE
from evsteer.data.ddd17.clock import ClockModel
from evsteer.data.ddd17.writer import write_recording


def example_events(seconds: float, rate_hz: float, t_start_us: int, rng: np.random.Generator) -> np.ndarray:
    """Events of a bright bar moving right at one sensor width per second: ON at its front, OFF at its back."""
    n = int(seconds * rate_hz)
    t = np.sort(rng.integers(t_start_us, t_start_us + int(seconds * 1e6), n))
    front = ((t - t_start_us) * caer.WIDTH // 1_000_000) % caer.WIDTH
    on = rng.random(n) < 0.5
    ev = np.empty(n, EVENT_DTYPE)
    ev["t"] = t
    ev["x"] = np.where(on, front, (front - 20) % caer.WIDTH)
    ev["y"] = rng.integers(0, caer.HEIGHT, n)
    ev["p"] = on
    return ev


def example_frames(seconds: float, fps: float, t_start_us: int) -> tuple[np.ndarray, np.ndarray]:
    """Frames of the same bar: (N, 4) device times [start frame, end frame, start exposure, end exposure], images."""
    period = int(1e6 / fps)
    ends = np.arange(t_start_us + period, t_start_us + int(seconds * 1e6) + 1, period, dtype=np.int64)
    times = np.stack([ends - period, ends, ends - period // 2, ends], axis=1)
    images = np.full((len(ends), caer.HEIGHT, caer.WIDTH), 8_000, np.uint16)
    for i, end in enumerate(ends):
        front = int((end - t_start_us) * caer.WIDTH // 1_000_000) % caer.WIDTH
        images[i, :, max(front - 20, 0) : front] = 50_000
    return times, images


def write_example_recording(
    path: str | os.PathLike,
    seconds: float = 4.0,
    rate_hz: float = 200_000,
    fps: float = 20.0,
    seed: int = 0,
    clock: ClockModel = ClockModel(drift_ppm=20.0),
) -> Path:
    """Write the example: events, frames, steering_wheel_angle (±30 deg sine, 10 Hz) and vehicle_speed (km/h)."""
    rng = np.random.default_rng(seed)
    t_start = (1 << caer.TS_BITS) - int(seconds * 5e5)
    times, images = example_frames(seconds, fps, t_start)
    n_signal = -(-math.ceil(seconds * 10) // CHUNK_ROWS) * CHUNK_ROWS
    signal_device = t_start + 100_000 * np.arange(n_signal, dtype=np.int64)
    phase = (signal_device - t_start) / 1e6
    signals = {
        "steering_wheel_angle": (clock.to_host(signal_device), 30.0 * np.sin(2 * np.pi * phase / 4.0)),
        "vehicle_speed": (clock.to_host(signal_device), 40.0 + 10.0 * np.cos(2 * np.pi * phase / 4.0)),
    }
    return write_recording(
        path,
        example_events(seconds, rate_hz, t_start, rng),
        frames=images,
        frame_times=times,
        signals=signals,
        clock=clock,
        seed=seed,
    )
