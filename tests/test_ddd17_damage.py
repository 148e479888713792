"""Damage is detected, not trusted: raw recordings corrupted for real with h5py (random payload bytes, a flipped
timestamp bit, a header claiming 2^31 - 1 events) read with the damaged packets counted and skipped, the right
duration, the other events untouched and ``evsteer-inspect`` saying so; undamaged recordings (a clock wrap, drift
and long packets, a stalled queue, a device-clock reset) lose no packet."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
from test_ddd17_clock import read_rows, reset_packet, write_rows
from test_ddd17_decode import gzip_copy, polarity_rows

from evsteer.cli.inspect import main
from evsteer.data.ddd17 import ClockModel, Recording, RecordingError, caer, write_recording
from evsteer.data.ddd17.caer import CHUNK_ROWS, HEADER_DTYPE
from evsteer.data.ddd17.example import write_example_recording
from evsteer.data.ddd17.summary import summarize_recording

SECONDS = 4.0
FIT_SHIFT_US = 5  # dropping a damaged packet's clock sample may move the fitted offset by a few µs
FAR_US = 10_000_000  # a damaged timestamp that an unchecked reader would take is at least this far off


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    """The example recording (4 s across a clock wrap, 50 k events/s, frames, IMU) and what it reads as."""
    path = write_example_recording(tmp_path_factory.mktemp("clean") / "rec.hdf5", seconds=SECONDS, rate_hz=50_000)
    with Recording(path) as rec:
        summary = summarize_recording(rec)
        events, (frame_t, _) = rec.events(), rec.frames()
        assert rec.diagnostics.damaged_packets == 0
    assert summary["duration_s"] == pytest.approx(SECONDS, abs=0.6)  # the last packets, under 128 rows, are lost
    return path, summary, events, frame_t


def copy_of(clean, tmp_path):
    path = tmp_path / "damaged.hdf5"
    path.write_bytes(clean[0].read_bytes())
    return path


def rewrite(data: h5py.Dataset, row: int, column: int, cell: np.ndarray) -> None:
    cells = data[row]
    cells[column] = cell
    data[row] = cells


def packet_events(path, row: int) -> int:
    with h5py.File(path) as f:
        return int(f["dvs/data"][row, 1].view(HEADER_DTYPE)["enumber"][0])


def expected_events(clean, rows: list[int]) -> np.ndarray:
    """The clean recording's events without those of the polarity packets in ``rows`` (the writer cuts packets in
    time order, so each packet is one run of events)."""
    path, _, events, _ = clean
    starts = np.cumsum([0] + [packet_events(path, r) for r in polarity_rows(path)])
    index = {row: k for k, row in enumerate(polarity_rows(path))}
    drop = np.concatenate([np.arange(starts[index[r]], starts[index[r] + 1]) for r in rows])
    return np.delete(events, drop)


def assert_events(got: np.ndarray, expected: np.ndarray) -> None:
    assert len(got) == len(expected)
    for name in ("x", "y", "p"):
        np.testing.assert_array_equal(got[name], expected[name])
    assert np.abs(got["t"] - expected["t"]).max() <= FIT_SHIFT_US


def inspect_json(path, capsys) -> dict:
    assert main([str(path), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def check_damage(clean, path, rows: list[int], capsys) -> None:
    """The damaged ``rows`` counted once each, the duration, events, frames and the inspect report as if they had
    never been recorded."""
    _, summary, _, frame_t = clean
    with Recording(path) as rec:
        got, (got_frames, _) = rec.events(), rec.frames()
        d = rec.diagnostics
        assert d.damaged_packets == len(rows)
        assert all(any(f"row {r}:" in e for e in d.damage_examples) for r in rows[: len(d.damage_examples)])
        assert len(rec.clock_segments) == 1  # damage is not a clock reset
        assert abs(rec.clock.offset_us - Recording(clean[0]).clock.offset_us) <= FIT_SHIFT_US
    assert_events(got, expected_events(clean, rows))
    assert len(got_frames) == len(frame_t) and np.abs(got_frames - frame_t).max() <= FIT_SHIFT_US
    s = inspect_json(path, capsys)
    assert s["skipped"]["damaged_packets"] == len(rows)
    span_s = (int(got["t"][-1]) - int(got["t"][0])) / 1e6
    assert s["duration_s"] == pytest.approx(span_s, abs=1e-5) == pytest.approx(summary["duration_s"], abs=0.05)
    assert s["events"]["count"] == len(got)
    assert main([str(path)]) == 0
    out = capsys.readouterr().out
    assert f"{len(rows)} damaged packet(s)" in out and f"damage: dvs/data row {rows[0]}:" in out


def test_64_flipped_bytes_in_one_payload_make_one_damaged_packet(clean, tmp_path, capsys):
    """One random bit flipped in each of 64 random bytes of one polarity packet's payload."""
    path = copy_of(clean, tmp_path)
    row = polarity_rows(path)[len(polarity_rows(path)) // 2]
    rng = np.random.default_rng(7)
    with h5py.File(path, "r+") as f:
        original = f["dvs/data"][row, 2]
        payload = original.copy()
        where = rng.choice(len(payload), 64, replace=False)
        payload[where] ^= (1 << rng.integers(0, 8, 64)).astype(np.uint8)
        rewrite(f["dvs/data"], row, 2, payload)
    words = payload.view("<u4").reshape(-1, 2).astype(np.int64)
    x, y = words[:, 0] >> 17, (words[:, 0] >> 2) & 0x7FFF
    taken = (words[:, 0] & 1 == 1) & (x < caer.WIDTH) & (y < caer.HEIGHT)  # what an unchecked reader keeps ...
    moved = np.abs(words[:, 1] - original.view("<u4")[1::2].astype(np.int64)) > FAR_US  # ... far off in time
    assert (taken & moved).any()
    check_damage(clean, path, [row], capsys)
    with Recording(path) as rec:
        rec.events()
        assert "polarity timestamps" in rec.diagnostics.damage_examples[0]


def test_bit_30_flipped_in_ten_timestamps_makes_ten_damaged_packets(clean, tmp_path, capsys):
    """One event in each of ten packets; in the first packet of the recording and in another one, the packet's last
    event (the one the clock fit samples, where the damage would look like a clock reset)."""
    path = copy_of(clean, tmp_path)
    rows = polarity_rows(path)[:1] + polarity_rows(path)[100:109]
    with h5py.File(path, "r+") as f:
        for k, row in enumerate(rows):
            words = f["dvs/data"][row, 2].view("<u4").copy()
            words[-1 if k < 2 else 2 * k + 1] ^= 1 << 30
            rewrite(f["dvs/data"], row, 2, words.view(np.uint8))
    check_damage(clean, path, rows, capsys)
    with pytest.raises(RecordingError, match=f"row {rows[0]}: polarity timestamps"), Recording(path, strict=True) as r:
        r.events()


def test_a_header_claiming_2_31_events_allocates_nothing(clean, tmp_path, capsys):
    """Before the check, ``events()`` asked for ~28 GB and failed with ENOMEM, while inspect read the file."""
    path = copy_of(clean, tmp_path)
    row = polarity_rows(path)[150]
    with h5py.File(path, "r+") as f:
        header = f["dvs/data"][row, 1].view(HEADER_DTYPE).copy()
        capacity = int(header["ecapacity"][0])
        header["enumber"] = 2**31 - 1
        rewrite(f["dvs/data"], row, 1, header.view(np.uint8))
    a, b = int(clean[2]["t"][1000]), int(clean[2]["t"][-1000])
    with Recording(path) as rec:
        window = rec.events(a, b)  # the bound of the event buffer counts sound packets only
        assert rec.diagnostics.damaged_packets == 1
        assert rec.diagnostics.damage_examples == [
            f"dvs/data row {row}: enumber {2**31 - 1} outside 0..ecapacity {capacity}"
        ]
        full = rec.events()
        np.testing.assert_array_equal(window, full[(full["t"] >= a) & (full["t"] < b)])
    with Recording(gzip_copy(path, tmp_path / "gzip.hdf5")) as rec:  # sizes read through h5py, not the heap
        np.testing.assert_array_equal(rec.events(), full)
        assert rec.diagnostics.damaged_packets == 1
    check_damage(clean, path, [row], capsys)


def test_a_frame_with_a_damaged_timestamp_is_skipped(clean, tmp_path):
    path = copy_of(clean, tmp_path)
    with h5py.File(path) as f:
        headers = f["dvs/data"][:, 1]
    frames = [
        i
        for i, h in enumerate(headers)
        if h.size == caer.HEADER_SIZE and h.view(HEADER_DTYPE)["etype"][0] == caer.FRAME
    ]
    row = frames[len(frames) // 2]
    with h5py.File(path, "r+") as f:
        words = f["dvs/data"][row, 2].view("<u4").copy()
        words[2] ^= 1 << 30  # ts_endframe, the frame's time
        rewrite(f["dvs/data"], row, 2, words.view(np.uint8))
    with Recording(path) as rec:
        ft, _ = rec.frames()
        assert rec.diagnostics.damaged_packets == 1 and "frame timestamps" in rec.diagnostics.damage_examples[0]
    expected = np.delete(clean[3], len(frames) // 2)
    assert len(ft) == len(expected) and np.abs(ft - expected).max() <= FIT_SHIFT_US


# ---------------------------------------------------------------- no false positives
def stored_events(path) -> np.ndarray:
    """(x, y, p) of every polarity event stored in the file, in row order: what a reader must return of it."""
    with h5py.File(path) as f:
        data = f["dvs/data"]
        words = np.concatenate(
            [
                data[r, 2][: 8 * int(data[r, 1].view(HEADER_DTYPE)["enumber"][0])].view("<u4").reshape(-1, 2)
                for r in polarity_rows(path)
            ]
        ).astype(np.int64)
    return np.stack([words[:, 0] >> 17, (words[:, 0] >> 2) & 0x7FFF, (words[:, 0] >> 1) & 1], axis=1)


def with_stall(path, make_events) -> None:
    """The queue stalls for 300 ms two blocks in: the packets after it arrive in one burst."""
    rows = read_rows(path)
    hosts = np.array([r[0] for r in rows])
    hosts[2 * CHUNK_ROWS] += 300_000
    write_rows(path, [(int(h), a, b) for h, (_, a, b) in zip(np.maximum.accumulate(hosts), rows)])


def with_reset(path, make_events) -> None:
    """A second recording joined on with a TIMESTAMP_RESET: the device clock restarts while the host clock goes on."""
    first = read_rows(path)
    second = path.with_name("second.hdf5")
    later = ClockModel(offset_us=first[-1][0] + 100_000)
    write_recording(second, make_events(20_000, 20_000, 1.0, 2), clock=later)
    write_rows(path, first + [(read_rows(second)[0][0] - 1, *reset_packet())] + read_rows(second))


@pytest.mark.parametrize(
    "clock, seconds, packet_us, edit",
    [
        (ClockModel(drift_ppm=20.0), 1.2, 10_000, None),
        (ClockModel(drift_ppm=400.0, latency_us=3_000, jitter_us=5_000), 30.0, 200_000, None),
        (ClockModel(), 1.2, 1_000, with_stall),
        (ClockModel(), 1.2, 10_000, with_reset),
    ],
    ids=["wrap", "drift-long-packets-jitter", "stall", "reset"],
)
def test_undamaged_recordings_keep_every_event(tmp_path, make_events, clock, seconds, packet_us, edit, capsys):
    """Every event stored is read, on one clock segment per reset, and nothing is counted as damage."""
    ev = make_events(40_000, (1 << 31) - int(seconds * 5e5), seconds)  # across a wrap
    path = write_recording(tmp_path / "rec.hdf5", ev, clock=clock, packet_us=packet_us)
    if edit is not None:
        edit(path, make_events)
    with Recording(path) as rec:
        got = rec.events()
        scanned = sum(len(group[0]) for group in rec.scan())
        assert rec.diagnostics.damaged_packets == 0 and rec.diagnostics.clock_wraps == 1
        assert len(rec.clock_segments) == (2 if edit is with_reset else 1)
    np.testing.assert_array_equal(np.stack([got["x"], got["y"], got["p"]], axis=1), stored_events(path))
    assert scanned == len(got)
    assert inspect_json(path, capsys)["skipped"]["damaged_packets"] == 0
