"""Read raw DDD17/DDD20 recordings lazily onto one timeline: host microseconds since the Unix epoch.

``Recording`` opens and checks the file, reads rows of ``dvs/data`` in chunk-aligned slices for ``decode`` and maps
device timestamps onto the host clock by a robust linear fit of packet arrival time against the packet's last
device timestamp, one fit per stretch of rows between device-clock resets.
"""

from __future__ import annotations

import mmap
import os
from collections import Counter
from collections.abc import Iterator
from itertools import pairwise
from pathlib import Path
from typing import Self

import h5py
import numpy as np

from evsteer.data.ddd17 import caer
from evsteer.data.ddd17.caer import CHUNK_ROWS, EVENT_DTYPE
from evsteer.data.ddd17.clock import ClockFit, ClockSegment, find_resets, robust_clock_fit
from evsteer.data.ddd17.decode import DecodedGroup, Diagnostics, PacketDecoder
from evsteer.data.ddd17.polarity import EventSink

FIT_SAMPLES = 1024  # rows sampled over the recording for the clock fit ...
FIT_RUN = 8  # ... in runs of this many consecutive rows
WINDOW_MARGIN_US = 50_000  # extra arrival time read before a window, on top of the fit's residuals
FRAME_READ_ON_US = 1_000_000  # frames() looks this far past a window's end for a late frame packet, at most


def _fresh_events(n: int) -> np.ndarray:
    """An uninitialised event array; large ones in anonymous pages, faulted in at once, not advised for huge pages.

    Measured on our 2-core VMs for a 130 MB result: allocating and filling costs ~0.25 s in anonymous pages against
    ~0.7 s with ``np.empty`` (huge-page compaction on first touch), a third of the whole decode time. For the 778 MB
    of a 60 M-event read, faulting the pages in with the mapping (MAP_POPULATE) takes 0.19-0.22 s against 0.30-0.36 s
    page by page: the whole ``events()`` 0.84-0.86 s against 0.99-1.00 s (``np.empty``: 2.2-3.0 s).
    """
    size = n * EVENT_DTYPE.itemsize
    if size < 1 << 22:
        return np.empty(n, EVENT_DTYPE)
    flags = mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS | getattr(mmap, "MAP_POPULATE", 0)  # Linux
    return np.frombuffer(mmap.mmap(-1, size, flags=flags), EVENT_DTYPE)


class RecordingError(ValueError):
    """A raw recording that cannot be read as asked; the message names the file and the problem."""


