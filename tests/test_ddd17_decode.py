"""The fast decode of raw recordings: cells read in place from the HDF5 global heap, the fused polarity pass, and the
whole ``Recording.events()`` against a plain NumPy decoder of the same rows, bit for bit."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from evsteer.data.ddd17 import ClockModel, Recording, RecordingError, caer, write_recording
from evsteer.data.ddd17.caer import EVENT_DTYPE, HEIGHT, WIDTH
from evsteer.data.ddd17.heap import HeapCells
from evsteer.data.ddd17.polarity import EventSink, decode_device, packet_words

WRAP = 1 << 31


def awkward_events(n: int, t0: int, seconds: float, seed: int = 0) -> np.ndarray:
    """Sorted events, invalid ones (every 7th) in the first quarter, off-sensor ones (x or y out of range) in the
    third, all clean in the others."""
    rng = np.random.default_rng(seed)
    ev = np.empty(n, EVENT_DTYPE.descr + [("valid", "u1")])
    ev["t"] = np.sort(rng.integers(t0, t0 + int(seconds * 1e6), n))
    ev["x"], ev["y"], ev["p"] = rng.integers(0, WIDTH, n), rng.integers(0, HEIGHT, n), rng.integers(0, 2, n)
    ev["valid"] = (np.arange(n) % 7 != 0) | (np.arange(n) >= n // 4)
    third = ev[n // 2 : 3 * n // 4]
    third["x"][3::53], third["y"][5::61], third["x"][9::101] = WIDTH + 54, HEIGHT + 40, 0x7FFF
    return ev


def polarity_rows(path) -> list[int]:
    with h5py.File(path) as f:
        headers = f["dvs/data"][:, 1]
    return [i for i, h in enumerate(headers) if h.size == caer.HEADER_SIZE and h[:2].view("<i2")[0] == caer.POLARITY]


@pytest.fixture(scope="module")
def awkward(tmp_path_factory):
    """Events across a clock wrap with a drift the fit resolves, frames, IMU packets; then a copy with packets out of
    time order (in the first half, every third reversed or two events swapped; in the last quarter, two clean packets
    swapped within a group and two across a group boundary), one truncated and one with a 27-byte header."""
    folder = tmp_path_factory.mktemp("decode")
    t0 = WRAP - 1_500_000
    frame_t = np.arange(t0 + 30_000, t0 + 3_000_000, 100_000)
    images = np.random.default_rng(1).integers(0, 65_535, (len(frame_t), HEIGHT, WIDTH)).astype(np.uint16)
    clock = ClockModel(offset_us=1_499_000_000_000_000, drift_ppm=400.0, jitter_us=200)  # a resolved slope
    ev = awkward_events(150_000, t0, 3.0)
    sorted_path = write_recording(
        folder / "sorted.hdf5", ev, frames=images, frame_times=frame_t, clock=clock, packet_events=1024
    )
    unsorted_path = folder / "unsorted.hdf5"
    unsorted_path.write_bytes(sorted_path.read_bytes())
    rows = polarity_rows(unsorted_path)
    with Recording(unsorted_path) as rec:
        first_rows = [a for a, _, _ in rec._decoder.group_ranges(0, rec.diagnostics.rows)[0]]
    group = np.searchsorted(first_rows, rows, "right")
    across = int(np.flatnonzero(np.diff(group))[-1])  # the last group boundary, in the clean last quarter, ...
    within = across - 3  # ... and, before it, two packets swapped in the group before (the next one stays in order)
    assert within > 3 * len(rows) // 4 and group[within] == group[across]
    with h5py.File(unsorted_path, "r+") as f:
        data = f["dvs/data"]
        for i in (within, across):
            data[rows[i]], data[rows[i + 1]] = data[rows[i + 1]], data[rows[i]]
        for k, row in enumerate(rows[: len(rows) // 2 : 3]):
            words = data[row, 2].view("<u4").reshape(-1, 2).copy()
            words = words[::-1].copy() if k % 2 else words[[0, 2, 1, *range(3, len(words))]]
            cells = data[row]
            cells[2] = words.reshape(-1).view(np.uint8)
            data[row] = cells
        cells = data[rows[10]]
        cells[2] = cells[2][:-8]
        data[rows[10]] = cells
        cells = data[rows[20]]
        cells[1] = np.zeros(27, np.uint8)
        data[rows[20]] = cells
    return sorted_path, unsorted_path


def gzip_copy(path, target):
    """The same recording with ``dvs/data`` gzip-filtered: a layout the heap reader declines (read through h5py)."""
    with h5py.File(path) as src, h5py.File(target, "w") as dst:
        for name in src:
            if name != "dvs":
                src.copy(src[name], dst, name)
        dst.create_dataset("dvs/data", data=src["dvs/data"][:], chunks=src["dvs/data"].chunks, compression="gzip")
        dst["dvs/timestamp"] = src["dvs/timestamp"][:]
    return target


# ---------------------------------------------------------------- cells in place
def test_heap_cells_are_the_cells_h5py_reads(awkward, tmp_path):
    """Every column, windows across chunk edges, rewritten cells; a file with a user block (addresses shifted)."""
    shifted = tmp_path / "userblock.hdf5"
    with h5py.File(awkward[1]) as src, h5py.File(shifted, "w", userblock_size=4096) as dst:
        src.copy(src["dvs"], dst, "dvs")
    for path in (*awkward, shifted):
        with h5py.File(path) as f:
            data = f["dvs/data"]
            n = int(np.flatnonzero(f["dvs/timestamp"][:] > 0)[-1]) + 1
            assert HeapCells.usable(data)
            heap = HeapCells(data)
            for start, stop in ((0, n), (5, 133), (n - 40, n)):
                for column in range(3):
                    buf, offsets, lengths = heap.read(start, stop, column)
                    cells = data[start:stop, column]
                    assert [buf[o : o + k].tobytes() for o, k in zip(offsets, lengths)] == [c.tobytes() for c in cells]


def test_heap_cells_decline_what_they_cannot_vouch_for(awkward, tmp_path):
    with h5py.File(gzip_copy(awkward[0], tmp_path / "gzip.hdf5")) as f:
        assert not HeapCells.usable(f["dvs/data"])
    damaged = tmp_path / "damaged.hdf5"
    damaged.write_bytes(awkward[0].read_bytes())
    with h5py.File(damaged) as f:
        refs = np.frombuffer(f["dvs/data"].id.read_direct_chunk((0, 0))[1], "<u4, <u8, <u4")["f1"].reshape(-1, 3)
        address = int(refs[0, 2])  # the collection holding row 0's payload ...
        elsewhere = int(np.flatnonzero(refs[:, 2] != address)[0])  # ... and a row whose payload lies in another
    with open(damaged, "r+b") as f:
        f.seek(address)
        f.write(b"XCOL")
    with h5py.File(damaged) as f:
        heap = HeapCells(f["dvs/data"])
        assert heap.read(0, 4, 2) is None and heap.read(elsewhere, elsewhere + 1, 2) is not None
        assert heap.read(10**6, 10**6 + 4, 2) is None  # chunks never written
    with pytest.raises(RecordingError, match="cannot be read"), Recording(damaged) as rec:
        rec.events()  # h5py, read instead, fails on it as before


def test_misaligned_payloads_are_joined_into_aligned_words():
    words = np.arange(12, dtype="<u4")
    buf = np.zeros(80, np.uint8)
    buf[1:25], buf[41:65] = words[:6].view(np.uint8), words[6:].view(np.uint8)
    joined, starts = packet_words(buf, np.array([1, 41]), np.array([3, 2]))
    np.testing.assert_array_equal(joined, np.r_[words[:6], words[6:10]])
    np.testing.assert_array_equal(starts, [0, 6])
    aligned, starts = packet_words(buf[1:], np.array([0, 40]), np.array([3, 2]))
    assert aligned.base is not None and starts.tolist() == [0, 10]


# ---------------------------------------------------------------- the fused pass
def test_device_decode_skips_and_counts_like_the_bits_say():
    x = np.array([0, WIDTH - 1, WIDTH, 5, 7, 1])
    y = np.array([0, HEIGHT - 1, 3, HEIGHT, 9, 2])
    valid = np.array([1, 1, 1, 1, 0, 1])
    t = np.array([10, 20, 30, 40, 50, 5])
    words = caer.polarity_words(x, y, np.array([1, 0, 1, 1, 1, 1]), t, valid).reshape(-1)
    packets = np.array([0, 6]), np.array([3, 3]), np.array([2, 2]), np.array([True, False])
    (d, dx, dy, dp), invalid, off_sensor, in_order = decode_device(words, packets, (WIDTH, HEIGHT, False))
    np.testing.assert_array_equal(d, (2 << 31) + np.array([10, 20, 5]))
    assert dx.tolist() == [0, WIDTH - 1, 1] and dy.tolist() == [0, HEIGHT - 1, 2] and dp.tolist() == [1, 0, 1]
    assert (invalid, off_sensor, in_order) == (0, 1, False)  # only the first packet is counted
    (_, rx, ry, _), *_ = decode_device(words, packets, (WIDTH, HEIGHT, True))
    assert rx.tolist() == [WIDTH - 1, 0, WIDTH - 2] and ry.tolist() == [HEIGHT - 1, 0, HEIGHT - 3]


def test_a_full_sink_refuses_more_events():
    words = caer.polarity_words(np.zeros(4), np.zeros(4), np.zeros(4), np.arange(4)).reshape(-1)
    sink = EventSink(None, None)
    sink.start(np.zeros(3, EVENT_DTYPE))
    with pytest.raises(ValueError, match="do not fit"):
        sink.decode(words, (np.array([0]), np.array([4]), np.array([0]), np.array([True])), (WIDTH, HEIGHT, False))


# ---------------------------------------------------------------- the whole read against plain NumPy
def reference_events(rec: Recording) -> tuple[np.ndarray, dict]:
    """``rec.events()`` as the per-group NumPy decoder before the fused pass made it: rows read through h5py, each
    group's valid on-sensor events sorted by device time (a group out of order counted once), mapped with
    ``ClockFit.to_host``, the whole sorted by host time only if it goes back. Groups are the decoder's own."""
    parts, counts = [], {"invalid_events": 0, "out_of_bounds_events": 0, "unsorted_packets": 0}
    with h5py.File(rec.path) as f:
        data, host = f["dvs/data"], f["dvs/timestamp"][:]
        for segment in rec.clock_segments:
            ranges, _ = rec._decoder.group_ranges(segment.start_row, segment.stop_row)
            for a, b, _ in ranges:
                words, overflow = [], []
                for row in range(a, b):
                    _, header, payload = data[row]
                    if host[row] <= 0 or header.size != caer.HEADER_SIZE:
                        continue
                    h = header.view(caer.HEADER_DTYPE)[0]
                    sound = (
                        h["esize"] == 8 and payload.size == h["ecapacity"] * 8 and 0 < h["enumber"] <= h["ecapacity"]
                    )
                    if h["etype"] == caer.POLARITY and sound:
                        words.append(payload[: h["enumber"] * 8].view("<u4").reshape(-1, 2))
                        overflow.append(np.full(h["enumber"], int(h["eoverflow"]) << 31, np.int64))
                if not words:
                    continue
                w, high = np.concatenate(words), np.concatenate(overflow)
                d = (w[:, 1].astype(np.int64) & caer.TS_MASK) | high
                x, y, p, valid = w[:, 0] >> 17, (w[:, 0] >> 2) & 0x7FFF, (w[:, 0] >> 1) & 1, (w[:, 0] & 1) == 1
                on_sensor = (x < WIDTH) & (y < HEIGHT)
                counts["invalid_events"] += int((~valid).sum())
                counts["out_of_bounds_events"] += int((valid & ~on_sensor).sum())
                keep = valid & on_sensor
                d, x, y, p = d[keep], x[keep], y[keep], p[keep]
                if rec.rotate180:
                    x, y = WIDTH - 1 - x, HEIGHT - 1 - y
                if (d[1:] < d[:-1]).any():
                    counts["unsorted_packets"] += 1
                    order = np.argsort(d, kind="stable")
                    d, x, y, p = d[order], x[order], y[order], p[order]
                ev = np.empty(len(d), EVENT_DTYPE)
                ev["t"], ev["x"], ev["y"], ev["p"] = segment.fit.to_host(d), x, y, p
                parts.append(ev)
    out = np.concatenate(parts)
    return (out[np.argsort(out["t"], kind="stable")] if (out["t"][1:] < out["t"][:-1]).any() else out), counts


