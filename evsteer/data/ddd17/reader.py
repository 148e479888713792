"""Read raw DDD17/DDD20 recordings lazily onto one timeline: host microseconds since the Unix epoch.

Rows of ``dvs/data`` are read in chunk-aligned slices and decoded in groups of rows holding about a megabyte of
payload, with NumPy views: small enough that every intermediate stays in cache. Device timestamps are unwrapped with each packet's ``eoverflow`` and mapped onto the host clock by
a robust linear fit of packet arrival time against the packet's last device timestamp.
"""

from __future__ import annotations

import mmap
import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from evsteer.data.ddd17 import caer
from evsteer.data.ddd17.writer import CHUNK_ROWS, EVENT_DTYPE

FIT_SAMPLES = 1024  # rows sampled over the recording for the clock fit ...
FIT_RUN = 8  # ... in runs of this many consecutive rows
GROUP_BYTES = 1 << 20  # payload bytes decoded at once (about 128k events)
WINDOW_MARGIN_US = 50_000  # extra arrival time read before a window, on top of the fit's residuals
DAMAGE_EXAMPLES = 5
SPECIAL_NAMES = {0: "timestamp_wrap", 1: "timestamp_reset", 2: "external_falling", 3: "external_rising",
                 4: "external_pulse", 5: "row_only"}


_EXPECTED_SIZE = np.array([caer.EVENT_SIZES[k] for k in range(len(caer.EVENT_SIZES))], np.int64)


def _packet_problem(header: np.void, payload_len: int) -> str:
    """Why a packet with a 28-byte header cannot be decoded."""
    etype, esize = int(header["etype"]), int(header["esize"])
    capacity, number = int(header["ecapacity"]), int(header["enumber"])
    if etype not in caer.EVENT_SIZES:
        return f"unknown event type {etype}"
    if esize != caer.EVENT_SIZES[etype]:
        return f"{caer.ETYPE_NAMES[etype]} events of {esize} bytes, expected {caer.EVENT_SIZES[etype]}"
    if payload_len != capacity * esize:
        return f"payload is {payload_len} bytes, header says ecapacity {capacity} x esize {esize}"
    return f"enumber {number} outside 0..ecapacity {capacity}"


def _fresh_events(n: int) -> np.ndarray:
    """An uninitialised event array; large ones in anonymous pages that NumPy does not advise for huge pages.

    Measured on our 2-core VMs for a 130 MB result: allocating and filling costs ~0.25 s in anonymous pages against
    ~0.7 s with ``np.empty`` (huge-page compaction on first touch), a third of the whole decode time.
    """
    size = n * EVENT_DTYPE.itemsize
    if size < 1 << 22:
        return np.empty(n, EVENT_DTYPE)
    return np.frombuffer(mmap.mmap(-1, size), EVENT_DTYPE)


class RecordingError(ValueError):
    """A raw recording that cannot be read as asked; the message names the file and the problem."""


@dataclass
class Diagnostics:
    """What was skipped while decoding, for reasons other than the normal zero tail.

    Counts cover the rows decoded so far, each row once (``rows_decoded`` of ``rows``); ``Recording.scan()`` decodes
    all of them.
    """

    rows: int = 0
    tail_rows: int = 0
    empty_rows: int = 0
    rows_decoded: int = 0
    packets: Counter = field(default_factory=Counter)
    damaged_packets: int = 0
    damage_examples: list[str] = field(default_factory=list)
    invalid_events: int = 0
    out_of_bounds_events: int = 0
    special_events: Counter = field(default_factory=Counter)
    clock_wraps: int = 0
    timestamp_resets: int = 0
    unsorted_packets: int = 0

    def as_dict(self) -> dict:
        out = {k: v for k, v in self.__dict__.items()}
        out["packets"] = {caer.ETYPE_NAMES.get(k, str(k)): v for k, v in sorted(self.packets.items())}
        out["special_events"] = {SPECIAL_NAMES.get(k, f"type {k}"): v for k, v in sorted(self.special_events.items())}
        return out


