"""Labels of each window: the steering angle a fixed offset after its end, and the speed at its end."""

from __future__ import annotations

import numpy as np


def interpolate_signal(t: np.ndarray, v: np.ndarray, t_query: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of a sampled signal at ``t_query`` (all host µs).

    Returns ``(values, inside)``; ``inside`` is False where the query lies outside the signal's samples (no
    extrapolation: those values are NaN).
    """
    t = np.asarray(t, np.int64)
    t_query = np.asarray(t_query, np.int64)
    if len(t) == 0:
        return np.full(len(t_query), np.nan), np.zeros(len(t_query), bool)
    inside = (t_query >= t[0]) & (t_query <= t[-1])
    ref = t[0]
    values = np.interp((t_query - ref).astype(np.float64), (t - ref).astype(np.float64), np.asarray(v, np.float64))
    return np.where(inside, values, np.nan), inside


def window_labels(
    t_end: np.ndarray,
    steering: tuple[np.ndarray, np.ndarray],
    speed: tuple[np.ndarray, np.ndarray],
    offset_us: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steering angle ``offset_us`` after each window end and the speed at the window end.

    Returns ``(steering_deg, speed_kmh, valid)``; a window is valid when both are inside their signals' spans.
    """
    t_end = np.asarray(t_end, np.int64)
    angle, angle_ok = interpolate_signal(*steering, t_end + int(offset_us))
    kmh, speed_ok = interpolate_signal(*speed, t_end)
    return angle, kmh, angle_ok & speed_ok