@pytest.mark.parametrize("rotate180", [False, True], ids=["upright", "rotated"])
def test_events_are_the_plain_numpy_decode_bit_for_bit(awkward, rotate180):
    for path in awkward:
        with Recording(path, rotate180=rotate180) as rec:
            got = rec.events()
            expected, counts = reference_events(rec)
            np.testing.assert_array_equal(got, expected)
            d = rec.diagnostics
            assert {k: getattr(d, k) for k in counts} == counts
            assert d.invalid_events > 0 and d.out_of_bounds_events > 0 and d.clock_wraps == 1
            if path != awkward[0]:
                continue
            assert rec.clock.slope != 0.0  # the float arithmetic of the clock mapping
            t = got["t"]
            for t0, t1 in (
                (None, int(t[5000])),
                (int(t[1000]), int(t[-1000]) + 1),
                (t[20_000] + 0.5, t[40_000] - 0.25),
            ):
                inside = (t >= (-np.inf if t0 is None else t0)) & (t < t1)
                np.testing.assert_array_equal(rec.events(t0, t1), got[inside])
    with Recording(awkward[1]) as rec:
        rec.events()
        assert rec.diagnostics.unsorted_packets > 0 and rec.diagnostics.damaged_packets == 2


def test_the_h5py_fallback_reads_the_same(awkward, tmp_path):
    """A layout the heap reader declines goes through h5py: same events, frames and diagnostics."""
    with Recording(awkward[1]) as fast, Recording(gzip_copy(awkward[1], tmp_path / "gzip.hdf5")) as slow:
        np.testing.assert_array_equal(fast.events(), slow.events())
        for a, b in zip(fast.frames(), slow.frames()):
            np.testing.assert_array_equal(a, b)
        scans = [np.concatenate([group[0] for group in rec.scan()]) for rec in (fast, slow)]
        np.testing.assert_array_equal(*scans)
        assert fast.diagnostics.as_dict() == slow.diagnostics.as_dict()
