"""Read raw DDD17/DDD20 recordings lazily onto one timeline: host microseconds since the Unix epoch.

Rows of ``dvs/data`` are read in 128-row blocks (the dataset's chunks) and decoded a whole block range at a time
with NumPy views. Device timestamps are unwrapped with each packet's ``eoverflow`` and mapped onto the host clock by
a robust linear fit of packet arrival time against the packet's last device timestamp.
"""

from __future__ import annotations

import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from evsteer.data.ddd17 import caer
from evsteer.data.ddd17.writer import CHUNK_ROWS, EVENT_DTYPE

FIT_BLOCKS = 32  # blocks of 128 rows sampled over the recording for the clock fit
DECODE_BLOCKS = 16  # blocks decoded at once when scanning (bounds the memory of intermediates)
WINDOW_MARGIN_US = 50_000  # extra arrival time read before a window, on top of the fit's residuals
DAMAGE_EXAMPLES = 5


class RecordingError(ValueError):
    """A raw recording that cannot be read as asked; the message names the file and the problem."""


@dataclass
class Diagnostics:
    """What was skipped while decoding, for reasons other than the normal zero tail.

    Counts cover the rows decoded so far (``rows_decoded`` of ``rows``); ``Recording.scan()`` decodes all of them.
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
        out["special_events"] = dict(sorted(self.special_events.items()))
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
        shift = self.offset_us + self.slope * (d - self.device_ref_us).astype(np.float64)
        return d + np.rint(shift).astype(np.int64)

    def to_device(self, host_us: float) -> float:
        return self.device_ref_us + (host_us - self.device_ref_us - self.offset_us) / (1.0 + self.slope)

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
class _Block:
    """Decoded content of a range of rows, on the device clock."""

    device_t: np.ndarray  # int64 device µs of the polarity events
    x: np.ndarray
    y: np.ndarray
    p: np.ndarray
    packet_last_device: np.ndarray  # per polarity/frame packet: last device timestamp
    packet_host: np.ndarray  # per polarity/frame packet: host arrival µs
    first_event_device: int | None  # device time of the first event of the block's last polarity packet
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
        self._block_diagnostics: dict[int, Diagnostics] = {}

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
        self._empty_rows = int(np.count_nonzero(self._row_host <= 0))
        self._search_host = np.maximum.accumulate(np.where(self._row_host > 0, self._row_host, 0))

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> "Recording":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---------------------------------------------------------------- decoding
    def _read_rows(self, start: int, stop: int) -> np.ndarray:
        try:
            return self._file["dvs/data"][start:stop, 1:]
        except OSError as exc:
            raise self._error(f"rows {start}..{stop} of 'dvs/data' cannot be read ({exc})") from None

    def _damaged(self, diag: Diagnostics, row: int, problem: str) -> None:
        message = f"dvs/data row {row}: {problem}"
        if self.strict:
            raise self._error(message)
        diag.damaged_packets += 1
        if len(diag.damage_examples) < DAMAGE_EXAMPLES:
            diag.damage_examples.append(message)

    def _decode(self, block_start: int, block_stop: int) -> _Block:
        """Decode rows of blocks [block_start, block_stop) (block = 128 rows)."""
        start, stop = block_start * CHUNK_ROWS, min(block_stop * CHUNK_ROWS, self._n_rows)
        cells = self._read_rows(start, stop)
        host = self._row_host[start:stop]
        n = len(cells)
        header_len = np.fromiter((c.size for c in cells[:, 0]), np.int64, n)
        payload_len = np.fromiter((c.size for c in cells[:, 1]), np.int64, n)
        per_block: dict[int, Diagnostics] = {}

        def diag_of(row: int) -> Diagnostics:
            return per_block.setdefault(row // CHUNK_ROWS, Diagnostics())

        present = (host > 0) & (header_len > 0)
        ok = present.copy()
        for i in np.flatnonzero(present & (header_len != caer.HEADER_SIZE)):
            self._damaged(diag_of(start + i), start + i, f"header is {header_len[i]} bytes, expected {caer.HEADER_SIZE}")
            ok[i] = False
        headers = np.zeros(n, caer.HEADER_DTYPE)
        if ok.any():
            headers[ok] = np.concatenate(list(cells[ok, 0])).view(caer.HEADER_DTYPE)
        etype, esize = headers["etype"], headers["esize"].astype(np.int64)
        capacity, number = headers["ecapacity"].astype(np.int64), headers["enumber"].astype(np.int64)
        for i in np.flatnonzero(ok):
            problem = None
            expected_size = caer.EVENT_SIZES.get(int(etype[i]))
            if expected_size is None:
                problem = f"unknown event type {etype[i]}"
            elif esize[i] != expected_size:
                problem = f"{caer.ETYPE_NAMES[int(etype[i])]} events of {esize[i]} bytes, expected {expected_size}"
            elif payload_len[i] != capacity[i] * esize[i]:
                problem = f"payload is {payload_len[i]} bytes, header says ecapacity {capacity[i]} x esize {esize[i]}"
            elif not 0 <= number[i] <= capacity[i]:
                problem = f"enumber {number[i]} outside 0..ecapacity {capacity[i]}"
            if problem:
                self._damaged(diag_of(start + i), start + i, problem)
                ok[i] = False
        for i in range(n):
            d = diag_of(start + i)
            d.rows_decoded += 1
            if not present[i]:
                d.empty_rows += 1
            elif ok[i]:
                d.packets[int(etype[i])] += 1

        polarity = np.flatnonzero(ok & (etype == caer.POLARITY) & (number > 0))
        device_t, x, y, p = self._decode_polarity(cells[polarity, 1], headers[polarity], start + polarity, diag_of)
        first_event_device = None
        packet_last, packet_host = [], []
        if len(polarity):
            # raw timestamp words of each packet's last event (invalid ones included: they still carry time)
            overflow = headers["eoverflow"][polarity].astype(np.int64) << caer.TS_BITS
            last_ts = np.array([cells[i, 1][number[i] * 8 - 4 : number[i] * 8].view("<u4")[0] for i in polarity])
            packet_last.append((last_ts.astype(np.int64) & caer.TS_MASK) | overflow)
            packet_host.append(host[polarity])
            first_ts = int(cells[polarity[-1], 1][4:8].view("<u4")[0]) & caer.TS_MASK
            first_event_device = first_ts | int(overflow[-1])

        frame_rows = np.flatnonzero(ok & (etype == caer.FRAME) & (number > 0))
        frame_t, frame_exposure, frame_images, frame_host = [], [], [], []
        for i in frame_rows:
            words = cells[i, 1][: caer.FRAME_HEADER_SIZE].view("<u4").astype(np.int64)
            if words[5] != caer.WIDTH or words[6] != caer.HEIGHT:
                self._damaged(diag_of(start + i), start + i, f"frame of {words[5]}x{words[6]} pixels, expected 346x260")
                d = diag_of(start + i)
                d.packets[caer.FRAME] -= 1
                continue
            overflow = int(headers["eoverflow"][i]) << caer.TS_BITS
            t_end = words[2] | overflow
            exposure = [w | overflow for w in (words[3], words[4])]
            exposure = [e - (1 << caer.TS_BITS) if e > t_end and overflow else e for e in exposure]
            frame_t.append(t_end)
            frame_host.append(host[i])
            frame_exposure.append(exposure)
            frame_images.append(cells[i, 1][caer.FRAME_HEADER_SIZE :].view("<u2").reshape(caer.HEIGHT, caer.WIDTH))
        if frame_t:
            packet_last.append(np.array(frame_t, np.int64))
            packet_host.append(np.array(frame_host, np.int64))

        for i in np.flatnonzero(ok & (etype == caer.SPECIAL) & (number > 0)):
            words = cells[i, 1][: number[i] * 8].view("<u4").reshape(-1, 2)
            valid = (words[:, 0] & 1) == 1
            kinds = (words[valid, 0] >> 1) & 0x7F
            d = diag_of(start + i)
            for kind, count in zip(*np.unique(kinds, return_counts=True)):
                d.special_events[int(kind)] += int(count)
            d.clock_wraps += int(np.count_nonzero(kinds == caer.TIMESTAMP_WRAP))
            d.timestamp_resets += int(np.count_nonzero(kinds == caer.TIMESTAMP_RESET))

        for b, d in per_block.items():
            if b not in self._block_diagnostics:
                self._block_diagnostics[b] = d
        return _Block(
            device_t=device_t,
            x=x,
            y=y,
            p=p,
            packet_last_device=np.concatenate(packet_last) if packet_last else np.zeros(0, np.int64),
            packet_host=np.concatenate(packet_host) if packet_host else np.zeros(0, np.int64),
            first_event_device=first_event_device,
            frame_device_t=np.array(frame_t, np.int64),
            frame_images=frame_images,
            frame_exposure=np.array(frame_exposure, np.int64).reshape(-1, 2),
        )

    def _decode_polarity(self, payloads, headers, rows, diag_of):
        if len(payloads) == 0:
            empty = np.zeros(0, np.int64)
            return empty, empty.astype(np.uint16), empty.astype(np.uint16), empty.astype(np.uint8)
        capacity = headers["ecapacity"].astype(np.int64)
        number = headers["enumber"].astype(np.int64)
        words = np.concatenate(list(payloads)).view("<u4").reshape(-1, 2)
        starts = np.cumsum(capacity) - capacity
        if np.any(number < capacity):
            within = np.arange(len(words)) - np.repeat(starts, capacity)
            used = within < np.repeat(number, capacity)
            words = words[used]
            overflow = np.repeat(headers["eoverflow"].astype(np.int64), number)
            packet_of_event = np.repeat(np.arange(len(rows)), number)
        else:
            overflow = np.repeat(headers["eoverflow"].astype(np.int64), capacity)
            packet_of_event = np.repeat(np.arange(len(rows)), capacity)
        data, ts = words[:, 0], words[:, 1]
        device_t = (overflow << caer.TS_BITS) | (ts & caer.TS_MASK).astype(np.int64)
        x = (data >> 17).astype(np.uint16)
        y = ((data >> 2) & 0x7FFF).astype(np.uint16)
        keep = (data & 1) == 1
        invalid = ~keep
        outside = keep & ((x >= caer.WIDTH) | (y >= caer.HEIGHT))
        keep &= ~outside
        for kind, mask in (("invalid_events", invalid), ("out_of_bounds_events", outside)):
            if mask.any():
                per_packet = np.bincount(packet_of_event[mask], minlength=len(rows))
                for j in np.flatnonzero(per_packet):
                    d = diag_of(int(rows[j]))
                    setattr(d, kind, getattr(d, kind) + int(per_packet[j]))
        if not keep.all():
            device_t, x, y, data = device_t[keep], x[keep], y[keep], data[keep]
        p = ((data >> 1) & 1).astype(np.uint8)
        if len(device_t) > 1 and np.any(np.diff(device_t) < 0):
            diag_of(int(rows[0])).unsorted_packets += 1
            order = np.argsort(device_t, kind="stable")
            device_t, x, y, p = device_t[order], x[order], y[order], p[order]
        return device_t, x, y, p

    # ---------------------------------------------------------------- clock
    @property
    def clock(self) -> ClockFit:
        """The device -> host clock mapping (fitted once, on packets sampled over the whole recording)."""
        if self._clock is None:
            n_blocks = -(-self._n_rows // CHUNK_ROWS)
            picks = np.unique(np.linspace(0, n_blocks - 1, min(FIT_BLOCKS, n_blocks)).round().astype(int))
            device, host = [], []
            for b in picks:
                block = self._decode(int(b), int(b) + 1)
                device.append(block.packet_last_device)
                host.append(block.packet_host)
            device, host = np.concatenate(device), np.concatenate(host)
            if len(device) == 0:
                device, host = self._scan_for_timed_packets()
            order = np.argsort(device, kind="stable")
            self._clock = robust_clock_fit(device[order], host[order])
        return self._clock

    def _scan_for_timed_packets(self) -> tuple[np.ndarray, np.ndarray]:
        device, host = [], []
        for block in self._blocks(0, -(-self._n_rows // CHUNK_ROWS)):
            device.append(block.packet_last_device)
            host.append(block.packet_host)
        device, host = np.concatenate(device), np.concatenate(host)
        if len(device) == 0:
            raise self._error("no polarity events or frames in the whole recording")
        return device, host

    def _blocks(self, first: int, last: int):
        for b in range(first, last, DECODE_BLOCKS):
            yield self._decode(b, min(b + DECODE_BLOCKS, last))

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
        if np.any(np.diff(t) < 0):
            order = np.argsort(t, kind="stable")
            t, v = t[order], v[order]
        return t, v

    def _row_range(self, t0: float | None, t1: float | None) -> tuple[int, int]:
        """Blocks whose packets can hold events of host times [t0, t1)."""
        n_blocks = -(-self._n_rows // CHUNK_ROWS)
        if t0 is None and t1 is None:
            return 0, n_blocks
        margin = WINDOW_MARGIN_US + 3 * self.clock.residual_max_us
        first = 0 if t0 is None else int(np.searchsorted(self._search_host, t0 - margin, "left"))
        last = self._n_rows if t1 is None else int(np.searchsorted(self._search_host, t1 + margin, "right"))
        return first // CHUNK_ROWS, min(-(-last // CHUNK_ROWS), n_blocks)

    def events(self, t0_us: int | None = None, t1_us: int | None = None) -> np.ndarray:
        """Valid polarity events with t0 <= t < t1 (host µs), time-sorted: fields t (int64), x, y (uint16), p (uint8)."""
        clock = self.clock
        first, last = self._row_range(t0_us, t1_us)
        n_blocks = -(-self._n_rows // CHUNK_ROWS)
        parts = []
        while True:
            for block in self._blocks(first, last):
                t = clock.to_host(block.device_t)
                keep = slice(None)
                if t0_us is not None or t1_us is not None:
                    lo = -np.inf if t0_us is None else t0_us
                    hi = np.inf if t1_us is None else t1_us
                    keep = (t >= lo) & (t < hi)
                part = np.empty(len(t) if isinstance(keep, slice) else int(keep.sum()), EVENT_DTYPE)
                part["t"], part["x"], part["y"], part["p"] = t[keep], block.x[keep], block.y[keep], block.p[keep]
                parts.append(part)
                tail_first = block.first_event_device
            # a long last packet may start before t1 while arriving after the margin: read on until one does not
            if t1_us is None or last >= n_blocks or tail_first is None or clock.to_host(tail_first) >= t1_us:
                break
            first, last = last, min(last + DECODE_BLOCKS, n_blocks)
        out = np.concatenate(parts) if parts else np.zeros(0, EVENT_DTYPE)
        if t0_us is None and t1_us is None and len(out) == 0:
            raise self._error("no polarity events in the whole recording")
        if len(out) > 1 and np.any(np.diff(out["t"]) < 0):
            out = out[np.argsort(out["t"], kind="stable")]
        return out

    def frames(self, t0_us: int | None = None, t1_us: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """APS frames with end-of-frame host time in [t0, t1): (int64 µs (N,), uint16 (N, 260, 346))."""
        times, images = self._frames(t0_us, t1_us)
        return times, images

    def _frames(self, t0_us, t1_us, with_exposure: bool = False):
        clock = self.clock
        times, images, exposures = [], [], []
        for block in self._blocks(*self._row_range(t0_us, t1_us)):
            if not len(block.frame_device_t):
                continue
            t = clock.to_host(block.frame_device_t)
            keep = np.ones(len(t), bool)
            if t0_us is not None:
                keep &= t >= t0_us
            if t1_us is not None:
                keep &= t < t1_us
            times.append(t[keep])
            exposures.append(clock.to_host(block.frame_exposure[keep]))
            images += [img for img, k in zip(block.frame_images, keep) if k]
        ft = np.concatenate(times) if times else np.zeros(0, np.int64)
        img = np.stack(images) if images else np.zeros((0, caer.HEIGHT, caer.WIDTH), np.uint16)
        order = np.argsort(ft, kind="stable")
        if with_exposure:
            exp = np.concatenate(exposures) if exposures else np.zeros((0, 2), np.int64)
            return ft[order], img[order], exp[order]
        return ft[order], img[order]

    def frame_exposures(self, t0_us: int | None = None, t1_us: int | None = None) -> np.ndarray:
        """(N, 2) host µs [start, end] of exposure of the frames that ``frames(t0, t1)`` returns."""
        return self._frames(t0_us, t1_us, with_exposure=True)[2]

    def scan(self, window_us: int = 1_000_000):
        """Decode every row once and yield (host µs, x, y, p) event arrays block range by block range.

        Afterwards ``diagnostics`` covers the whole file. Memory stays bounded by ``DECODE_BLOCKS`` blocks.
        """
        clock = self.clock
        for block in self._blocks(0, -(-self._n_rows // CHUNK_ROWS)):
            yield clock.to_host(block.device_t), block.x, block.y, block.p, clock.to_host(block.frame_device_t)

    @property
    def diagnostics(self) -> Diagnostics:
        total = Diagnostics(rows=self._n_rows, tail_rows=self._tail_rows)
        for d in self._block_diagnostics.values():
            total.rows_decoded += d.rows_decoded
            total.empty_rows += d.empty_rows
            total.packets.update(d.packets)
            total.damaged_packets += d.damaged_packets
            total.damage_examples += d.damage_examples[: DAMAGE_EXAMPLES - len(total.damage_examples)]
            total.invalid_events += d.invalid_events
            total.out_of_bounds_events += d.out_of_bounds_events
            total.special_events.update(d.special_events)
            total.clock_wraps += d.clock_wraps
            total.timestamp_resets += d.timestamp_resets
            total.unsorted_packets += d.unsorted_packets
        return total

    @property
    def host_span_us(self) -> tuple[int, int]:
        """First and last packet arrival on the host clock."""
        valid = self._row_host[self._row_host > 0]
        return int(valid[0]), int(valid[-1])
