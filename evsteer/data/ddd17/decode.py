"""Decode rows of ``dvs/data`` into device-clock events and frames, counting what is skipped and why.

Rows are decoded in groups holding about a megabyte of payload, their cells taken in place from the file where
``heap`` can, polarity events in one fused pass (``polarity``). Device timestamps are unwrapped with each packet's
``eoverflow``; ``decode_rows`` gives them on the device clock, or writes them on the host clock into an
``EventSink``.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from itertools import pairwise
from typing import NamedTuple

import h5py
import numpy as np

from evsteer.data.ddd17 import caer
from evsteer.data.ddd17.clock import ClockFit
from evsteer.data.ddd17.heap import HeapCells
from evsteer.data.ddd17.polarity import EventSink, TimeBounds, decode_device, packet_words

GROUP_BYTES = 1 << 20  # payload bytes per group (about 128k events); unsorted_packets counts groups and
# damage_examples come in group order, so this size is part of the diagnostics (16 MB groups: 60 M events in 0.69 s
# instead of 0.81 s on our 2-core VMs, with other counts)
DAMAGE_EXAMPLES = 5
SPECIAL_NAMES = {
    0: "timestamp_wrap",
    1: "timestamp_reset",
    2: "external_falling",
    3: "external_rising",
    4: "external_pulse",
    5: "row_only",
}

_EXPECTED_SIZE = np.array([caer.EVENT_SIZES[k] for k in range(len(caer.EVENT_SIZES))], np.int64)


@dataclass
class Diagnostics:
    """What was skipped while decoding, for reasons other than the normal zero tail.

    Counts cover the rows decoded so far, each row once (``rows_decoded`` of ``rows``); ``Recording.scan()`` decodes
    all of them. ``damaged_packets`` are packets skipped whole: a header that disagrees with its payload, or
    timestamps outside what the packet's arrival allows (seen once its events, or its frame, are decoded).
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
        """Plain values with packet and special-event types by name, for JSON and printing."""
        out = {k: v for k, v in self.__dict__.items()}
        out["packets"] = {caer.ETYPE_NAMES.get(k, str(k)): v for k, v in sorted(self.packets.items())}
        out["special_events"] = {SPECIAL_NAMES.get(k, f"type {k}"): v for k, v in sorted(self.special_events.items())}
        return out


class Headers(NamedTuple):
    """Packet headers of a range of rows: ``parsed`` where the cell is HEADER_SIZE bytes (else zeros), cell sizes."""

    parsed: np.ndarray
    size: np.ndarray


@dataclass
class DecodedGroup:
    """Decoded content of a range of rows: polarity events on the device clock, frames, packet timing."""

    device_t: np.ndarray  # int64 device µs of the valid polarity events
    x: np.ndarray
    y: np.ndarray
    p: np.ndarray
    first_event_device: int | None  # device time of the first event of the group's last polarity packet
    frame_device_t: np.ndarray
    frame_images: list[np.ndarray]
    frame_exposure: np.ndarray  # (n, 2) device µs start/end exposure


def _special_kinds(payload: np.ndarray, number: int) -> np.ndarray:
    """Types (bits 1..7) of the valid events of a special packet's payload."""
    data = payload[: number * 8].view("<u4")[::2]
    return (data[(data & 1) == 1] >> 1) & 0x7F


def _sound(headers: np.ndarray, payload_len: np.ndarray) -> np.ndarray:
    """Which parsed headers describe the payload stored with them: a known type, its event size, ``ecapacity`` events
    of payload and 0 <= ``enumber`` <= ``ecapacity``; the sizes that allocations are made from are checked here."""
    etype, esize = headers["etype"].astype(np.int64), headers["esize"].astype(np.int64)
    capacity, number = headers["ecapacity"].astype(np.int64), headers["enumber"].astype(np.int64)
    known = (etype >= 0) & (etype < len(_EXPECTED_SIZE))
    expected_size = np.where(known, _EXPECTED_SIZE[np.clip(etype, 0, len(_EXPECTED_SIZE) - 1)], -1)
    return known & (esize == expected_size) & (payload_len == capacity * esize) & (number >= 0) & (number <= capacity)


def _outside_problem(kind: str, device: np.ndarray, lo: int, hi: int, arrival_us: int) -> str:
    """Why a packet's timestamps are not believed: where they lie against where its arrival puts them."""
    return (
        f"{kind} timestamps {int(device.min())}..{int(device.max())} us (device) outside {lo}..{hi} us, where its "
        f"arrival at host {arrival_us} us and the clock fit put them"
    )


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


def _bounds(fit: ClockFit | None, arrival_us: np.ndarray) -> TimeBounds:
    """The device times that packets arriving at ``arrival_us`` may hold on the clock ``fit`` (any, without one)."""
    if fit is None:
        return TimeBounds.unbounded(len(arrival_us))
    return TimeBounds(*fit.expected_device(arrival_us), np.zeros(len(arrival_us), bool))


