"""Write recordings in the raw DDD17/DDD20 layout, as the original recorder (ddd20-utils ``record.py``) did.

``dvs/data`` holds one cAER packet per row, in host arrival order, as libcaer and cAER's network output made them:
31-bit timestamps with the epoch in ``eoverflow``, no packet across a clock wrap, the TIMESTAMP_WRAP marker last in
its epoch. Every stream (``dvs`` and each of the recorder's vehicle-signal groups, given or not) is written in whole
128-row blocks, the last partial block lost, into an allocation of 2048-row steps that always ends in a zero tail.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path

import h5py
import numpy as np

from evsteer.data.ddd17 import caer
from evsteer.data.ddd17.caer import ALLOC_ROWS, CHUNK_ROWS
from evsteer.data.ddd17.clock import ClockModel


def _ascii_us(host_us: int) -> np.ndarray:
    return np.frombuffer(str(int(host_us)).encode("ascii"), np.uint8)


def _polarity_packets(
    events: np.ndarray, packet_events: int, packet_us: int
) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """Cut time-sorted events into packets: at most ``packet_events`` events, ``packet_us`` long, one overflow epoch.

    Returns ``(last device time, header, payload)`` per packet.
    """
    t = np.asarray(events["t"], np.int64)
    if len(t) == 0:
        return []
    if np.any(np.diff(t) < 0):
        raise ValueError("events must be sorted by time")
    valid = events["valid"] if "valid" in (events.dtype.names or ()) else None
    words = caer.polarity_words(events["x"], events["y"], events["p"], t, valid)
    epoch = t >> caer.TS_BITS
    slot = (t & caer.TS_MASK) // packet_us
    new_group = np.r_[True, (epoch[1:] != epoch[:-1]) | (slot[1:] != slot[:-1])]
    group_start = np.flatnonzero(new_group)
    group_of = np.cumsum(new_group) - 1
    rank = np.arange(len(t)) - group_start[group_of]
    new_packet = new_group | (rank % packet_events == 0)
    starts = np.flatnonzero(new_packet)
    ends = np.r_[starts[1:], len(t)]
    valid_before = np.r_[0, np.cumsum(words[:, 0] & 1)]
    packets = []
    for s, e in zip(starts, ends):
        n_valid = int(valid_before[e] - valid_before[s])
        header = caer.encode_header(caer.POLARITY, int(epoch[s]), int(e - s), n_valid)
        packets.append((int(t[e - 1]), header, words[s:e].reshape(-1).view(np.uint8)))
    return packets


def _frame_packets(frame_times: np.ndarray, frames: np.ndarray) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """One packet per frame, in the epoch of its end of frame (a frame begun before a wrap ends after it)."""
    times = np.asarray(frame_times, np.int64)
    if times.ndim == 1:  # end-of-frame times only: exposure = whole frame of zero length
        times = np.stack([times, times, times, times], axis=1)
    if times.shape != (len(frames), 4):
        raise ValueError(f"frame_times must be (N,) or (N, 4) for {len(frames)} frames, got {times.shape}")
    packets = []
    for (t_start, t_end, e_start, e_end), image in zip(times, frames):
        payload = caer.frame_payload(image, int(t_start), int(t_end), int(e_start), int(e_end))
        header = caer.encode_header(caer.FRAME, int(t_end) >> caer.TS_BITS, 1, 1)
        packets.append((int(t_end), header, payload))
    return packets


def _imu_packets(t_first: int, t_last: int, rate_hz: float, packet_us: int, rng: np.random.Generator):
    """IMU6 packets carrying a gravity vector plus noise (present in real recordings, unused by the tools)."""
    times = np.arange(t_first, t_last, int(1e6 / rate_hz), dtype=np.int64)
    epoch = times >> caer.TS_BITS
    slot = (times & caer.TS_MASK) // packet_us
    cuts = np.flatnonzero((np.diff(slot) != 0) | (np.diff(epoch) != 0)) + 1
    packets = []
    for slot_times in np.split(times, cuts):
        n = len(slot_times)
        if n == 0:
            continue
        accel = np.array([0.0, -1.0, 0.0]) + rng.normal(0, 0.02, (n, 3))
        gyro = rng.normal(0, 0.5, (n, 3))
        payload = caer.imu6_payload(slot_times, accel, gyro)
        header = caer.encode_header(caer.IMU6, int(slot_times[0]) >> caer.TS_BITS, n, n)
        packets.append((int(slot_times[-1]), header, payload))
    return packets


def _wrap_packets(t_first: int, t_last: int) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """One TIMESTAMP_WRAP special packet at every device-clock wrap inside the recording.

    As libcaer makes it: stamped INT32_MAX in a packet of the epoch that ends, so its 64-bit time is the last µs
    before the wrap and cAER's output (packets ordered by timestamp) sends it after every packet of that epoch and
    before any of the next.
    """
    packets = []
    for epoch in range((t_first >> caer.TS_BITS) + 1, (t_last >> caer.TS_BITS) + 1):
        header = caer.encode_header(caer.SPECIAL, epoch - 1, 1, 1)
        payload = caer.special_payload(caer.TIMESTAMP_WRAP, caer.WRAP_MARKER_TS)
        packets.append(((epoch << caer.TS_BITS) - 1, header, payload))
    return packets


def _whole_blocks(n: int) -> int:
    """Rows the recorder kept of ``n``: it wrote only full 128-row blocks."""
    return n // CHUNK_ROWS * CHUNK_ROWS


def _allocated(n: int) -> int:
    """Rows allocated for ``n`` written rows: the recorder grew by 2048 rows whenever the allocation filled up."""
    return (n // ALLOC_ROWS + 1) * ALLOC_ROWS


def _write_dvs(group: h5py.Group, host_us: np.ndarray, headers: list[np.ndarray], payloads: list[np.ndarray]) -> None:
    n = _whole_blocks(len(host_us))
    data = group.create_dataset(
        "data", (_allocated(n), 3), maxshape=(None, 3), chunks=(CHUNK_ROWS, 3), dtype=h5py.vlen_dtype(np.uint8)
    )
    stamps = group.create_dataset("timestamp", (_allocated(n),), maxshape=(None,), chunks=(CHUNK_ROWS,), dtype=np.int64)
    for start in range(0, n, CHUNK_ROWS):
        stop = start + CHUNK_ROWS
        block = np.empty((CHUNK_ROWS, 3), dtype=object)
        for i in range(start, stop):
            block[i - start] = (_ascii_us(host_us[i]), headers[i], payloads[i])
        data[start:stop] = block
        stamps[start:stop] = host_us[start:stop]


def _write_signal(group: h5py.Group, host_us: np.ndarray, values: np.ndarray) -> None:
    host_us = np.asarray(host_us, np.int64)
    values = np.asarray(values, np.float64)
    if host_us.shape != values.shape or host_us.ndim != 1:
        raise ValueError(f"signal {group.name}: times and values must be 1-D of one length")
    n = _whole_blocks(len(host_us))
    data = group.create_dataset(
        "data", (_allocated(n), 2), maxshape=(None, 2), chunks=(CHUNK_ROWS, 2), dtype=np.float64
    )
    stamps = group.create_dataset("timestamp", (_allocated(n),), maxshape=(None,), chunks=(CHUNK_ROWS,), dtype=np.int64)
    data[:n] = np.stack([host_us[:n].astype(np.float64), values[:n]], axis=1)
    stamps[:n] = host_us[:n]


def write_recording(
    path: str | os.PathLike,
    events: np.ndarray | Iterable[np.ndarray],
    *,
    frames: np.ndarray | None = None,
    frame_times: np.ndarray | None = None,
    signals: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None,
    clock: ClockModel = ClockModel(),
    packet_events: int = 4096,
    packet_us: int = 10_000,
    imu_rate_hz: float | None = 1000.0,
    seed: int = 0,
) -> Path:
    """Write one raw recording and return its path.

    ``events``: structured array(s) with ``t`` (device µs, int64, sorted; may exceed 2^31, wraps are written),
    ``x``, ``y``, ``p`` and optionally ``valid`` (0 writes the event with its valid bit cleared); an iterable of such
    chunks is packed chunk by chunk. ``frames``: uint16 (N, HEIGHT, WIDTH) with ``frame_times`` (N,) end-of-frame
    device µs or (N, 4) ``[start frame, end frame, start exposure, end exposure]``. ``signals``: name -> (host µs,
    values), names from ``caer.SIGNAL_GROUPS``; the groups not given are written empty.
    Like the recorder, only whole 128-row blocks are written: the packets arriving last and the last samples of each
    signal, fewer than 128, are lost, so callers that need data up to some time give a run-out beyond it.
    Packets arrive on the host ``clock`` after their last timestamp; ``seed`` drives the arrival jitter and IMU noise.
    The file is written in place: callers that need atomicity write to a temporary name and rename.
    """
    signals = dict(signals or {})
    unknown = sorted(set(signals) - set(caer.SIGNAL_GROUPS))
    if unknown:
        raise ValueError(f"signals {unknown} are not among the recorder's groups ({', '.join(caer.SIGNAL_GROUPS)})")
    rng = np.random.default_rng(seed)
    chunks = [events] if isinstance(events, np.ndarray) else events
    packets = []
    t_first, t_last = None, None
    for chunk in chunks:
        if len(chunk) == 0:
            continue
        if t_last is not None and chunk["t"][0] < t_last:
            raise ValueError("event chunks must follow each other in time")
        t_first = int(chunk["t"][0]) if t_first is None else t_first
        t_last = int(chunk["t"][-1])
        packets += _polarity_packets(chunk, packet_events, packet_us)
    if frames is not None:
        if frame_times is None:
            raise ValueError("frames need frame_times")
        packets += _frame_packets(frame_times, frames)
    if packets:
        t_first = min(p[0] for p in packets) if t_first is None else t_first
        t_last = max(p[0] for p in packets)
        if imu_rate_hz:
            packets += _imu_packets(t_first, t_last, imu_rate_hz, packet_us, rng)
        packets += _wrap_packets(t_first, t_last)  # appended last: a data packet ending on the marker's µs sorts first
    last_ts = np.array([p[0] for p in packets], np.int64)
    order = np.argsort(last_ts, kind="stable")
    arrival = clock.to_host(last_ts[order]) + clock.latency_us
    arrival += rng.integers(-(clock.jitter_us // 2), clock.jitter_us // 2 + 1, len(arrival))
    arrival = np.maximum.accumulate(arrival)  # the recorder appends in arrival order

    with h5py.File(path, "w") as f:
        _write_dvs(f.create_group("dvs"), arrival, [packets[i][1] for i in order], [packets[i][2] for i in order])
        empty = np.zeros(0, np.int64)
        for name in caer.SIGNAL_GROUPS:
            _write_signal(f.create_group(name), *signals.get(name, (empty, empty)))
    return Path(path)