@dataclass(frozen=True)
class ClockFit:
    """host µs = device µs + offset_us + slope * (device µs - device_ref_us), fitted over sampled packets."""

    offset_us: float
    slope: float
    device_ref_us: int
    packets_used: int
    packets_rejected: int
    residual_mad_us: float
    residual_max_us: float

    def to_host(self, device_us: np.ndarray) -> np.ndarray:
        d = np.asarray(device_us, np.int64)
        shift = d.astype(np.float64)
        shift -= self.device_ref_us
        shift *= self.slope
        shift += self.offset_us
        np.rint(shift, out=shift)
        return d + shift.astype(np.int64)

    @property
    def drift_ppm(self) -> float:
        return self.slope * 1e6


def robust_clock_fit(device_us: np.ndarray, host_us: np.ndarray, iterations: int = 4) -> ClockFit:
    """Fit host - device = offset + slope * device, rejecting outliers beyond 5 robust sigmas (min 1 ms)."""
    device_us = np.asarray(device_us, np.int64)
    delta = (np.asarray(host_us, np.int64) - device_us).astype(np.float64)
    ref = int(device_us[0])
    x = (device_us - ref).astype(np.float64)
    keep = np.ones(len(x), bool)
    slope, offset = 0.0, float(np.median(delta))
    for _ in range(iterations):
        if np.ptp(x[keep]) > 1e6 and keep.sum() >= 3:
            slope, offset = np.polyfit(x[keep], delta[keep], 1)
        else:
            slope, offset = 0.0, float(np.median(delta[keep]))
        residual = delta - (offset + slope * x)
        offset += float(np.median(residual[keep]))
        residual = delta - (offset + slope * x)
        mad = float(np.median(np.abs(residual[keep]))) * 1.4826
        keep = np.abs(residual) <= max(5 * mad, 1_000.0)
    residual = delta - (offset + slope * x)
    return ClockFit(
        offset_us=float(offset),
        slope=float(slope),
        device_ref_us=ref,
        packets_used=int(keep.sum()),
        packets_rejected=int((~keep).sum()),
        residual_mad_us=float(np.median(np.abs(residual[keep])) * 1.4826),
        residual_max_us=float(np.abs(residual[keep]).max()),
    )


@dataclass
class _Group:
    """Decoded content of a range of rows: polarity events on the device clock, frames, packet timing."""

    device_t: np.ndarray  # int64 device µs of the valid polarity events
    x: np.ndarray
    y: np.ndarray
    p: np.ndarray
    first_event_device: int | None  # device time of the first event of the group's last polarity packet
    frame_device_t: np.ndarray
    frame_images: list[np.ndarray]
    frame_exposure: np.ndarray  # (n, 2) device µs start/end exposure


