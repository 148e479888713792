"""Event representations: per-window ON/OFF count histograms (Maqueda et al., Section 3.1)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numba import njit

from evsteer.common import SENSOR_HEIGHT, SENSOR_WIDTH
from evsteer.data.frames import crop

COUNT_MAX = np.iinfo(np.uint16).max


@njit(cache=True, nogil=True)
def _first_at_or_after(events, t, lo: int) -> int:
    """Index of the first event from ``lo`` on with ``events[i].t >= t`` (binary search on the record field: a
    ``np.searchsorted`` on ``events["t"]`` would copy the strided field whole)."""
    hi = len(events)
    while lo < hi:
        mid = (lo + hi) // 2
        if events[mid].t < t:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True, nogil=True)
def _count_windows(events, t_edges, row_of_y, col_of_x, out, out_width: int) -> int:
    """Zero ``out[k]`` and count the events of window k (``t_edges[k] <= t < t_edges[k + 1]``) into it (uint16,
    ON plane first, saturating) in one pass that checks, indexes and counts each event. Sensor pixel (y, x) counts
    in output cell (``row_of_y[y]``, ``col_of_x[x]``), or nowhere where either is -1 (cropped away). Returns the
    index of the first event off the sensor or with a polarity other than 0/1, else -1.

    Reading the records in place beats three strided field views by half, and zeroing each window just before it is
    counted leaves it in the cache where a fresh ``np.zeros`` page would miss on every event."""
    height, width = len(row_of_y), len(col_of_x)
    plane = out.shape[1] // 2
    hi = _first_at_or_after(events, t_edges[0], 0)
    for k in range(len(t_edges) - 1):
        lo, hi = hi, _first_at_or_after(events, t_edges[k + 1], hi)
        counts = out[k]
        counts[:] = 0
        for i in range(lo, hi):
            event = events[i]
            x, y, p = np.intp(event.x), np.intp(event.y), np.intp(event.p)
            if x < 0 or x >= width or y < 0 or y >= height or p < 0 or p > 1:
                return i
            row, col = row_of_y[y], col_of_x[x]
            if row < 0 or col < 0:
                continue
            index = (1 - p) * plane + row * out_width + col
            count = counts[index]
            if count < COUNT_MAX:
                counts[index] = count + 1
    return -1


def event_histograms(
    events: np.ndarray, t_edges: np.ndarray, height: int = SENSOR_HEIGHT, width: int = SENSOR_WIDTH
) -> np.ndarray:
    """Count events per pixel in each window ``t_edges[k] <= t < t_edges[k + 1]``.

    ``events``: time-sorted structured array with fields ``t``, ``x``, ``y``, ``p`` (p = 1 ON, 0 OFF) and
    coordinates on the sensor (as the reader returns them). Returns uint16 ``(len(t_edges) - 1, 2, height, width)``;
    channel 0 = ON, channel 1 = OFF (two histograms, no cancellation); counts above 65535 saturate. One fused pass
    over the events of all windows (``_count_windows``).
    """
    return _histograms(events, t_edges, np.arange(height, dtype=np.intp), np.arange(width, dtype=np.intp))


def binned_event_histograms(
    events: np.ndarray,
    t_edges: np.ndarray,
    box: Sequence[int] | None,
    size: Sequence[int],
    height: int = SENSOR_HEIGHT,
    width: int = SENSOR_WIDTH,
) -> np.ndarray:
    """``event_histograms`` cropped to ``box = (top, left, height, width)`` (None: the whole sensor) and summed
    down by whole blocks to ``size = (height, width)``, counted straight into the output cells in the same one
    pass: equal to ``sum_resize(crop(event_histograms(...)))`` saturated at 65535, at a quarter of the memory
    traffic for a 2 x 2 block. The size must divide the crop."""
    crop_h, crop_w = crop(np.empty((height, width), np.uint8), box).shape  # the box checked as crop() checks it
    top, left = (0, 0) if box is None else (int(box[0]), int(box[1]))
    out_h, out_w = (int(v) for v in size)
    if out_h <= 0 or out_w <= 0 or crop_h % out_h or crop_w % out_w:
        raise ValueError(f"output size {out_h} x {out_w} does not divide the {crop_h} x {crop_w} crop into blocks")
    return _histograms(
        events,
        t_edges,
        _block_of(height, top, crop_h, crop_h // out_h),
        _block_of(width, left, crop_w, crop_w // out_w),
    )


def _block_of(n: int, start: int, length: int, factor: int) -> np.ndarray:
    """intp (n,): the output cell of each sensor row (or column), -1 outside ``start .. start + length``."""
    cell = np.full(n, -1, np.intp)
    cell[start : start + length] = np.arange(length) // factor
    return cell


def _histograms(events: np.ndarray, t_edges: np.ndarray, row_of_y: np.ndarray, col_of_x: np.ndarray) -> np.ndarray:
    t_edges = np.asarray(t_edges, np.int64)
    if t_edges.ndim != 1 or len(t_edges) < 1:
        raise ValueError(f"t_edges must be a 1-D array of window edges, got shape {t_edges.shape}")
    if np.any(np.diff(t_edges) < 0):
        raise ValueError("t_edges must be non-decreasing")
    n_windows = len(t_edges) - 1
    out_h, out_w = int(row_of_y.max()) + 1, int(col_of_x.max()) + 1
    if n_windows == 0 or len(events) == 0:
        return np.zeros((n_windows, 2, out_h, out_w), np.uint16)
    out = np.empty((n_windows, 2, out_h, out_w), np.uint16)
    bad = _count_windows(events, t_edges, row_of_y, col_of_x, out.reshape(n_windows, -1), out_w)
    if bad >= 0:
        x, y, p = (int(events[f][bad]) for f in "xyp")
        raise ValueError(
            f"events outside the {len(col_of_x)} x {len(row_of_y)} sensor or with polarity other than 0/1 "
            f"(event {bad}: x={x}, y={y}, p={p})"
        )
    return out


EVENT_SCALINGS = ("linear", "log")


def scale_counts(counts: np.ndarray, clip: np.ndarray, scaling: str = "linear") -> np.ndarray:
    """float32 counts (n, 2, H, W) in [0, 1]: clipped per polarity at ``clip`` (2,), then divided by it
    (``linear``, the paper) or mapped by log(1 + c) / log(1 + clip) (``log``), which keeps the sparse events of
    thin edges visible beside the dense ones of high-contrast objects."""
    if scaling not in EVENT_SCALINGS:
        raise ValueError(f"event scaling must be one of {', '.join(EVENT_SCALINGS)}, got '{scaling}'")
    clip = np.asarray(clip, np.float32).reshape(1, 2, 1, 1)
    clipped = np.minimum(np.asarray(counts, np.float32), clip)
    if scaling == "log":
        return np.log1p(clipped) / np.log1p(clip)
    return clipped / clip
