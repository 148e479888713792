"""Events as a voxel grid: B temporal bins per window with bilinear weights in time (Zhu et al., CVPR 2019)."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import MutableMapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar

import h5py
import numpy as np
from numba import njit

from evsteer.data.representations.base import Representation
from evsteer.data.representations.cells import event_chunks, pixel_cells, refuse_bad_event, window_bounds
from evsteer.data.settings import PreparationError, one_of, positive

if TYPE_CHECKING:
    from evsteer.data.cache import WindowGrid
    from evsteer.data.ddd17 import Recording
    from evsteer.data.settings import RecordingSpec

POLARITIES = ("signed", "split")
FIT_WINDOWS = 256  # training windows (evenly spaced) whose values fit the clip: an exact percentile of a sample


@njit(cache=True, nogil=True)
def _voxel_windows(events, bounds, t_edges, row_of_y, col_of_x, bins: int, split: bool, out, out_width: int) -> int:
    """Zero ``out[k]`` (flat: channel, row, column) and add the events of window k (``bounds[k] <= i <
    bounds[k + 1]``) into it, each with its time t normalised to tn = (B - 1)(t - t_k) / (t_{k+1} - t_k) and its
    weight split between the bins floor(tn) (1 - frac) and floor(tn) + 1 (frac). ``split``: ON bins, then OFF bins,
    weights positive; else one set of bins, ON +1, OFF -1. Returns the index of the first event off the sensor or
    with a polarity other than 0/1, else -1."""
    height, width = len(row_of_y), len(col_of_x)
    cells = out.shape[1] // (2 * bins if split else bins)
    for k in range(len(t_edges) - 1):
        grid = out[k]
        grid[:] = 0
        t0 = t_edges[k]
        to_bins = (bins - 1) / (t_edges[k + 1] - t0)
        for i in range(bounds[k], bounds[k + 1]):
            event = events[i]
            x, y, p = np.intp(event.x), np.intp(event.y), np.intp(event.p)
            if x < 0 or x >= width or y < 0 or y >= height or p < 0 or p > 1:
                return i
            row, col = row_of_y[y], col_of_x[x]
            if row < 0 or col < 0:
                continue
            tn = (event.t - t0) * to_bins
            low = np.intp(tn)
            frac = tn - low
            if low >= bins - 1:
                low, frac = bins - 1, 0.0
            if split:
                at, weight = (1 - p) * bins * cells + low * cells + row * out_width + col, 1.0
            else:
                at, weight = low * cells + row * out_width + col, 2.0 * p - 1.0
            grid[at] += weight * (1.0 - frac)
            if frac > 0.0:
                grid[at + cells] += weight * frac
    return -1


@njit(cache=True, nogil=True)
def _half_bits(values, out) -> None:
    """``out`` (uint16) = the float16 bits of float32 ``values``, rounded to nearest even as ``astype(np.float16)``
    rounds (subnormals included), but saturating at +-65504 where it gives inf; one pass, 2.5x faster than NumPy's
    conversion on the development machine (numba has no float16 on the CPU)."""
    bits = values.view(np.uint32)
    for i in range(len(bits)):
        f = bits[i]
        sign = (f >> 16) & 0x8000
        a = f & 0x7FFFFFFF
        if a >= 0x477FF000:  # rounds to 65520 or more: inf in float16 (NaN never occurs in a voxel grid)
            h = 0x7BFF
        elif a >= 0x38800000:  # a normal float16: rebias the exponent, round the 13 dropped mantissa bits
            h = (a - 0x38000000) >> 13
            rest = a & 0x1FFF
            if rest > 0x1000 or (rest == 0x1000 and h & 1):
                h += 1
        elif a > 0x33000000:  # a subnormal float16: units of 2^-24
            shift = 126 - (a >> 23)
            mantissa = (a & 0x7FFFFF) | 0x800000
            h = mantissa >> shift
            rest, half = mantissa & ((1 << shift) - 1), 1 << (shift - 1)
            if rest > half or (rest == half and h & 1):
                h += 1
        else:
            h = 0
        out[i] = sign | h


def as_float16(values: np.ndarray) -> np.ndarray:
    """float32 ``values`` as float16 (``_half_bits``: saturating at +-65504), in one numba pass."""
    values = np.ascontiguousarray(values, np.float32)
    out = np.empty(values.shape, np.float16)
    _half_bits(values.reshape(-1), out.reshape(-1).view(np.uint16))
    return out


def voxel_grids(
    events: np.ndarray,
    t_edges: np.ndarray,
    bins: int,
    polarity: str,
    box: Sequence[int] | None,
    size: Sequence[int],
    dtype: type = np.float32,
) -> np.ndarray:
    """``dtype`` (n, B or 2B, *size): the voxel grid of each window ``t_edges[k] <= t < t_edges[k + 1]`` of the
    time-sorted ``events`` (fields t, x, y, p as the reader returns them), cropped to ``box`` and summed into the
    output cell of each event's pixel (``pixel_cells``). ``polarity``: ``signed`` (ON +1, OFF -1 in one set of
    bins) or ``split`` (ON bins, then OFF bins)."""
    one_of(polarity, POLARITIES, "polarity")
    row_of_y, col_of_x = pixel_cells(box, size)
    bounds = window_bounds(events, t_edges)
    n, channels = len(t_edges) - 1, bins * (2 if polarity == "split" else 1)
    out = np.empty((n, channels, *size), dtype)
    edges = np.asarray(t_edges, np.int64)
    bad = _voxel_windows(
        events, bounds, edges, row_of_y, col_of_x, bins, polarity == "split", out.reshape(n, -1), size[1]
    )
    refuse_bad_event(events, bad)
    return out


def fit_sample(windows: list[np.ndarray], limit: int = FIT_WINDOWS) -> list[np.ndarray]:
    """At most ``limit`` of the windows of all caches together, evenly spaced over them, sorted per cache."""
    total = sum(len(w) for w in windows)
    picks = np.unique(np.linspace(0, total - 1, min(total, limit)).round().astype(np.int64)) if total else []
    offsets = np.cumsum([0] + [len(w) for w in windows])
    return [np.unique(w[[p - lo for p in picks if lo <= p < hi]]) for w, lo, hi in zip(windows, offsets, offsets[1:])]


def absolute_percentile(
    caches: list[Path], windows: list[np.ndarray], q: float, groups: list[slice], name: str = "voxels"
) -> np.ndarray:
    """Per channel group, the ``q``-th percentile (linear) of the non-zero |values| of dataset ``name`` in the
    windows of ``fit_sample(windows)``; 1 for a group without one."""
    values: list[list[np.ndarray]] = [[] for _ in groups]
    for path, rows in zip(caches, fit_sample(windows)):
        if len(rows):
            with h5py.File(path, "r") as f:
                stored = f[name][rows]
            for parts, group in zip(values, groups):
                chosen = np.abs(stored[:, group].ravel())
                parts.append(chosen[chosen > 0])
    return np.array([float(np.percentile(np.concatenate(p), q)) if sum(map(len, p)) else 1.0 for p in values])


@dataclass(frozen=True)
class VoxelGrid(Representation):
    """B temporal bins of each window's events, each event's unit weight shared between the two bins whose centres
    (t_k + j (t_{k+1} - t_k) / (B - 1)) are nearest its time; ``signed``: B channels, ON +1, OFF -1; ``split``:
    2B channels (ON bins, then OFF bins), each event +1 in its polarity's bins.

    Cached as float16 (half of float32's size for a value the input keeps to a few bits), with no histogram: the
    scaling fits on the stored values of a sample of ``FIT_WINDOWS`` training windows, evenly spaced, the
    ``percentile``-th percentile of the non-zero |values| (per polarity for ``split``) as the clip ``c``. Inputs:
    ``split`` min(v / c, 1); ``signed`` 0.5 + 0.5 clip(v / c, -1, 1), so that no event maps to 0.5.
    """

    bins: int = 5
    polarity: str = "signed"
    percentile: float = 99.98
    clip: tuple[float, ...] | None = None  # set by ``fitted``: one per polarity for ``split``, else one

    stored: ClassVar[str] = "voxels"

    def __post_init__(self) -> None:
        super().__post_init__()
        if isinstance(self.bins, bool) or not isinstance(self.bins, int) or self.bins < 1:
            raise PreparationError(f"modality.bins must be a whole number of time bins >= 1, got {self.bins!r}")
        one_of(self.polarity, POLARITIES, "modality.polarity")
        positive(self.percentile, "modality.percentile")
        if self.percentile > 100:
            raise PreparationError(f"modality.percentile must be <= 100, got {self.percentile}")

    @property
    def cache_kind(self) -> str:  # type: ignore[override]
        """The bins and the polarity decide what the cache holds, so they enter its key."""
        return f"voxel-{self.bins}-{self.polarity}"

    @property
    def channels(self) -> int:  # type: ignore[override]
        return self.bins * (2 if self.polarity == "split" else 1)

    def _groups(self) -> list[slice]:
        if self.polarity == "split":
            return [slice(0, self.bins), slice(self.bins, 2 * self.bins)]
        return [slice(0, self.bins)]

    def write_cache(
        self, rec: Recording, f: h5py.File, grid: WindowGrid, spec: RecordingSpec, timing: MutableMapping[str, float]
    ) -> None:
        voxels_ds = spec.create_dataset(f, "voxels", (grid.n, self.channels, *spec.output_size), np.float16)
        for block, end, events, edges in event_chunks(rec, grid, spec, timing):
            t1 = time.perf_counter()
            voxels = voxel_grids(events, edges, self.bins, self.polarity, spec.crop, spec.output_size)
            t2 = time.perf_counter()
            voxels_ds[block:end] = as_float16(voxels)
            timing["voxel"] += t2 - t1
            timing["write"] += time.perf_counter() - t2

    def fitted(self, caches: list[Path], train_windows: list[np.ndarray]) -> VoxelGrid:
        clip = absolute_percentile(caches, train_windows, self.percentile, self._groups())
        return dataclasses.replace(self, clip=tuple(float(c) for c in clip))

    def scale(self, stored: np.ndarray) -> np.ndarray:
        if self.clip is None:
            raise RuntimeError("a voxel grid is scaled by the clip fitted on the training windows: call fitted()")
        values = stored[0].astype(np.float32)
        if self.polarity == "signed":
            return 0.5 + 0.5 * np.clip(values / np.float32(self.clip[0]), -1.0, 1.0)
        clip = np.repeat(np.asarray(self.clip, np.float32), self.bins).reshape(1, -1, 1, 1)
        return np.minimum(values / clip, 1.0)

    def fit_record(self) -> dict:
        return {"voxel_clip": None if self.clip is None else list(self.clip)}
