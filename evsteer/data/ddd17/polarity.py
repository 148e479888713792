"""Decode polarity packets in one fused pass: unpack, skip invalid and off-sensor events, map to host µs, store.

NumPy took a dozen passes over every event for this (unpack x, y, p, valid and time; mask; the float64 clock
mapping; the copy into the structured result; the sortedness checks): ~1.3 s of the ~2.0 s that
``Recording.events()`` spent on 60 M events on our 2-core VMs, against 0.36-0.38 s for this pass (writing the 778 MB
result included, its first touch not). ``EventSink`` is the structured result being filled, with the clock fit and
the window of the read.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from evsteer.data.ddd17 import caer
from evsteer.data.ddd17.clock import ClockFit

INT64_MIN, INT64_MAX = np.iinfo(np.int64).min, np.iinfo(np.int64).max
_IDENTITY = (0.0, 0.0, 0.0)  # ClockFit (device_ref_us, slope, offset_us) that keeps device µs
_EVERYTHING = (INT64_MIN, INT64_MAX)


@njit(cache=True, nogil=True)
def _host(d: int, clock: tuple[float, float, float], shift: int) -> int:
    """``ClockFit.to_host`` of one device time, ``shift`` being its rounded offset (the same where slope is 0)."""
    ref, slope, offset = clock
    return d + shift if slope == 0.0 else d + np.int64(np.rint((np.float64(d) - ref) * slope + offset))


@njit(cache=True, nogil=True)
def _clean(words: np.ndarray, start: int, number: int, width: int, height: int) -> bool:
    """Whether every event of a packet is valid, on the sensor and in time order: reductions without a branch."""
    valid, max_x, max_y, in_order, last = np.int64(1), np.int64(0), np.int64(0), True, np.int64(0)
    for q in range(start, start + 2 * number, 2):
        data, ts = np.int64(words[q]), np.int64(words[q + 1]) & caer.TS_MASK
        valid &= data
        max_x, max_y = max(max_x, data >> 17), max(max_y, (data >> 2) & 0x7FFF)
        in_order &= ts >= last
        last = ts
    return valid == 1 and max_x < width and max_y < height and in_order


@njit(cache=True, nogil=True)
def _store(words, start, number, high, sensor, clock, shift, out, n) -> bool:
    """Write all events of a clean packet from ``out[n]``; whether their host times came out in order (always where
    the slope is 0: then t = d + shift, and the packet's d are in order)."""
    t_out, x_out, y_out, p_out = out
    width, height, rotate = sensor
    x0, y0, step = (width - 1, height - 1, -1) if rotate else (0, 0, 1)
    in_order, last_t = True, INT64_MIN
    for j in range(number):
        data = np.int64(words[start + 2 * j])
        x_out[n + j] = x0 + step * (data >> 17)
        y_out[n + j] = y0 + step * ((data >> 2) & 0x7FFF)
        p_out[n + j] = (data >> 1) & 1
    if clock[1] == 0.0:
        for j in range(number):
            t_out[n + j] = ((np.int64(words[start + 2 * j + 1]) & caer.TS_MASK) | high) + shift
        return True
    for j in range(number):
        t = _host((np.int64(words[start + 2 * j + 1]) & caer.TS_MASK) | high, clock, shift)
        in_order &= t >= last_t
        last_t = t
        t_out[n + j] = t
    return in_order


@njit(cache=True, nogil=True)
def _within(words, start, number, high, lo, hi) -> bool:
    """Whether every event of a packet (valid or not: a filter clears the bit, not the time) has lo <= d <= hi."""
    for q in range(start + 1, start + 2 * number, 2):
        d = (np.int64(words[q]) & caer.TS_MASK) | high
        if d < lo or d > hi:
            return False
    return True


@njit(cache=True, nogil=True)
def _decode(words, packets, bounds, sensor, clock, window, last_t, out, damaged):
    """Valid, on-sensor events of packets k (``numbers[k]`` (data, ts) word pairs from ``words[starts[k]]``, epoch
    ``overflows[k]``) written from index 0 of ``out`` (t, x, y, p arrays), with host µs t = d + rint((d - ref) * slope
    + offset) (the arithmetic of ``ClockFit.to_host``, ``clock`` = (ref, slope, offset)) where window[0] <= t <=
    window[1].

    ``packets`` = (starts, numbers, overflows, counted), ``bounds`` = (lo, hi) device µs each packet's events must lie
    in: a packet with any event outside is skipped whole and marked in ``damaged``. ``sensor`` = (width, height,
    rotate180). Returns (events written, invalid and off-sensor events of the packets ``counted``, whether device times
    were in order, whether host times were in order after ``last_t``, the last host time written). A packet whose
    events are all valid, on the sensor, in order and inside the window (most) is checked by reductions, then stored
    without a branch: 0.28 s for 60 M events in cache, against 0.35-0.42 s through the event-by-event loop that the
    other packets take. Its bounds cost two comparisons (its events are in order); the other packets one more pass.
    """
    starts, numbers, overflows, counted = packets
    lo, hi = bounds
    t_out, x_out, y_out, p_out = out
    width, height, rotate = sensor
    shift = np.int64(np.rint(clock[2]))  # the same as the float arithmetic where slope is 0: (d - ref) * 0 + offset
    n, invalid, off_sensor = 0, 0, 0
    device_sorted, host_sorted, last_d = True, True, INT64_MIN
    for k in range(len(starts)):
        start, number, high = starts[k], numbers[k], np.int64(overflows[k]) << caer.TS_BITS
        if number > 0 and _clean(words, start, number, width, height):
            first_d = (np.int64(words[start + 1]) & caer.TS_MASK) | high
            end_d = (np.int64(words[start + 2 * number - 1]) & caer.TS_MASK) | high
            if first_d < lo[k] or end_d > hi[k]:
                damaged[k] = True
                continue
            first_t, end_t = _host(first_d, clock, shift), _host(end_d, clock, shift)
            inside = first_t >= window[0] and end_t <= window[1]
            if (
                first_d >= last_d
                and first_t >= last_t
                and inside
                and _store(words, start, number, high, sensor, clock, shift, out, n)
            ):  # host times in order, so all of them inside the window
                n, last_d, last_t = n + number, end_d, end_t
                continue
        elif not _within(words, start, number, high, lo[k], hi[k]):
            damaged[k] = True
            continue
        for q in range(start, start + 2 * number, 2):
            data = np.int64(words[q])
            if data & 1 == 0:
                invalid += counted[k]
                continue
            x, y = data >> 17, (data >> 2) & 0x7FFF
            if x >= width or y >= height:
                off_sensor += counted[k]
                continue
            d = (np.int64(words[q + 1]) & caer.TS_MASK) | high
            device_sorted &= d >= last_d
            last_d = d
            t = _host(d, clock, shift)
            if t < window[0] or t > window[1]:
                continue
            host_sorted &= t >= last_t
            last_t = t
            t_out[n] = t
            x_out[n] = width - 1 - x if rotate else x
            y_out[n] = height - 1 - y if rotate else y
            p_out[n] = (data >> 1) & 1
            n += 1
    return n, invalid, off_sensor, device_sorted, host_sorted, last_t


def packet_words(buf: np.ndarray, offsets: np.ndarray, numbers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(uint32 words, start word of each packet) of the polarity payloads at byte ``offsets`` of ``buf``: a view of
    ``buf`` where every payload is 4-byte aligned (as HDF5 places them), else the payloads joined in a copy."""
    if not (offsets % 4).any():
        return buf[: len(buf) // 4 * 4].view("<u4"), offsets // 4
    joined = np.concatenate([buf[o : o + 8 * n] for o, n in zip(offsets, numbers)]).view("<u4")
    return joined, 2 * (np.cumsum(numbers) - numbers)


class TimeBounds(NamedTuple):
    """Device µs [lo, hi] that each packet's events must lie in, and ``outside``: the packets the decode found with an
    event beyond them (it fills this mask, and skips those packets whole)."""

    lo: np.ndarray
    hi: np.ndarray
    outside: np.ndarray

    @classmethod
    def unbounded(cls, n: int) -> TimeBounds:
        """Bounds that every device time meets, for ``n`` packets."""
        return cls(np.full(n, INT64_MIN, np.int64), np.full(n, INT64_MAX, np.int64), np.zeros(n, bool))


def decode_device(
    words: np.ndarray,
    packets: tuple[np.ndarray, ...],
    sensor: tuple[int, int, bool],
    bounds: TimeBounds | None = None,
) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], int, int, bool]:
    """((device µs, x, y, p) in packet order, invalid and off-sensor counts, whether device times were in order) of
    ``packets`` = (starts, numbers, overflows, counted) as ``_decode`` takes them, within ``bounds`` (default none)."""
    size = int(packets[1].sum())
    bounds = TimeBounds.unbounded(len(packets[0])) if bounds is None else bounds
    out = np.empty(size, np.int64), np.empty(size, np.uint16), np.empty(size, np.uint16), np.empty(size, np.uint8)
    n, invalid, off_sensor, in_order, _, _ = _decode(
        words, packets, bounds[:2], sensor, _IDENTITY, _EVERYTHING, INT64_MIN, out, bounds.outside
    )
    return tuple(a[:n] for a in out), invalid, off_sensor, in_order


def _window(t0_us: float | None, t1_us: float | None) -> tuple[int, int]:
    """(lo, last): lo <= t <= last holds for exactly the int64 times t with t0 <= t < t1 (a bound of None: none), as
    t >= v is t >= ceil(v) and t < v is t <= ceil(v) - 1 for an integer t."""

    def ceil(v: float) -> float:
        return int(v) if isinstance(v, int | np.integer) else math.ceil(v) if math.isfinite(v) else v

    lo = -math.inf if t0_us is None else ceil(t0_us)
    last = math.inf if t1_us is None else ceil(t1_us) - 1
    if math.isnan(lo) or math.isnan(last):  # no time compares true with NaN
        return INT64_MAX, INT64_MIN
    return int(min(max(lo, INT64_MIN), INT64_MAX)), int(min(max(last, INT64_MIN), INT64_MAX))


class EventSink:
    """The structured result of ``Recording.events(t0, t1)`` being filled: ``out[:n]`` hold the events so far, on the
    host clock of ``fit`` (set per clock segment), and ``in_order`` says whether their times never went back."""

    def __init__(self, t0_us: float | None, t1_us: float | None):
        self.t0_us, self.t1_us = t0_us, t1_us
        self._window = _window(t0_us, t1_us)
        self.out = np.zeros(0, caer.EVENT_DTYPE)
        self.n = 0
        self.fit: ClockFit | None = None
        self.in_order = True
        self._last_t = INT64_MIN

    def start(self, out: np.ndarray) -> None:
        """Fill a new buffer from its start."""
        self.out, self.n = out, 0

    def decode(
        self,
        words: np.ndarray,
        packets: tuple[np.ndarray, ...],
        sensor: tuple[int, int, bool],
        bounds: TimeBounds | None = None,
    ) -> tuple[int, int, bool]:
        """Decode packets straight into the buffer: (invalid, off-sensor counts, whether device times were in order).
        Events out of device-time order are left uncommitted, for the caller to sort and ``put``; packets beyond
        ``bounds`` (default none) are skipped and marked in it."""
        part = self.out[self.n :]
        if int(packets[1].sum()) > len(part):
            raise ValueError(f"{int(packets[1].sum())} events do not fit the {len(part)} left in the event buffer")
        clock = (float(self.fit.device_ref_us), float(self.fit.slope), float(self.fit.offset_us))
        out = part["t"], part["x"], part["y"], part["p"]
        bounds = TimeBounds.unbounded(len(packets[0])) if bounds is None else bounds
        n, invalid, off_sensor, device_in_order, host_in_order, last_t = _decode(
            words, packets, bounds[:2], sensor, clock, self._window, self._last_t, out, bounds.outside
        )
        if device_in_order:
            self.n += n
            self.in_order &= host_in_order
            self._last_t = last_t
        return invalid, off_sensor, device_in_order

    def put(self, device_t: np.ndarray, x: np.ndarray, y: np.ndarray, p: np.ndarray) -> None:
        """Append device-time-sorted events: mapped with ``fit.to_host``, kept inside the window."""
        t = self.fit.to_host(device_t)
        lo = -np.inf if self.t0_us is None else self.t0_us
        hi = np.inf if self.t1_us is None else self.t1_us
        keep = (t >= lo) & (t < hi)
        t, x, y, p = t[keep], x[keep], y[keep], p[keep]
        part = self.out[self.n : self.n + len(t)]
        part["t"], part["x"], part["y"], part["p"] = t, x, y, p
        if len(t):
            self.in_order &= bool(t[0] >= self._last_t and not (t[1:] < t[:-1]).any())
            self._last_t = int(t[-1])
        self.n += len(t)
