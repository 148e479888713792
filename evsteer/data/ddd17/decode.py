"""Decode rows of ``dvs/data`` into device-clock events and frames, counting what is skipped and why.

Rows are decoded in groups holding about a megabyte of payload, with NumPy views: small enough that every
intermediate stays in cache. Device timestamps are unwrapped with each packet's ``eoverflow``; mapping them onto
the host clock is the caller's job.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from itertools import pairwise

import h5py
import numpy as np

from evsteer.data.ddd17 import caer

GROUP_BYTES = 1 << 20  # payload bytes decoded at once (about 128k events)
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
        """Plain values with packet and special-event types by name, for JSON and printing."""
        out = {k: v for k, v in self.__dict__.items()}
        out["packets"] = {caer.ETYPE_NAMES.get(k, str(k)): v for k, v in sorted(self.packets.items())}
        out["special_events"] = {SPECIAL_NAMES.get(k, f"type {k}"): v for k, v in sorted(self.special_events.items())}
        return out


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

    def _damaged(self, row: int, problem: str, count: bool) -> None:
        message = f"dvs/data row {row}: {problem}"
        if self._strict:
            raise self._error(message)
        if count:
            self._diag.damaged_packets += 1
            if len(self._diag.damage_examples) < DAMAGE_EXAMPLES:
                self._diag.damage_examples.append(message)

    def _parse_headers(
        self, start: int, header_cells: np.ndarray, payload_len: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Headers of rows start.. and which rows hold a sound packet (damage reported for rows not yet seen)."""
        n = len(header_cells)
        host = self._row_host[start : start + n]
        new = ~self._seen[start : start + n]
        header_len = np.fromiter((c.size for c in header_cells), np.int64, n)
        present = (host > 0) & (header_len > 0)
        ok = present & (header_len == caer.HEADER_SIZE)
        for i in np.flatnonzero(present & ~ok):  # counted once, when the payloads are parsed too
            self._damaged(
                start + i,
                f"header is {header_len[i]} bytes, expected {caer.HEADER_SIZE}",
                new[i] and payload_len is not None,
            )
        headers = np.zeros(n, caer.HEADER_DTYPE)
        if ok.any():
            headers[ok] = np.concatenate(list(header_cells[ok])).view(caer.HEADER_DTYPE)
        if payload_len is None:
            return headers, ok
        etype, esize = headers["etype"].astype(np.int64), headers["esize"].astype(np.int64)
        capacity, number = headers["ecapacity"].astype(np.int64), headers["enumber"].astype(np.int64)
        known = (etype >= 0) & (etype < len(_EXPECTED_SIZE))
        expected_size = np.where(known, _EXPECTED_SIZE[np.clip(etype, 0, len(_EXPECTED_SIZE) - 1)], -1)
        sound = (
            known & (esize == expected_size) & (payload_len == capacity * esize) & (number >= 0) & (number <= capacity)
        )
        for i in np.flatnonzero(ok & ~sound):
            self._damaged(start + i, _packet_problem(headers[i], int(payload_len[i])), new[i])
        ok &= sound
        self._diag.rows_decoded += int(new.sum())
        self._diag.empty_rows += int((new & ~present).sum())
        for kind, count in zip(*np.unique(etype[ok & new], return_counts=True)):
            self._diag.packets[int(kind)] += int(count)
        return headers, ok

    def group_ranges(self, first: int, last: int) -> tuple[list[tuple[int, int, np.ndarray]], int]:
        """Row ranges of about GROUP_BYTES of payload within [first, last), their header cells, and an event bound."""
        header_cells = self._read(first, last, 1)
        headers, ok = self._parse_headers(first, header_cells, None)
        weight = np.where(ok, np.clip(headers["ecapacity"].astype(np.int64) * headers["esize"], 0, None), 0) + 64
        polarity = ok & (headers["etype"] == caer.POLARITY)
        n_events = int(np.clip(headers["enumber"][polarity].astype(np.int64), 0, None).sum())
        cuts = np.searchsorted(np.cumsum(weight), np.arange(GROUP_BYTES, weight.sum() + GROUP_BYTES, GROUP_BYTES))
        bounds = np.unique(np.r_[0, np.minimum(cuts + 1, len(weight)), len(weight)])
        ranges = [(first + int(a), first + int(b), header_cells[a:b]) for a, b in pairwise(bounds)]
        return ranges, n_events

    def decode_rows(self, start: int, stop: int, header_cells: np.ndarray, events: bool = True) -> DecodedGroup:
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
                problem = f"frame of {words[5]}x{words[6]} pixels, expected {caer.WIDTH}x{caer.HEIGHT}"
                self._damaged(start + i, problem, new[i])
                continue
            overflow = int(headers["eoverflow"][i]) << caer.TS_BITS
            t_end = words[2] | overflow
            exposure = [w | overflow for w in (words[3], words[4])]
            frame_t.append(t_end)
            frame_exposure.append([e - (1 << caer.TS_BITS) if e > t_end and overflow else e for e in exposure])
            image = payloads[i][caer.FRAME_HEADER_SIZE :].view("<u2").reshape(caer.HEIGHT, caer.WIDTH)
            frame_images.append(image[::-1, ::-1] if self._rotate180 else image)

        for i in np.flatnonzero(ok & (etype == caer.SPECIAL) & (number > 0) & new):
            kinds = _special_kinds(payloads[i], number[i])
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
        self, payloads: np.ndarray, headers: np.ndarray, new: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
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
        if self._rotate180:  # after the sensor-bounds check, so that every rotated event stays on the sensor
            x = np.subtract(caer.WIDTH - 1, x, dtype=np.uint16)
            y = np.subtract(caer.HEIGHT - 1, y, dtype=np.uint16)
        if len(device_t) > 1 and (device_t[1:] < device_t[:-1]).any():
            self._diag.unsorted_packets += int(new.any())
            order = np.argsort(device_t, kind="stable")
            device_t, x, y, p = device_t[order], x[order], y[order], p[order]
        return device_t, x, y, p

    def iter_groups(self, first: int, last: int, events: bool = True) -> Iterator[DecodedGroup]:
        """Decoded groups of rows [first, last), in order."""
        ranges, _ = self.group_ranges(first, last)
        for a, b, header_cells in ranges:
            yield self.decode_rows(a, b, header_cells, events)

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
