"""APS frame selection, the crop/resize shared by every input, and frame differences (pure functions on arrays)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def latest_frames(frame_t: np.ndarray, t_query: np.ndarray) -> np.ndarray:
    """Index of the latest frame with end-of-frame time ``< t_query`` (window ends are exclusive); -1 if none."""
    return np.searchsorted(np.asarray(frame_t, np.int64), np.asarray(t_query, np.int64), side="left") - 1


def latest_distinct_pairs(frame_t: np.ndarray, t_query: np.ndarray) -> np.ndarray:
    """(latest, previous) frame indices for a difference image at each query time; -1 where missing.

    The previous frame is the latest one with an earlier timestamp than the latest, so a window shorter than the
    frame period never differences a frame with itself.
    """
    frame_t = np.asarray(frame_t, np.int64)
    latest = latest_frames(frame_t, t_query)
    previous = np.searchsorted(frame_t, frame_t[np.maximum(latest, 0)], side="left") - 1
    previous = np.where(latest >= 0, previous, -1)
    return np.stack([latest, previous], axis=1)


def crop(images: np.ndarray, box: Sequence[int] | None) -> np.ndarray:
    """Crop the last two axes to ``box = (top, left, height, width)``; None keeps the whole image."""
    if box is None:
        return images
    top, left, height, width = (int(v) for v in box)
    h, w = images.shape[-2:]
    if top < 0 or left < 0 or height <= 0 or width <= 0 or top + height > h or left + width > w:
        raise ValueError(
            f"crop (top={top}, left={left}, height={height}, width={width}) does not fit a {w} x {h} image"
        )
    return images[..., top : top + height, left : left + width]


def overlap_weights(n_in: int, n_out: int) -> np.ndarray:
    """(n_out, n_in) overlap of each output cell with each input pixel, in input pixels (rows sum to n_in / n_out)."""
    edges = np.arange(n_out + 1) * (n_in / n_out)
    lo = np.maximum(edges[:-1, None], np.arange(n_in)[None, :])
    hi = np.minimum(edges[1:, None], np.arange(1, n_in + 1)[None, :])
    return np.clip(hi - lo, 0.0, None)


def _block_sum(images: np.ndarray, fh: int, fw: int, dtype) -> np.ndarray:
    """Sum of each fh x fw block over the last two axes, by strided slice additions (fast, no big temporaries)."""
    rows = images[..., 0::fh, :].astype(dtype)
    for i in range(1, fh):
        rows += images[..., i::fh, :]
    out = rows[..., 0::fw].copy()
    for j in range(1, fw):
        out += rows[..., j::fw]
    return out


def _weighted_sum(images: np.ndarray, n_out: int, axis: int) -> np.ndarray:
    """Overlap-weighted sums along ``axis`` as a few gathers (no BLAS: its threads stall on a busy machine)."""
    weights = overlap_weights(images.shape[axis], n_out).astype(np.float32)
    span = int((weights > 0).sum(axis=1).max())
    first = np.argmax(weights > 0, axis=1)
    shape = [1] * images.ndim
    shape[axis] = n_out
    out = None
    for k in range(span):
        idx = np.minimum(first + k, images.shape[axis] - 1)
        w = np.where(first + k < images.shape[axis], weights[np.arange(n_out), idx], 0).astype(np.float32)
        term = np.take(images, idx, axis=axis) * w.reshape(shape)
        out = term if out is None else out + term
    return out


def _resize(images: np.ndarray, size: Sequence[int], average: bool) -> np.ndarray:
    out_h, out_w = (int(v) for v in size)
    h, w = images.shape[-2:]
    if out_h <= 0 or out_w <= 0 or out_h > h or out_w > w:
        raise ValueError(f"output size {out_h} x {out_w} must be positive and no larger than the {h} x {w} input")
    if h % out_h == 0 and w % out_w == 0:
        fh, fw = h // out_h, w // out_w
        exact = np.uint32 if np.issubdtype(images.dtype, np.integer) and not average else np.float32
        summed = _block_sum(images, fh, fw, exact)
        return summed / np.float32(fh * fw) if average else summed
    summed = _weighted_sum(_weighted_sum(images, out_h, images.ndim - 2), out_w, images.ndim - 1)
    return summed * np.float32(out_h * out_w / (h * w)) if average else summed


def sum_resize(counts: np.ndarray, size: Sequence[int]) -> np.ndarray:
    """Down-sample counts by summing the input pixels under each output cell over the last two axes: exact
    (uint32 for integer input) when the sizes divide, otherwise float32 with each input pixel shared by overlap."""
    return _resize(counts, size, average=False)


def area_resize(images: np.ndarray, size: Sequence[int]) -> np.ndarray:
    """Down-sample images by area averaging over the last two axes. Returns float32."""
    return _resize(images, size, average=True)


def to_uint16(values: np.ndarray) -> np.ndarray:
    """Non-negative values as uint16 (floats rounded), saturating at 65535."""
    if values.dtype == np.uint16:
        return values
    rounded = values if np.issubdtype(values.dtype, np.integer) else np.rint(values)
    return np.minimum(rounded, np.iinfo(np.uint16).max).astype(np.uint16)


DIFF_SCALINGS = ("linear", "log")
LOG_DIFF_EPS = 1e-3  # released code: (log(I_t + 1e-3) - log(I_t-1 + 1e-3)) / (log 255 - log 1e-3), I in 0..255


def difference_image(latest: np.ndarray, previous: np.ndarray, scaling: str = "linear") -> np.ndarray:
    """float32 0.5 + 0.5 clip(d, -1, 1) of two frames scaled to [0, 1]: ``linear`` d = latest - previous (the
    paper), ``log`` d = the released code's log-intensity difference on the 8-bit scale the public tools use."""
    if scaling not in DIFF_SCALINGS:
        raise ValueError(f"difference scaling must be one of {', '.join(DIFF_SCALINGS)}, got '{scaling}'")
    if scaling == "log":
        to8 = 255.0  # value // 256 for 16-bit frames
        latest, previous = np.log(latest * to8 + LOG_DIFF_EPS), np.log(previous * to8 + LOG_DIFF_EPS)
        diff = (latest - previous) / (np.log(255.0) - np.log(LOG_DIFF_EPS))
    else:
        diff = latest - previous
    return (0.5 + 0.5 * np.clip(diff, -1.0, 1.0)).astype(np.float32)