class PacketDecoder:
    """Decoder of one recording's ``dvs/data`` rows; it remembers which rows it has counted, so that reading a row
    again (overlapping windows, frames then events) never counts its damage twice.

    ``row_host`` holds the rows' host arrival µs (0 for an empty row) and its length is the number of data rows;
    ``error`` turns a problem into the exception to raise (on unreadable rows, and on damage when ``strict``);
    ``rotate180`` turns events and frames of a camera mounted upside down the right way up.
    """

    def __init__(
        self,
        data: h5py.Dataset,
        row_host: np.ndarray,
        diagnostics: Diagnostics,
        strict: bool,
        error: Callable[[str], Exception],
        rotate180: bool = False,
    ):
        self._data = data
        self._heap = HeapCells(data) if HeapCells.usable(data) else None
        self._rotate180 = rotate180
        self._row_host = row_host
        self._diag = diagnostics
        self._strict = strict
        self._error = error
        self._seen = np.zeros(len(row_host), bool)  # rows already counted in the diagnostics ...
        self._events_seen = np.zeros(len(row_host), bool)  # ... and rows whose events were counted

    def _read(self, start: int, stop: int, columns: slice | int) -> np.ndarray:
        try:
            return self._data[start:stop, columns]
        except OSError as exc:
            raise self._error(f"rows {start}..{stop} of 'dvs/data' cannot be read ({exc})") from None

    def _cells(self, start: int, stop: int, column: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cells of rows [start, stop) of ``column`` as (bytes, offset of each cell, its length): in place in the
        mapped file where ``heap`` can find them, else read through h5py and joined."""
        found = None if self._heap is None else self._heap.read(start, stop, column)
        if found is not None:
            return found
        cells = self._read(start, stop, column)
        lengths = np.fromiter((c.size for c in cells), np.int64, len(cells))
        return np.concatenate([np.zeros(0, np.uint8), *cells]), np.cumsum(lengths) - lengths, lengths

    def _headers(self, first: int, last: int) -> Headers:
        """The packet headers of rows [first, last), parsed where their cell is HEADER_SIZE bytes."""
        buf, offsets, size = self._cells(first, last, 1)
        parsed = np.zeros(len(size), caer.HEADER_DTYPE)
        whole = np.flatnonzero(size == caer.HEADER_SIZE)
        parsed[whole] = buf[offsets[whole, None] + np.arange(caer.HEADER_SIZE)].reshape(-1).view(caer.HEADER_DTYPE)
        return Headers(parsed, size)

    def _damaged(self, row: int, problem: str, count: bool) -> None:
        message = f"dvs/data row {row}: {problem}"
        if self._strict:
            raise self._error(message)
        if count:
            self._diag.damaged_packets += 1
            if len(self._diag.damage_examples) < DAMAGE_EXAMPLES:
                self._diag.damage_examples.append(message)

    def _check(self, start: int, header: Headers, payload_len: np.ndarray | None) -> np.ndarray:
        """Which rows start.. hold a sound packet (damage reported for rows not yet seen)."""
        headers, header_len = header
        n = len(headers)
        host = self._row_host[start : start + n]
        new = ~self._seen[start : start + n]
        present = (host > 0) & (header_len > 0)
        ok = present & (header_len == caer.HEADER_SIZE)
        for i in np.flatnonzero(present & ~ok):  # counted once, when the payloads are parsed too
            self._damaged(
                start + i,
                f"header is {header_len[i]} bytes, expected {caer.HEADER_SIZE}",
                new[i] and payload_len is not None,
            )
        if payload_len is None:
            return ok
        etype = headers["etype"].astype(np.int64)
        sound = _sound(headers, payload_len)
        for i in np.flatnonzero(ok & ~sound):
            self._damaged(start + i, _packet_problem(headers[i], int(payload_len[i])), new[i])
        ok &= sound
        self._diag.rows_decoded += int(new.sum())
        self._diag.empty_rows += int((new & ~present).sum())
        counts = np.bincount(etype[ok & new], minlength=len(_EXPECTED_SIZE))  # ok: a known type, 0..4
        for kind in np.flatnonzero(counts):
            self._diag.packets[int(kind)] += int(counts[kind])
        return ok

    def _payload_lengths(self, first: int, last: int) -> np.ndarray:
        """Stored payload bytes of rows [first, last): from the cells' references where ``heap`` reads them (no
        payload read), else from the payloads read through h5py."""
        lengths = None if self._heap is None else self._heap.lengths(first, last, 2)
        return self._cells(first, last, 2)[2] if lengths is None else lengths

    def group_ranges(self, first: int, last: int) -> tuple[list[tuple[int, int, Headers]], int]:
        """Row ranges of about GROUP_BYTES of payload within [first, last), their headers, and an event bound.

        The bound, which ``Recording.events()`` allocates, counts only packets whose header matches the payload
        stored with it: a damaged ``enumber`` or ``ecapacity`` (up to 2^31 - 1) allocates nothing."""
        header = self._headers(first, last)
        headers = header.parsed
        ok = self._check(first, header, None) & _sound(headers, self._payload_lengths(first, last))
        weight = np.where(ok, headers["ecapacity"].astype(np.int64) * headers["esize"], 0) + 64
        polarity = ok & (headers["etype"] == caer.POLARITY)
        n_events = int(np.clip(headers["enumber"][polarity].astype(np.int64), 0, None).sum())
        cuts = np.searchsorted(np.cumsum(weight), np.arange(GROUP_BYTES, weight.sum() + GROUP_BYTES, GROUP_BYTES))
        bounds = np.unique(np.r_[0, np.minimum(cuts + 1, len(weight)), len(weight)])
        ranges = [
            (first + int(a), first + int(b), Headers(headers[a:b], header.size[a:b])) for a, b in pairwise(bounds)
        ]
        return ranges, n_events

    def decode_rows(
        self,
        start: int,
        stop: int,
        header: Headers,
        fit: ClockFit | None,
        events: bool = True,
        sink: EventSink | None = None,
    ) -> DecodedGroup:
        """Decode rows [start, stop) (polarity events only if ``events``); diagnostics count each row, and each
        row's events, once however often they are decoded. With a ``sink`` the events go there, on the host clock,
        and the group's own event arrays are empty.

        A polarity or frame packet with a timestamp outside what its arrival and the rows' clock ``fit`` allow
        (``ClockFit.expected_device``; no check without a fit) is damaged: counted, and skipped whole. Whole, not
        event by event, because a time can only be judged against a range seconds wide: the packet's other damaged
        events (a low bit flipped, or the data word hit instead) would pass unseen, and damage (a bad block, a bad
        transfer) seldom hits one word of a payload alone; the packet is also what the diagnostics count, and its
        ~10 ms of events are little to lose. The verdict depends on the row alone, never on its neighbours'
        (possibly damaged) payloads or on where a read starts, so that windowed and full reads keep and count the
        same packets."""
        buf, offsets, payload_len = self._cells(start, stop, 2)
        headers, ok = header.parsed, self._check(start, header, payload_len)
        new = ~self._seen[start:stop]
        arrival = self._row_host[start:stop]
        etype, number = headers["etype"], headers["enumber"].astype(np.int64)

        def payload(i: int) -> np.ndarray:
            return buf[offsets[i] : offsets[i] + payload_len[i]]

        def device(i: int, words: np.ndarray) -> np.ndarray:
            return words.astype(np.int64) & caer.TS_MASK | int(headers["eoverflow"][i]) << caer.TS_BITS

        polarity = np.flatnonzero(ok & (etype == caer.POLARITY) & (number > 0) & events)
        new_events = ~self._events_seen[start:stop]
        bounds = _bounds(fit, arrival[polarity])
        device_t, x, y, p = self._decode_polarity(
            buf, offsets[polarity], headers[polarity], new_events[polarity], bounds, sink
        )
        for j in np.flatnonzero(bounds.outside):
            i = polarity[j]
            ts = device(i, payload(i)[: number[i] * caer.POLARITY_SIZE].view("<u4")[1::2])
            problem = _outside_problem("polarity", ts, bounds.lo[j], bounds.hi[j], arrival[i])
            self._damaged(start + i, problem, new_events[i])
        first_event_device = None
        if (~bounds.outside).any():
            last = polarity[~bounds.outside][-1]
            first_event_device = int(device(last, payload(last)[4:8].view("<u4"))[0])

        frame_t, frame_exposure, frame_images = [], [], []
        frames = np.flatnonzero(ok & (etype == caer.FRAME) & (number > 0))
        frame_bounds = _bounds(fit, arrival[frames])
        for i, lo, hi in zip(frames, frame_bounds.lo, frame_bounds.hi):
            words = payload(i)[: caer.FRAME_HEADER_SIZE].view("<u4").astype(np.int64)
            t_end = int(device(i, words[2:3])[0])
            if words[5] != caer.WIDTH or words[6] != caer.HEIGHT:
                problem = f"frame of {words[5]}x{words[6]} pixels, expected {caer.WIDTH}x{caer.HEIGHT}"
                self._damaged(start + i, problem, new[i])
                continue
            if not lo <= t_end <= hi:
                self._damaged(start + i, _outside_problem("frame", np.array([t_end]), lo, hi, arrival[i]), new[i])
                continue
            overflow = int(headers["eoverflow"][i]) << caer.TS_BITS
            exposure = [w | overflow for w in (words[3], words[4])]
            frame_t.append(t_end)
            frame_exposure.append([e - (1 << caer.TS_BITS) if e > t_end and overflow else e for e in exposure])
            image = payload(i)[caer.FRAME_HEADER_SIZE :].view("<u2").reshape(caer.HEIGHT, caer.WIDTH)
            frame_images.append(np.array(image[::-1, ::-1] if self._rotate180 else image))  # not a view of the file

        for i in np.flatnonzero(ok & (etype == caer.SPECIAL) & (number > 0) & new):
            kinds = _special_kinds(payload(i), number[i])
            for kind, count in zip(*np.unique(kinds, return_counts=True)):
                self._diag.special_events[int(kind)] += int(count)
            self._diag.clock_wraps += int(np.count_nonzero(kinds == caer.TIMESTAMP_WRAP))
            self._diag.timestamp_resets += int(np.count_nonzero(kinds == caer.TIMESTAMP_RESET))

        self._seen[start:stop] = True
        if events:
            self._events_seen[start:stop] = True
        return DecodedGroup(
            device_t=device_t,
            x=x,
            y=y,
            p=p,
            first_event_device=first_event_device,
            frame_device_t=np.array(frame_t, np.int64),
            frame_images=frame_images,
            frame_exposure=np.array(frame_exposure, np.int64).reshape(-1, 2),
        )

    def _decode_polarity(
        self,
        buf: np.ndarray,
        offsets: np.ndarray,
        headers: np.ndarray,
        new: np.ndarray,
        bounds: TimeBounds,
        sink: EventSink | None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Valid, on-sensor events of polarity packets within ``bounds``, time-sorted (into ``sink`` if given);
        invalid and off-sensor ones counted for rows not yet seen, packets beyond the bounds marked in them."""
        empty = np.zeros(0, np.int64), np.zeros(0, np.uint16), np.zeros(0, np.uint16), np.zeros(0, np.uint8)
        if len(offsets) == 0:
            return empty
        number = headers["enumber"].astype(np.int64)
        words, starts = packet_words(buf, offsets, number)
        packets = starts, number, headers["eoverflow"].astype(np.int64), new
        sensor = caer.WIDTH, caer.HEIGHT, self._rotate180  # rotated after the sensor-bounds check
        if sink is not None:
            invalid, off_sensor, in_order = sink.decode(words, packets, sensor, bounds)
        if sink is None or not in_order:
            events, invalid, off_sensor, in_order = decode_device(words, packets, sensor, bounds)
            if not in_order:
                order = np.argsort(events[0], kind="stable")
                events = tuple(a[order] for a in events)
            if sink is not None:
                sink.put(*events)
        self._diag.invalid_events += invalid
        self._diag.out_of_bounds_events += off_sensor
        self._diag.unsorted_packets += int(not in_order and new.any())
        return empty if sink is not None else events

    def iter_groups(self, first: int, last: int, fit: ClockFit | None, events: bool = True) -> Iterator[DecodedGroup]:
        """Decoded groups of rows [first, last) on the clock ``fit``, in order."""
        ranges, _ = self.group_ranges(first, last)
        for a, b, header in ranges:
            yield self.decode_rows(a, b, header, fit, events)

    def clock_samples(self, start: int, stop: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Rows, last device µs and host arrival µs of the sound polarity and frame packets among rows [start, stop),
        and the rows holding a TIMESTAMP_RESET special event (where the device clock restarts)."""
        cells = self._read(start, min(stop, len(self._row_host)), slice(1, 3))
        rows, device, host, resets = [], [], [], []
        for row, (header, payload) in enumerate(cells, start):
            if header.size != caer.HEADER_SIZE or self._row_host[row] <= 0:
                continue
            h = header.view(caer.HEADER_DTYPE)[0]
            polarity = h["etype"] == caer.POLARITY
            if polarity and 0 < h["enumber"] <= h["ecapacity"] and payload.size == h["ecapacity"] * 8:
                ts = payload[h["enumber"] * 8 - 4 : h["enumber"] * 8].view("<u4")[0]
            elif h["etype"] == caer.FRAME and payload.size == caer.FRAME_SIZE:
                ts = payload[8:12].view("<u4")[0]
            else:
                special = h["etype"] == caer.SPECIAL and 0 < h["enumber"] and payload.size >= h["enumber"] * 8
                if special and np.any(_special_kinds(payload, h["enumber"]) == caer.TIMESTAMP_RESET):
                    resets.append(row)
                continue
            rows.append(row)
            device.append(int(h["eoverflow"]) << caer.TS_BITS | int(ts) & caer.TS_MASK)
            host.append(self._row_host[row])
        return tuple(np.array(v, np.int64) for v in (rows, device, host, resets))
