"""Event representations: per-window ON/OFF count histograms (Maqueda et al., Section 3.1)."""

from __future__ import annotations

from bisect import bisect_left

import numpy as np

from evsteer.common import SENSOR_HEIGHT, SENSOR_WIDTH

COUNT_MAX = np.iinfo(np.uint16).max
INDEX_CHUNK = 32_768  # events whose index is built at once: the temporaries stay in the L2 cache


def linear_index(events: np.ndarray, height: int, width: int, out: np.ndarray | None = None) -> np.ndarray:
    """intp index ``(1 - p) * H * W + y * W + x`` of each event (ON plane first), built chunk by chunk in intp
    (into ``out`` when given, so a caller can reuse one buffer).

    Casting to intp before multiplying matters: ``y`` is uint16 and ``y * 346`` would wrap silently.
    """
    plane = height * width
    index = np.empty(len(events), np.intp) if out is None else out[: len(events)]
    scratch = np.empty(min(INDEX_CHUNK, len(events)), np.intp)
    p, y, x = events["p"], events["y"], events["x"]
    for start in range(0, len(events), INDEX_CHUNK):
        stop = min(start + INDEX_CHUNK, len(events))
        part, tmp = index[start:stop], scratch[: stop - start]
        np.multiply(p[start:stop], -plane, out=part, dtype=np.intp)
        part += plane
        np.multiply(y[start:stop], width, out=tmp, dtype=np.intp)
        part += tmp
        part += x[start:stop]
    return index


def event_histograms(
    events: np.ndarray, t_edges: np.ndarray, height: int = SENSOR_HEIGHT, width: int = SENSOR_WIDTH
) -> np.ndarray:
    """Count events per pixel in each window ``t_edges[k] <= t < t_edges[k + 1]``.

    ``events``: time-sorted structured array with fields ``t``, ``x``, ``y``, ``p`` (p = 1 ON, 0 OFF) and
    coordinates on the sensor (as the reader returns them). Returns uint16 ``(len(t_edges) - 1, 2, height, width)``;
    channel 0 = ON, channel 1 = OFF (two histograms, no cancellation); counts above 65535 saturate. Windows are
    slices found by ``searchsorted``, each counted by one ``np.bincount`` on the intp linear index.
    """
    t_edges = np.asarray(t_edges, np.int64)
    if t_edges.ndim != 1 or len(t_edges) < 1:
        raise ValueError(f"t_edges must be a 1-D array of window edges, got shape {t_edges.shape}")
    if np.any(np.diff(t_edges) < 0):
        raise ValueError("t_edges must be non-decreasing")
    n_windows = len(t_edges) - 1
    plane = height * width
    out = np.zeros((n_windows, 2, height, width), np.uint16)
    if n_windows == 0 or len(events) == 0:
        return out
    times = events["t"]  # a strided field: bisect probes it in place, np.searchsorted would copy it whole
    bounds = np.empty(len(t_edges), np.intp)
    lo = 0
    for k, edge in enumerate(t_edges.tolist()):
        bounds[k] = lo = bisect_left(times, edge, lo)
    buffer = np.empty(int(np.diff(bounds).max()), np.intp)  # reused by every window (fresh pages are slow)
    flat = out.reshape(n_windows, 2 * plane)
    for k in range(n_windows):
        lo, hi = bounds[k], bounds[k + 1]
        if hi == lo:
            continue
        window = events[lo:hi]
        if window["x"].max() >= width or window["y"].max() >= height or window["p"].max() > 1:
            raise ValueError(f"events outside the {width} x {height} sensor or with polarity other than 0/1")
        counts = np.bincount(linear_index(window, height, width, buffer), minlength=2 * plane)
        if hi - lo > COUNT_MAX:
            np.minimum(counts, COUNT_MAX, out=counts)
        flat[k] = counts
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
