"""Events as per-window ON/OFF count histograms (Maqueda et al., Section 3.1), clipped at a training percentile."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, MutableMapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar

import h5py
import numpy as np
from numba import njit

from evsteer.common import SENSOR_HEIGHT, SENSOR_WIDTH
from evsteer.data.events import EVENT_SCALINGS, binned_event_histograms, event_histograms, scale_counts
from evsteer.data.frames import crop, sum_resize, to_uint16
from evsteer.data.representations.base import Representation
from evsteer.data.settings import one_of, positive

if TYPE_CHECKING:
    from evsteer.data.cache import WindowGrid
    from evsteer.data.ddd17 import Recording
    from evsteer.data.settings import RecordingSpec

HIST_BINS = 256  # per-window histogram of count values 0..254, last bin = 255 and above (for the percentile clip)


@njit(cache=True, nogil=True)
def value_histograms(counts: np.ndarray) -> np.ndarray:
    """uint32 (n, 2, HIST_BINS): how many pixels of each window and polarity hold each count value (last bin: that
    value and above), in one pass over ``counts`` (n, 2, h, w). Four partial histograms, filled in turn, break the
    chain of increments of one bin (most pixels hold 0): twice as fast as one."""
    n, planes = counts.shape[0], counts.shape[1]
    flat = counts.reshape(n, planes, -1)
    hist = np.zeros((n, planes, HIST_BINS), np.uint32)
    partial = np.zeros((4, HIST_BINS), np.uint32)
    for k in range(n):
        for c in range(planes):
            values = flat[k, c]
            partial[:] = 0
            whole = len(values) - len(values) % 4
            for i in range(0, whole, 4):
                partial[0, min(values[i], HIST_BINS - 1)] += 1
                partial[1, min(values[i + 1], HIST_BINS - 1)] += 1
                partial[2, min(values[i + 2], HIST_BINS - 1)] += 1
                partial[3, min(values[i + 3], HIST_BINS - 1)] += 1
            for i in range(whole, len(values)):
                partial[0, min(values[i], HIST_BINS - 1)] += 1
            for b in range(HIST_BINS):
                hist[k, c, b] = partial[0, b] + partial[1, b] + partial[2, b] + partial[3, b]
    return hist


def window_counts(events: np.ndarray, t_edges: np.ndarray, spec: RecordingSpec) -> np.ndarray:
    """uint16 (n, 2, *output_size): the cropped, down-summed counts of each window; counted straight into the
    output cells when the output size divides the crop, else through full-resolution histograms."""
    box = spec.crop
    crop_h, crop_w = (SENSOR_HEIGHT, SENSOR_WIDTH) if box is None else (int(box[2]), int(box[3]))
    out_h, out_w = spec.output_size
    if crop_h % out_h == 0 and crop_w % out_w == 0:
        return binned_event_histograms(events, t_edges, box, spec.output_size)
    return to_uint16(sum_resize(crop(event_histograms(events, t_edges), box), spec.output_size))


def percentile_from_hist(hist: np.ndarray, q: float, overflow_values: Callable[[], np.ndarray]) -> float:
    """``np.percentile(values, q)`` (linear) of the non-zero values counted in ``hist`` (bin v = value v, last bin
    = that value and above; ``overflow_values()`` returns those exactly when the percentile falls among them)."""
    cumulative = np.cumsum(hist[1:].astype(np.int64))  # cumulative[i]: number of values <= i + 1
    n = int(cumulative[-1])
    if n == 0:
        return 1.0
    below_overflow = int(cumulative[-2])
    position = q / 100.0 * (n - 1)
    low, high = int(np.floor(position)), int(np.ceil(position))
    overflow = np.sort(overflow_values()) if high >= below_overflow else None

    def value_at(rank: int) -> float:
        if rank < below_overflow:
            return float(np.searchsorted(cumulative, rank, side="right") + 1)
        return float(overflow[rank - below_overflow])

    return value_at(low) + (position - low) * (value_at(high) - value_at(low))


def event_clip(caches: list[Path], windows: list[np.ndarray], q: float) -> np.ndarray:
    """Per-polarity ``q``-th percentile of the non-zero counts of the given windows of each cache file."""
    hist = np.zeros((2, HIST_BINS), np.int64)
    for path, w in zip(caches, windows):
        if len(w):
            with h5py.File(path, "r") as f:
                hist += f["count_hist"][:][w].sum(axis=0, dtype=np.int64)

    def overflow_values(polarity: int) -> Callable[[], np.ndarray]:
        def read() -> np.ndarray:
            parts = []
            for path, w in zip(caches, windows):
                with h5py.File(path, "r") as f:
                    for s in range(0, len(w), 256):
                        c = f["counts"][w[s : s + 256]][:, polarity]
                        parts.append(c[c >= HIST_BINS - 1])
            return np.concatenate(parts) if parts else np.zeros(0)

        return read

    return np.array([max(1.0, percentile_from_hist(hist[p], q, overflow_values(p))) for p in range(2)])


@dataclass(frozen=True)
class EventCounts(Representation):
    """Two channels (ON, OFF) of event counts per pixel over each window, summed down to the output size.

    The cache holds the uint16 counts of every window and a histogram of their values, so the percentile clip
    fitted on the training windows costs one pass over small histograms.
    """

    percentile: float = 99.98
    scaling: str = "linear"
    clip: tuple[float, float] | None = None  # set by ``fitted``

    channels: ClassVar[int] = 2
    cache_kind: ClassVar[str] = "events"
    stored: ClassVar[str] = "counts"

    def __post_init__(self) -> None:
        super().__post_init__()
        positive(self.percentile, "preparation.event_percentile")
        one_of(self.scaling, EVENT_SCALINGS, "preparation.event_scaling")

    def write_cache(
        self, rec: Recording, f: h5py.File, grid: WindowGrid, spec: RecordingSpec, timing: MutableMapping[str, float]
    ) -> None:
        n = grid.n
        counts_ds = spec.create_dataset(f, "counts", (n, 2, *spec.output_size), np.uint16)
        hist_ds = spec.create_dataset(f, "count_hist", (n, 2, HIST_BINS), np.uint32)
        for start, stop in spec.spans(grid):
            t0 = time.perf_counter()
            events = rec.events(int(grid.edge(start)), int(grid.edge(stop)))
            timing["decode"] += time.perf_counter() - t0
            timing["events"] += len(events)
            for block in range(start, stop, spec.chunk_windows):  # one HDF5 chunk at a time: small, cache-resident
                end = min(block + spec.chunk_windows, stop)
                t1 = time.perf_counter()
                counts = window_counts(events, grid.edge(np.arange(block, end + 1, dtype=np.int64)), spec)
                t2 = time.perf_counter()
                value_hist = value_histograms(counts)
                t3 = time.perf_counter()
                counts_ds[block:end] = counts
                hist_ds[block:end] = value_hist
                timing["histogram"] += t2 - t1
                timing["value_hist"] += t3 - t2
                timing["write"] += time.perf_counter() - t3

    def fitted(self, caches: list[Path], train_windows: list[np.ndarray]) -> EventCounts:
        clip = event_clip(caches, train_windows, self.percentile)
        return dataclasses.replace(self, clip=(float(clip[0]), float(clip[1])))

    def scale(self, stored: np.ndarray) -> np.ndarray:
        if self.clip is None:
            raise RuntimeError("event counts are scaled by the clip fitted on the training windows: call fitted()")
        return scale_counts(stored[0], np.array(self.clip), self.scaling)

    def fit_record(self) -> dict:
        return {"event_clip": None if self.clip is None else list(self.clip)}