class Recording:
    """A raw DDD17/DDD20 recording opened for reading; use as a context manager.

    ``strict=True`` raises on the first damaged packet instead of skipping and counting it. ``rotate180=True``
    reads a recording made with the camera upside down (many summer-2017 DDD20 ones) the right way up: events get
    x -> WIDTH - 1 - x and y -> HEIGHT - 1 - y, frames are turned by 180 degrees.
    """

    def __init__(self, path: str | os.PathLike, strict: bool = False, rotate180: bool = False):
        self.path = Path(path)
        self.strict = strict
        self.rotate180 = rotate180
        self._file = self._open()
        try:
            self._index_rows()
        except Exception:
            self._file.close()
            raise
        self._segments: list[ClockSegment] | None = None
        self._diag = Diagnostics(rows=self._n_rows, tail_rows=self._tail_rows)
        self._decoder = PacketDecoder(self._dvs_data, self._row_host, self._diag, strict, self._error, rotate180)

    # ---------------------------------------------------------------- opening
    def _error(self, problem: str) -> RecordingError:
        return RecordingError(f"{self.path}: {problem}")

    def _open(self) -> h5py.File:
        if not self.path.is_file():
            raise self._error("no such file")
        if self.path.stat().st_size == 0:
            raise self._error("empty file (0 bytes)")
        try:
            f = h5py.File(self.path, "r")
        except OSError as exc:
            raise self._error(f"not an HDF5 file, or truncated ({exc})") from None
        try:
            if "dvs" not in f or not isinstance(f["dvs"], h5py.Group):
                raise self._error(f"no 'dvs' group (groups present: {sorted(f.keys()) or 'none'})")
            for name in ("data", "timestamp"):
                if name not in f["dvs"]:
                    raise self._error(f"'dvs/{name}' is missing")
            data = f["dvs/data"]
            if data.ndim != 2 or data.shape[1] != 3 or h5py.check_vlen_dtype(data.dtype) is None:
                raise self._error(f"'dvs/data' is {data.dtype} {data.shape}, expected vlen uint8 (N, 3)")
        except RecordingError:
            f.close()
            raise
        return f

    def _index_rows(self) -> None:
        try:
            stamps = self._file["dvs/timestamp"][:].astype(np.int64)
        except OSError as exc:
            raise self._error(f"cannot read 'dvs/timestamp' ({exc}); the file is probably truncated") from None
        real = np.flatnonzero(stamps > 0)
        if len(real) == 0:
            raise self._error("'dvs' holds no packets (all rows are the zero tail)")
        self._n_rows = int(real[-1]) + 1
        self._tail_rows = len(stamps) - self._n_rows
        self._row_host = stamps[: self._n_rows]
        self._dvs_data = self._file["dvs/data"]
        self._search_host = np.maximum.accumulate(np.where(self._row_host > 0, self._row_host, 0))

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---------------------------------------------------------------- clock
    @property
    def clock(self) -> ClockFit:
        """The device -> host clock mapping of the longest clock segment (the only one in most recordings)."""
        return max(self.clock_segments, key=lambda s: s.stop_row - s.start_row).fit

    @property
    def clock_segments(self) -> list[ClockSegment]:
        """One clock fit per stretch of rows between device-clock resets, fitted once on packets sampled over it."""
        if self._segments is None:
            self._segments = self._fit_clock()
        return self._segments

    def _fit_clock(self) -> list[ClockSegment]:
        """Sample runs of rows spread over the file (all rows if they hold no packet), find resets, fit each segment."""
        n_runs = max(1, min(FIT_SAMPLES // FIT_RUN, self._n_rows // FIT_RUN))
        starts = np.unique(np.linspace(0, max(self._n_rows - FIT_RUN, 0), n_runs).astype(int)).tolist()
        runs = [(a, min(a + FIT_RUN, b)) for a, b in zip(starts, starts[1:] + [self._n_rows])]
        resets, samples = find_resets(self._decoder.clock_samples, runs)
        if len(samples.row) == 0:
            chunks = [(a, min(a + CHUNK_ROWS, self._n_rows)) for a in range(0, self._n_rows, CHUNK_ROWS)]
            resets, samples = find_resets(self._decoder.clock_samples, chunks)
        if len(samples.row) == 0:
            for _ in self._decoder.iter_groups(0, self._n_rows, None):  # counts the damage (raises when strict)
                pass
            raise self._error("no polarity events or frames in the whole recording")
        segments = []
        for a, b in pairwise([0, *resets, self._n_rows]):
            inside = (samples.row >= a) & (samples.row < b)
            device, host, run = samples.device[inside], samples.host[inside], samples.run[inside]
            order = np.argsort(device, kind="stable")
            segments.append(ClockSegment(a, b, robust_clock_fit(device[order], host[order], run[order])))
        return segments

    def _pieces(self, first: int, last: int) -> Iterator[tuple[int, int, ClockFit]]:
        """Rows [first, last) cut where a clock segment ends, each piece with its segment's fit."""
        for segment in self.clock_segments:
            a, b = max(first, segment.start_row), min(last, segment.stop_row)
            if a < b:
                yield a, b, segment.fit

    def _groups(self, first: int, last: int, events: bool = True) -> Iterator[tuple[DecodedGroup, ClockFit]]:
        """Decoded groups of rows [first, last), none across a clock reset, each with its clock fit."""
        for a, b, fit in self._pieces(first, last):
            for group in self._decoder.iter_groups(a, b, fit, events):
                yield group, fit

    # ---------------------------------------------------------------- public reads
    @property
    def signal_names(self) -> list[str]:
        """Vehicle signals present (groups other than ``dvs`` with a ``data`` dataset)."""
        return sorted(k for k, v in self._file.items() if k != "dvs" and isinstance(v, h5py.Group) and "data" in v)

    def signal(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(host µs int64, value float64) of one vehicle signal, zero tail removed, sorted by time."""
        if name not in self.signal_names:
            raise self._error(f"no signal '{name}' (signals present: {', '.join(self.signal_names) or 'none'})")
        try:
            data = self._file[name]["data"][:]
        except OSError as exc:
            raise self._error(f"signal '{name}' cannot be read ({exc})") from None
        if data.ndim != 2 or data.shape[1] != 2:
            raise self._error(f"signal '{name}' data is {data.shape}, expected (M, 2)")
        t = data[:, 0].astype(np.int64)
        keep = t > 0
        t, v = t[keep], data[keep, 1].astype(np.float64)
        if (t[1:] < t[:-1]).any():
            order = np.argsort(t, kind="stable")
            t, v = t[order], v[order]
        return t, v

    def _row_range(self, t0: float | None, t1: float | None) -> tuple[int, int]:
        """Chunk-aligned rows whose packets can hold data of host times [t0, t1)."""
        if t0 is None and t1 is None:
            return 0, self._n_rows
        margin = WINDOW_MARGIN_US + 3 * max(s.fit.residual_max_us for s in self.clock_segments)
        first = 0 if t0 is None else int(np.searchsorted(self._search_host, t0 - margin, "left"))
        last = self._n_rows if t1 is None else int(np.searchsorted(self._search_host, t1 + margin, "right"))
        return first // CHUNK_ROWS * CHUNK_ROWS, min(-(-last // CHUNK_ROWS) * CHUNK_ROWS, self._n_rows)

    def events(self, t0_us: int | None = None, t1_us: int | None = None) -> np.ndarray:
        """Valid polarity events with t0 <= t < t1 (host µs), time-sorted: fields t int64, x, y uint16, p uint8."""
        windowed = t0_us is not None or t1_us is not None
        first, last = self._row_range(t0_us, t1_us)
        blocks, capacity = [], 0
        sink = EventSink(t0_us, t1_us)
        tail_first = None  # host time of the first event of the last polarity packet read
        while first < last:
            pieces = [(fit, *self._decoder.group_ranges(a, b)) for a, b, fit in self._pieces(first, last)]
            bound = sum(piece[2] for piece in pieces)
            sink.start(_fresh_events(bound))
            capacity += bound
            for fit, ranges, _ in pieces:
                sink.fit = fit
                for a, b, header in ranges:
                    group = self._decoder.decode_rows(a, b, header, fit, sink=sink)
                    if group.first_event_device is not None:
                        tail_first = int(fit.to_host(group.first_event_device))
            blocks.append(sink.out[: sink.n])
            # a long last packet may start before t1 while arriving after the margin: read on until one does not
            if t1_us is None or tail_first is not None and tail_first >= t1_us:
                break
            first, last = last, min(last + CHUNK_ROWS, self._n_rows)
        out = blocks[0] if len(blocks) == 1 else np.concatenate(blocks or [np.zeros(0, EVENT_DTYPE)])
        if not windowed and len(out) == 0:
            raise self._error("no polarity events in the whole recording")
        if not sink.in_order:
            out = out[np.argsort(out["t"], kind="stable")]
        elif len(out) < capacity // 2:
            out = out.copy()  # do not keep the margins' memory alive
        return out

    def frames(self, t0_us: int | None = None, t1_us: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """APS frames with end-of-frame host time in [t0, t1): (int64 µs (N,), uint16 (N, HEIGHT, WIDTH)).

        A frame packet that arrived long after its end of frame (a stalled transfer) is found all the same: the read
        goes on past the window's margin until a frame at or after t1."""
        times, images, _ = self._frames(t0_us, t1_us)
        return times, images

    def frame_exposures(self, t0_us: int | None = None, t1_us: int | None = None) -> np.ndarray:
        """(N, 2) host µs [start, end] of exposure of the frames that ``frames(t0, t1)`` returns."""
        return self._frames(t0_us, t1_us)[2]

    def _frames(self, t0_us: int | None, t1_us: int | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        times, images, exposures = [], [], []
        first, last = self._row_range(t0_us, t1_us)
        newest = None  # host time of the latest frame read
        while first < last:
            for group, fit in self._groups(first, last, events=False):
                if not len(group.frame_device_t):
                    continue
                t = fit.to_host(group.frame_device_t)
                newest = int(t.max()) if newest is None else max(newest, int(t.max()))
                keep = np.ones(len(t), bool)
                if t0_us is not None:
                    keep &= t >= t0_us
                if t1_us is not None:
                    keep &= t < t1_us
                times.append(t[keep])
                exposures.append(fit.to_host(group.frame_exposure[keep]))
                images += [img for img, k in zip(group.frame_images, keep) if k]
            # a frame packet may arrive after the margin: read on until a frame at or after t1 (frames come in time
            # order) or, in a recording with few frames, until arrivals FRAME_READ_ON_US past t1
            if t1_us is None or newest is not None and newest >= t1_us:
                break
            if self._search_host[last - 1] >= t1_us + FRAME_READ_ON_US:
                break
            first, last = last, min(last + CHUNK_ROWS, self._n_rows)
        ft = np.concatenate(times) if times else np.zeros(0, np.int64)
        img = np.stack(images) if images else np.zeros((0, caer.HEIGHT, caer.WIDTH), np.uint16)
        exp = np.concatenate(exposures) if exposures else np.zeros((0, 2), np.int64)
        order = np.argsort(ft, kind="stable")
        return ft[order], img[order], exp[order]

    def scan(self) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        """Decode every row once and yield (event host µs, x, y, p, frame host µs), group by group.

        Afterwards ``diagnostics`` covers the whole file; memory stays bounded by one group.
        """
        for first in range(0, self._n_rows, 16 * CHUNK_ROWS):
            for group, fit in self._groups(first, min(first + 16 * CHUNK_ROWS, self._n_rows)):
                yield fit.to_host(group.device_t), group.x, group.y, group.p, fit.to_host(group.frame_device_t)

    @property
    def diagnostics(self) -> Diagnostics:
        """A copy of the counts so far."""
        d = self._diag
        return Diagnostics(**{k: (type(v)(v) if isinstance(v, (Counter, list)) else v) for k, v in d.__dict__.items()})

    @property
    def host_span_us(self) -> tuple[int, int]:
        """First and last packet arrival on the host clock."""
        valid = self._row_host[self._row_host > 0]
        return int(valid[0]), int(valid[-1])
