"""Where an event lands in a representation's output, the checks every event kernel shares, and the loop that
hands a kernel the events of one chunk of windows at a time."""

from __future__ import annotations

import time
from collections.abc import Iterator, MutableMapping, Sequence
from typing import TYPE_CHECKING

import numpy as np

from evsteer.common import SENSOR_HEIGHT, SENSOR_WIDTH
from evsteer.data.frames import crop

if TYPE_CHECKING:
    from evsteer.data.cache import WindowGrid
    from evsteer.data.ddd17 import Recording
    from evsteer.data.settings import RecordingSpec


def _cell_of(n: int, start: int, length: int, cells: int) -> np.ndarray:
    """intp (n,): the output cell holding the centre of each sensor row (or column), -1 outside the crop."""
    cell = np.full(n, -1, np.intp)
    cell[start : start + length] = np.floor((np.arange(length) + 0.5) * cells / length).astype(np.intp)
    return cell


def pixel_cells(
    box: Sequence[int] | None, size: Sequence[int], height: int = SENSOR_HEIGHT, width: int = SENSOR_WIDTH
) -> tuple[np.ndarray, np.ndarray]:
    """The output row of each sensor row and the output column of each sensor column for the crop ``box = (top,
    left, height, width)`` (None: the whole sensor) taken down to ``size``; -1 outside the crop.

    An event lands in the one cell that holds its pixel's centre: where the size divides the crop this is the
    block sum of ``binned_event_histograms``; where it does not, a pixel is not shared between cells by overlap (as
    ``sum_resize`` shares counts), since a time surface cannot be shared and a voxel grid should not differ."""
    crop_h, crop_w = crop(np.empty((height, width), np.uint8), box).shape  # the box checked as crop() checks it
    top, left = (0, 0) if box is None else (int(box[0]), int(box[1]))
    out_h, out_w = (int(v) for v in size)
    if not (0 < out_h <= crop_h and 0 < out_w <= crop_w):
        raise ValueError(f"output size {out_h} x {out_w} does not fit the {crop_h} x {crop_w} crop")
    return _cell_of(height, top, crop_h, out_h), _cell_of(width, left, crop_w, out_w)


def window_bounds(events: np.ndarray, t_edges: np.ndarray) -> np.ndarray:
    """intp (len(t_edges),): index of the first event at or after each edge of the time-sorted ``events``."""
    t_edges = np.asarray(t_edges, np.int64)
    if t_edges.ndim != 1 or len(t_edges) < 1 or np.any(np.diff(t_edges) <= 0):
        raise ValueError(f"t_edges must be a 1-D array of increasing window edges, got {t_edges[:4]} ...")
    return np.searchsorted(events["t"], t_edges).astype(np.intp)


def refuse_bad_event(events: np.ndarray, bad: int, height: int = SENSOR_HEIGHT, width: int = SENSOR_WIDTH) -> None:
    """Raise the error for event ``bad`` that a kernel found off the sensor or with a polarity other than 0/1;
    nothing where ``bad`` is -1 (all events sound)."""
    if bad >= 0:
        x, y, p = (int(events[f][bad]) for f in "xyp")
        raise ValueError(
            f"events outside the {width} x {height} sensor or with polarity other than 0/1 "
            f"(event {bad}: x={x}, y={y}, p={p})"
        )


def event_chunks(
    rec: Recording, grid: WindowGrid, spec: RecordingSpec, timing: MutableMapping[str, float]
) -> Iterator[tuple[int, int, np.ndarray, np.ndarray]]:
    """``(first, stop, events, edges)`` for each HDF5 chunk of windows [first, stop) of ``grid``: their events and
    their ``stop - first + 1`` edges, decoded ``spec.read_span_us`` at a time (the decoding timed in ``timing``), so
    that a kernel works on small, cache-resident blocks and its writes fill whole chunks."""
    for start, stop in spec.spans(grid):
        t0 = time.perf_counter()
        events = rec.events(int(grid.edge(start)), int(grid.edge(stop)))
        timing["decode"] += time.perf_counter() - t0
        timing["events"] += len(events)
        bounds = window_bounds(events, grid.edge(np.arange(start, stop + 1, dtype=np.int64)))
        for block in range(start, stop, spec.chunk_windows):
            end = min(block + spec.chunk_windows, stop)
            chunk = events[bounds[block - start] : bounds[end - start]]
            yield block, end, chunk, grid.edge(np.arange(block, end + 1, dtype=np.int64))
