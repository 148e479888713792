"""Events as a time surface: per output cell and polarity, the exponentially decayed age of its latest event."""

from __future__ import annotations

import time
from collections.abc import MutableMapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import h5py
import numpy as np
from numba import njit

from evsteer.data.representations.base import Representation
from evsteer.data.representations.cells import event_chunks, pixel_cells, refuse_bad_event, window_bounds
from evsteer.data.settings import positive

if TYPE_CHECKING:
    from evsteer.data.cache import WindowGrid
    from evsteer.data.ddd17 import Recording
    from evsteer.data.settings import RecordingSpec

NEVER = -(2**62)  # the latest event time of a cell that has seen none: any age from it decays to 0
STORED_DTYPE = np.uint8
FULL_SCALE = float(np.iinfo(STORED_DTYPE).max)  # stored = round(value * FULL_SCALE)


@njit(cache=True, nogil=True)
def _surface_windows(events, bounds, t_edges, row_of_y, col_of_x, tau, latest, out, out_width: int) -> int:
    """Set ``latest`` (flat: ON plane, then OFF; the time of each cell's latest event, ``NEVER`` where none) on by
    the events of window k (``bounds[k] <= i < bounds[k + 1]``, time-sorted) and write exp(-(t_{k+1} - latest) /
    tau) into ``out[k]``: the ages are stored first and decayed in a second loop, without a branch, in the dtype of
    ``out`` and ``tau`` (float32: twice the speed of float64's exp); ``NEVER`` decays to exactly 0. Returns the
    index of the first event off the sensor or with a polarity other than 0/1, else -1."""
    height, width = len(row_of_y), len(col_of_x)
    plane = len(latest) // 2
    for k in range(len(t_edges) - 1):
        for i in range(bounds[k], bounds[k + 1]):
            event = events[i]
            x, y, p = np.intp(event.x), np.intp(event.y), np.intp(event.p)
            if x < 0 or x >= width or y < 0 or y >= height or p < 0 or p > 1:
                return i
            row, col = row_of_y[y], col_of_x[x]
            if row >= 0 and col >= 0:
                latest[(1 - p) * plane + row * out_width + col] = event.t
        t_end = t_edges[k + 1]
        surface = out[k]
        for c in range(len(latest)):
            surface[c] = latest[c] - t_end  # the age, negated, converted to the dtype of out
        for c in range(len(latest)):
            surface[c] = np.exp(surface[c] / tau)
    return -1


def time_surfaces(
    events: np.ndarray,
    t_edges: np.ndarray,
    tau_us: float,
    box: Sequence[int] | None,
    size: Sequence[int],
    latest: np.ndarray | None = None,
    dtype: type = np.float32,
) -> np.ndarray:
    """``dtype`` (n, 2, *size) in [0, 1]: the time surface at the end of each window ``t_edges[k] <= t <
    t_edges[k + 1]`` of the time-sorted ``events`` (ON plane first), cropped to ``box`` and taken per output cell
    (``pixel_cells``): the latest event of any of its pixels. ``latest`` (int64, 2 * size, from
    ``no_events(size)``) carries each cell's latest event time from earlier windows in and is updated in place."""
    row_of_y, col_of_x = pixel_cells(box, size)
    latest = no_events(size) if latest is None else latest
    if latest.shape != (2, *size) or latest.dtype != np.int64:
        raise ValueError(f"latest must be int64 {(2, *size)}, got {latest.dtype} {latest.shape}")
    bounds = window_bounds(events, t_edges)
    n = len(t_edges) - 1
    out = np.empty((n, 2, *size), dtype)
    edges = np.asarray(t_edges, np.int64)
    flat = latest.reshape(-1)
    tau = np.dtype(dtype).type(tau_us)
    bad = _surface_windows(events, bounds, edges, row_of_y, col_of_x, tau, flat, out.reshape(n, -1), size[1])
    refuse_bad_event(events, bad)
    return out


def no_events(size: Sequence[int]) -> np.ndarray:
    """int64 (2, *size): the latest event times of cells that have seen none."""
    return np.full((2, *size), NEVER, np.int64)


@dataclass(frozen=True)
class TimeSurface(Representation):
    """Two channels (ON, OFF): exp(-(t_end - t_last) / tau) per output cell, with t_last the time of the latest
    event of that polarity in any of its pixels before the window's end (t < t_end, the window's own events
    included), 0 where there has been none since the recording began. The latest times carry over windows and
    read spans, so a cell keeps decaying through windows without events.

    Values lie in [0, 1] already: no fitting. Cached as uint8, round(255 v) (measured against uint16 and float16
    in the README: the smallest; the quantisation step 1/255 is finer than what the network resolves), so a cell
    reads 0 once its latest event is about 6.2 tau old.
    """

    tau_ms: float = 50.0

    channels: ClassVar[int] = 2
    stored: ClassVar[str] = "surfaces"

    def __post_init__(self) -> None:
        super().__post_init__()
        positive(self.tau_ms, "modality.tau_ms (the decay time)")

    @property
    def cache_kind(self) -> str:  # type: ignore[override]
        """The decay time decides what the cache holds, so it enters its key."""
        return f"time_surface-{float(self.tau_ms)!r}ms"

    def write_cache(
        self, rec: Recording, f: h5py.File, grid: WindowGrid, spec: RecordingSpec, timing: MutableMapping[str, float]
    ) -> None:
        surfaces_ds = spec.create_dataset(f, "surfaces", (grid.n, 2, *spec.output_size), STORED_DTYPE)
        latest = no_events(spec.output_size)
        tau_us = float(self.tau_ms) * 1000.0
        for block, end, events, edges in event_chunks(rec, grid, spec, timing):
            t1 = time.perf_counter()
            surfaces = time_surfaces(events, edges, tau_us, spec.crop, spec.output_size, latest)
            t2 = time.perf_counter()
            surfaces_ds[block:end] = quantised(surfaces)
            timing["surface"] += t2 - t1
            timing["write"] += time.perf_counter() - t2

    def scale(self, stored: np.ndarray) -> np.ndarray:
        return stored[0].astype(np.float32) / np.float32(FULL_SCALE)


def quantised(surfaces: np.ndarray) -> np.ndarray:
    """The stored form of time surfaces in [0, 1]: round(v * FULL_SCALE) as ``STORED_DTYPE``."""
    return np.rint(surfaces * np.float32(FULL_SCALE)).astype(STORED_DTYPE)