class Recording:
    """A raw DDD17/DDD20 recording opened for reading; use as a context manager.

    ``strict=True`` raises on the first damaged packet instead of skipping and counting it.
    """

    def __init__(self, path: str | os.PathLike, strict: bool = False):
        self.path = Path(path)
        self.strict = strict
        self._file = self._open()
        try:
            self._index_rows()
        except Exception:
            self._file.close()
            raise
        self._clock: ClockFit | None = None
        self._diag = Diagnostics(rows=self._n_rows, tail_rows=self._tail_rows)
        self._seen = np.zeros(self._n_rows, bool)  # rows already counted in the diagnostics ...
        self._events_seen = np.zeros(self._n_rows, bool)  # ... and rows whose events were counted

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

    def __enter__(self) -> "Recording":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---------------------------------------------------------------- decoding
    def _read(self, start: int, stop: int, columns: slice | int) -> np.ndarray:
        try:
            return self._dvs_data[start:stop, columns]
        except OSError as exc:
            raise self._error(f"rows {start}..{stop} of 'dvs/data' cannot be read ({exc})") from None

    def _damaged(self, row: int, problem: str, count: bool) -> None:
        message = f"dvs/data row {row}: {problem}"
        if self.strict:
            raise self._error(message)
        if count:
            self._diag.damaged_packets += 1
            if len(self._diag.damage_examples) < DAMAGE_EXAMPLES:
                self._diag.damage_examples.append(message)

    def _parse_headers(self, start: int, header_cells: np.ndarray, payload_len: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Headers of rows start.. and which rows hold a sound packet (damage reported for rows not yet seen)."""
        n = len(header_cells)
        host = self._row_host[start : start + n]
        new = ~self._seen[start : start + n]
        header_len = np.fromiter((c.size for c in header_cells), np.int64, n)
        present = (host > 0) & (header_len > 0)
        ok = present & (header_len == caer.HEADER_SIZE)
        for i in np.flatnonzero(present & ~ok):  # counted once, when the payloads are parsed too
            self._damaged(start + i, f"header is {header_len[i]} bytes, expected {caer.HEADER_SIZE}",
                          new[i] and payload_len is not None)
        headers = np.zeros(n, caer.HEADER_DTYPE)
        if ok.any():
            headers[ok] = np.concatenate(list(header_cells[ok])).view(caer.HEADER_DTYPE)
        if payload_len is None:
            return headers, ok
        etype, esize = headers["etype"].astype(np.int64), headers["esize"].astype(np.int64)
        capacity, number = headers["ecapacity"].astype(np.int64), headers["enumber"].astype(np.int64)
        known = (etype >= 0) & (etype < len(_EXPECTED_SIZE))
        expected_size = np.where(known, _EXPECTED_SIZE[np.clip(etype, 0, len(_EXPECTED_SIZE) - 1)], -1)
        sound = known & (esize == expected_size) & (payload_len == capacity * esize) & (number >= 0) & (number <= capacity)
        for i in np.flatnonzero(ok & ~sound):
            self._damaged(start + i, _packet_problem(headers[i], int(payload_len[i])), new[i])
        ok &= sound
        self._diag.rows_decoded += int(new.sum())
        self._diag.empty_rows += int((new & ~present).sum())
        for kind, count in zip(*np.unique(etype[ok & new], return_counts=True)):
            self._diag.packets[int(kind)] += int(count)
        return headers, ok

    def _groups(self, first: int, last: int):
        """Row ranges of about GROUP_BYTES of payload within [first, last), their header cells, and an event bound."""
        header_cells = self._read(first, last, 1)
        headers, ok = self._parse_headers(first, header_cells, None)
        weight = np.where(ok, np.clip(headers["ecapacity"].astype(np.int64) * headers["esize"], 0, None), 0) + 64
        polarity = ok & (headers["etype"] == caer.POLARITY)
        n_events = int(np.clip(headers["enumber"][polarity].astype(np.int64), 0, None).sum())
        cuts = np.searchsorted(np.cumsum(weight), np.arange(GROUP_BYTES, weight.sum() + GROUP_BYTES, GROUP_BYTES))
        bounds = np.unique(np.r_[0, np.minimum(cuts + 1, len(weight)), len(weight)])
        ranges = [(first + int(a), first + int(b), header_cells[a:b]) for a, b in zip(bounds[:-1], bounds[1:])]
        return ranges, n_events

    def _decode(self, start: int, stop: int, header_cells: np.ndarray, events: bool = True) -> _Group:
        """Decode rows [start, stop) (polarity events only if ``events``); diagnostics count each row, and each
        row's events, once however often they are decoded."""
        payloads = self._read(start, stop, 2)
        n = len(payloads)
        payload_len = np.fromiter((c.size for c in payloads), np.int64, n)
        headers, ok = self._parse_headers(start, header_cells, payload_len)
        new = ~self._seen[start:stop]
        etype, number = headers["etype"], headers["enumber"].astype(np.int64)

        polarity = np.flatnonzero(ok & (etype == caer.POLARITY) & (number > 0) & events)
        new_events = ~self._events_seen[start:stop]
        device_t, x, y, p = self._decode_polarity(payloads[polarity], headers[polarity], new_events[polarity])
        first_event_device = None
        if len(polarity):
            last = polarity[-1]
            first_ts = int(payloads[last][4:8].view("<u4")[0]) & caer.TS_MASK
            first_event_device = first_ts | int(headers["eoverflow"][last]) << caer.TS_BITS

        frame_t, frame_exposure, frame_images = [], [], []
        for i in np.flatnonzero(ok & (etype == caer.FRAME) & (number > 0)):
            words = payloads[i][: caer.FRAME_HEADER_SIZE].view("<u4").astype(np.int64)
            if words[5] != caer.WIDTH or words[6] != caer.HEIGHT:
                self._damaged(start + i, f"frame of {words[5]}x{words[6]} pixels, expected 346x260", new[i])
                continue
            overflow = int(headers["eoverflow"][i]) << caer.TS_BITS
            t_end = words[2] | overflow
            exposure = [w | overflow for w in (words[3], words[4])]
            frame_t.append(t_end)
            frame_exposure.append([e - (1 << caer.TS_BITS) if e > t_end and overflow else e for e in exposure])
            frame_images.append(payloads[i][caer.FRAME_HEADER_SIZE :].view("<u2").reshape(caer.HEIGHT, caer.WIDTH))

        for i in np.flatnonzero(ok & (etype == caer.SPECIAL) & (number > 0) & new):
            words = payloads[i][: number[i] * 8].view("<u4").reshape(-1, 2)
            kinds = (words[(words[:, 0] & 1) == 1, 0] >> 1) & 0x7F
            for kind, count in zip(*np.unique(kinds, return_counts=True)):
                self._diag.special_events[int(kind)] += int(count)
            self._diag.clock_wraps += int(np.count_nonzero(kinds == caer.TIMESTAMP_WRAP))
            self._diag.timestamp_resets += int(np.count_nonzero(kinds == caer.TIMESTAMP_RESET))

        self._seen[start:stop] = True
        if events:
            self._events_seen[start:stop] = True
        return _Group(
            device_t=device_t,
            x=x,
            y=y,
            p=p,
            first_event_device=first_event_device,
            frame_device_t=np.array(frame_t, np.int64),
            frame_images=frame_images,
            frame_exposure=np.array(frame_exposure, np.int64).reshape(-1, 2),
        )

    def _decode_polarity(self, payloads: np.ndarray, headers: np.ndarray, new: np.ndarray):
        """Valid, on-sensor events of polarity packets, time-sorted; invalid ones counted for rows not yet seen."""
        if len(payloads) == 0:
            empty = np.zeros(0, np.int64)
            return empty, empty.astype(np.uint16), empty.astype(np.uint16), empty.astype(np.uint8)
        capacity = headers["ecapacity"].astype(np.int64)
        number = headers["enumber"].astype(np.int64)
        words = np.concatenate(list(payloads)).view("<u4").reshape(-1, 2)
        if np.any(number < capacity):
            within = np.arange(len(words)) - np.repeat(np.cumsum(capacity) - capacity, capacity)
            words = words[within < np.repeat(number, capacity)]
        data, ts = words[:, 0], words[:, 1]
        device_t = ts.astype(np.int64)
        device_t &= caer.TS_MASK
        overflow = headers["eoverflow"].astype(np.int64) << caer.TS_BITS
        device_t |= overflow[0] if np.all(overflow == overflow[0]) else np.repeat(overflow, number)
        x = (data >> 17).astype(np.uint16)
        y = ((data >> 2) & 0x7FFF).astype(np.uint16)
        p = ((data >> 1) & 1).astype(np.uint8)
        keep = (data & 1).astype(bool)
        outside = (x >= caer.WIDTH) | (y >= caer.HEIGHT)
        if outside.any() or not keep.all():
            outside &= keep
            counted = np.repeat(new, number)
            self._diag.invalid_events += int((~keep & counted).sum())
            self._diag.out_of_bounds_events += int((outside & counted).sum())
            keep &= ~outside
            device_t, x, y, p = device_t[keep], x[keep], y[keep], p[keep]
        if len(device_t) > 1 and (device_t[1:] < device_t[:-1]).any():
            self._diag.unsorted_packets += int(new.any())
            order = np.argsort(device_t, kind="stable")
            device_t, x, y, p = device_t[order], x[order], y[order], p[order]
        return device_t, x, y, p

    def _decoded(self, first: int, last: int, events: bool = True):
        """Decoded groups of rows [first, last), in order."""
        ranges, _ = self._groups(first, last)
        for a, b, header_cells in ranges:
            yield self._decode(a, b, header_cells, events)

    # ---------------------------------------------------------------- clock
    @property
    def clock(self) -> ClockFit:
        """The device -> host clock mapping (fitted once, on packets sampled over the whole recording)."""
        if self._clock is None:
            n_runs = max(1, min(FIT_SAMPLES // FIT_RUN, self._n_rows // FIT_RUN))
            starts = np.unique(np.linspace(0, max(self._n_rows - FIT_RUN, 0), n_runs).astype(int))
            device, host = zip(*(self._clock_samples(int(a), int(a) + FIT_RUN) for a in starts))
            device, host = np.concatenate(device), np.concatenate(host)
            if len(device) == 0:
                device, host = zip(*(self._clock_samples(a, a + CHUNK_ROWS) for a in range(0, self._n_rows, CHUNK_ROWS)))
                device, host = np.concatenate(device), np.concatenate(host)
            if len(device) == 0:
                for _ in self._decoded(0, self._n_rows):  # counts the damage (raises on it when strict)
                    pass
                raise self._error("no polarity events or frames in the whole recording")
            order = np.argsort(device, kind="stable")
            self._clock = robust_clock_fit(device[order], host[order])
        return self._clock

    def _clock_samples(self, start: int, stop: int) -> tuple[np.ndarray, np.ndarray]:
        """(last device µs, host arrival µs) of the sound polarity and frame packets among rows [start, stop)."""
        cells = self._read(start, min(stop, self._n_rows), slice(1, 3))
        device, host = [], []
        for row, (header, payload) in enumerate(cells, start):
            if header.size != caer.HEADER_SIZE or self._row_host[row] <= 0:
                continue
            h = header.view(caer.HEADER_DTYPE)[0]
            if h["etype"] == caer.POLARITY and 0 < h["enumber"] <= h["ecapacity"] and payload.size == h["ecapacity"] * 8:
                ts = payload[h["enumber"] * 8 - 4 : h["enumber"] * 8].view("<u4")[0]
            elif h["etype"] == caer.FRAME and payload.size == caer.FRAME_SIZE:
                ts = payload[8:12].view("<u4")[0]
            else:
                continue
            device.append(int(h["eoverflow"]) << caer.TS_BITS | int(ts) & caer.TS_MASK)
            host.append(self._row_host[row])
        return np.array(device, np.int64), np.array(host, np.int64)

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
        margin = WINDOW_MARGIN_US + 3 * self.clock.residual_max_us
        first = 0 if t0 is None else int(np.searchsorted(self._search_host, t0 - margin, "left"))
        last = self._n_rows if t1 is None else int(np.searchsorted(self._search_host, t1 + margin, "right"))
        return first // CHUNK_ROWS * CHUNK_ROWS, min(-(-last // CHUNK_ROWS) * CHUNK_ROWS, self._n_rows)

    def events(self, t0_us: int | None = None, t1_us: int | None = None) -> np.ndarray:
        """Valid polarity events with t0 <= t < t1 (host µs), time-sorted: fields t (int64), x, y (uint16), p (uint8)."""
        clock = self.clock
        windowed = t0_us is not None or t1_us is not None
        lo = -np.inf if t0_us is None else t0_us
        hi = np.inf if t1_us is None else t1_us
        first, last = self._row_range(t0_us, t1_us)
        segments, capacity = [], 0
        tail_first = None  # device time of the first event of the last polarity packet read
        while first < last:
            ranges, bound = self._groups(first, last)
            out = _fresh_events(bound)
            capacity += bound
            n = 0
            for a, b, header_cells in ranges:
                group = self._decode(a, b, header_cells)
                t, x, y, p = clock.to_host(group.device_t), group.x, group.y, group.p
                if windowed and len(t) and not (t[0] >= lo and t[-1] < hi):  # sorted: only edge groups need a mask
                    keep = (t >= lo) & (t < hi)
                    t, x, y, p = t[keep], x[keep], y[keep], p[keep]
                part = out[n : n + len(t)]
                part["t"], part["x"], part["y"], part["p"] = t, x, y, p
                n += len(t)
                if group.first_event_device is not None:
                    tail_first = group.first_event_device
            segments.append(out[:n])
            # a long last packet may start before t1 while arriving after the margin: read on until one does not
            if t1_us is None or tail_first is not None and clock.to_host(tail_first) >= t1_us:
                break
            first, last = last, min(last + CHUNK_ROWS, self._n_rows)
        out = segments[0] if len(segments) == 1 else np.concatenate(segments or [np.zeros(0, EVENT_DTYPE)])
        if not windowed and len(out) == 0:
            raise self._error("no polarity events in the whole recording")
        if len(out) > 1 and (out["t"][1:] < out["t"][:-1]).any():
            out = out[np.argsort(out["t"], kind="stable")]
        elif len(out) < capacity // 2:
            out = out.copy()  # do not keep the margins' memory alive
        return out

    def frames(self, t0_us: int | None = None, t1_us: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """APS frames with end-of-frame host time in [t0, t1): (int64 µs (N,), uint16 (N, 260, 346))."""
        times, images, _ = self._frames(t0_us, t1_us)
        return times, images

    def frame_exposures(self, t0_us: int | None = None, t1_us: int | None = None) -> np.ndarray:
        """(N, 2) host µs [start, end] of exposure of the frames that ``frames(t0, t1)`` returns."""
        return self._frames(t0_us, t1_us)[2]

    def _frames(self, t0_us, t1_us) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        clock = self.clock
        times, images, exposures = [], [], []
        for group in self._decoded(*self._row_range(t0_us, t1_us), events=False):
            if not len(group.frame_device_t):
                continue
            t = clock.to_host(group.frame_device_t)
            keep = np.ones(len(t), bool)
            if t0_us is not None:
                keep &= t >= t0_us
            if t1_us is not None:
                keep &= t < t1_us
            times.append(t[keep])
            exposures.append(clock.to_host(group.frame_exposure[keep]))
            images += [img for img, k in zip(group.frame_images, keep) if k]
        ft = np.concatenate(times) if times else np.zeros(0, np.int64)
        img = np.stack(images) if images else np.zeros((0, caer.HEIGHT, caer.WIDTH), np.uint16)
        exp = np.concatenate(exposures) if exposures else np.zeros((0, 2), np.int64)
        order = np.argsort(ft, kind="stable")
        return ft[order], img[order], exp[order]

    def scan(self):
        """Decode every row once and yield (event host µs, x, y, p, frame host µs), group by group.

        Afterwards ``diagnostics`` covers the whole file; memory stays bounded by one group.
        """
        clock = self.clock
        for first in range(0, self._n_rows, 16 * CHUNK_ROWS):
            for group in self._decoded(first, min(first + 16 * CHUNK_ROWS, self._n_rows)):
                yield clock.to_host(group.device_t), group.x, group.y, group.p, clock.to_host(group.frame_device_t)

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
