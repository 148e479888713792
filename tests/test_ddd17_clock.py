"""The clock fit of raw recordings: drift with its uncertainty, one fit per device-clock reset, late frame packets."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from evsteer.cli.inspect import main
from evsteer.data.ddd17 import ClockModel, Recording, caer, robust_clock_fit, write_recording
from evsteer.data.ddd17.caer import ALLOC_ROWS, CHUNK_ROWS, HEIGHT, WIDTH
from evsteer.data.ddd17.clock import RESET_JUMP_US, find_resets

H0 = 1_500_000_000_000_000
CLOCK_A = ClockModel(offset_us=H0, latency_us=1_000, jitter_us=800)
CLOCK_B = ClockModel(offset_us=H0 + 7_500_000, latency_us=1_000, jitter_us=800)  # the clock restarts 7.5 s in


def truth(clock: ClockModel, device_t: np.ndarray) -> np.ndarray:
    return clock.to_host(device_t) + clock.latency_us


# ---------------------------------------------------------------- drift and its standard error
def sparse_file(path, seconds: float, clock: ClockModel, make_events, seed: int = 0):
    ev = make_events(int(200 * seconds), 5_000_000, seconds, seed)
    return write_recording(path, ev, clock=clock, packet_us=100_000, imu_rate_hz=None, seed=seed), ev


def test_a_known_drift_is_found_within_its_standard_error(tmp_path, make_events):
    path, _ = sparse_file(tmp_path / "drift.hdf5", 100.0, ClockModel(drift_ppm=80.0), make_events)
    with Recording(path) as rec:
        c = rec.clock
    assert c.drift_resolved and c.drift_se_ppm < 2.0
    assert abs(c.drift_fit_ppm - 80.0) < 3 * c.drift_se_ppm and c.drift_ppm == pytest.approx(c.drift_fit_ppm)


def test_no_drift_over_a_long_file_is_consistent_with_zero(tmp_path, make_events):
    path, _ = sparse_file(tmp_path / "flat.hdf5", 100.0, ClockModel(drift_ppm=0.0), make_events)
    with Recording(path) as rec:
        c = rec.clock
    assert c.drift_se_ppm < 2.0 and abs(c.drift_fit_ppm) < 3 * c.drift_se_ppm
    assert not c.drift_resolved and c.slope == 0.0


def test_an_unresolved_drift_falls_back_to_an_offset_only_fit(tmp_path, make_events):
    """3 s with 2 ms of arrival jitter: the fitted slope is noise (tens of ppm) and is not applied."""
    clock = ClockModel(drift_ppm=0.0, jitter_us=2_000)
    ev = make_events(60_000, 5_000_000, 3.0)
    path = write_recording(tmp_path / "short.hdf5", ev, clock=clock)
    with Recording(path) as rec:
        c = rec.clock
        got = rec.events()
    assert not c.drift_resolved and c.slope == 0.0 and c.drift_ppm == 0.0
    assert c.drift_se_ppm > 10 and abs(c.drift_fit_ppm) < 3 * c.drift_se_ppm
    assert np.abs(got["t"] - truth(clock, ev["t"][: len(got)])).max() < 1_500


def test_correlated_arrivals_widen_the_standard_error():
    """Pairs of packets sharing one queueing delay carry half the information: grouped, the SE says so."""
    rng = np.random.default_rng(0)
    device = np.sort(rng.integers(0, 600_000_000, 2000))
    host = H0 + device + np.repeat(rng.integers(-400, 400, 1000), 2)
    plain = robust_clock_fit(device, host)
    grouped = robust_clock_fit(device, host, np.arange(2000) // 2)
    assert grouped.drift_se_ppm > 1.25 * plain.drift_se_ppm
    assert grouped.drift_fit_ppm == pytest.approx(plain.drift_fit_ppm)


# ---------------------------------------------------------------- finding resets
def reader(n_rows: int, resets: list[int], idle: tuple[int, ...] = (), special: tuple[int, ...] = ()):
    """One packet per host ms; the device clock starts at 7 s and restarts at 0 on each row of ``resets``. Rows in
    ``idle`` hold no sampled packet, rows in ``special`` a TIMESTAMP_RESET event. Returns the reader and its calls."""
    rows = np.arange(n_rows, dtype=np.int64)
    segment = np.searchsorted(np.array(resets, np.int64), rows, side="right")
    starts = np.r_[0, resets].astype(np.int64)
    device = (rows - starts[segment]) * 1_000 + np.where(segment == 0, 7_000_000, 0)
    host = H0 + rows * 1_000
    sampled = ~np.isin(rows, idle + special)
    calls = []

    def read(a: int, b: int):
        calls.append((a, b))
        keep = sampled[a:b]
        marks = np.array([s for s in special if a <= s < b], np.int64)
        return rows[a:b][keep], device[a:b][keep], host[a:b][keep], marks

    return read, calls, host


def runs(n_rows: int) -> list[tuple[int, int]]:
    starts = np.unique(np.linspace(0, n_rows - 8, 128).astype(int)).tolist()
    return [(a, min(a + 8, b)) for a, b in zip(starts, starts[1:] + [n_rows])]


def test_one_clock_costs_no_reads_beyond_the_sample():
    read, calls, _ = reader(1_000_000, [])
    resets, samples = find_resets(read, runs(1_000_000))
    assert resets == [] and len(calls) == 128 and len(samples.row) == 128 * 8


def test_a_reset_between_sampled_runs_is_located_to_the_row():
    read, calls, _ = reader(1_000_000, [654_321])
    resets, _ = find_resets(read, runs(1_000_000))
    assert resets == [654_321]
    assert sum(b - a for a, b in calls) < 128 * 8 + 1_000  # bisection, not a scan


def test_two_resets_inside_one_gap_are_both_found():
    read, _, _ = reader(1_000_000, [300_100, 300_600])  # the 500-row segment between them is never sampled
    assert find_resets(read, runs(1_000_000))[0] == [300_100, 300_600]


def test_a_reset_starts_after_its_special_event():
    read, _, _ = reader(100_000, [50_000], idle=(49_998, 49_999), special=(49_997,))
    assert find_resets(read, runs(100_000))[0] == [49_998]
    read, _, _ = reader(100_000, [50_000], idle=(49_997, 49_998, 49_999))
    assert find_resets(read, runs(100_000))[0] == [50_000]


def test_a_late_packet_is_not_a_reset():
    read, _, host = reader(1_000_000, [])
    host[400_000:400_400] += 300_000  # a 300 ms stall sampled by no run ...
    host[runs(1_000_000)[51][0]] += 10 * RESET_JUMP_US  # ... and one sampled late packet
    assert find_resets(read, runs(1_000_000))[0] == []


# ---------------------------------------------------------------- recordings with a reset
def write_rows(path, cells: list[tuple[int, np.ndarray, np.ndarray]]) -> None:
    """A dvs stream of (host µs, header, payload) rows in the recorder's layout (chunks, zero tail)."""
    n = len(cells)
    size = (n // ALLOC_ROWS + 1) * ALLOC_ROWS
    with h5py.File(path, "w") as f:
        data = f.create_dataset("dvs/data", (size, 3), chunks=(CHUNK_ROWS, 3), dtype=h5py.vlen_dtype(np.uint8))
        stamps = f.create_dataset("dvs/timestamp", (size,), chunks=(CHUNK_ROWS,), dtype=np.int64)
        block = np.empty((n, 3), dtype=object)
        for i, (host, header, payload) in enumerate(cells):
            block[i] = (np.frombuffer(str(host).encode("ascii"), np.uint8), header, payload)
        data[:n] = block
        stamps[:n] = [c[0] for c in cells]


def read_rows(path) -> list[tuple[int, np.ndarray, np.ndarray]]:
    with h5py.File(path) as f:
        stamps = f["dvs/timestamp"][:]
        n = int(np.flatnonzero(stamps > 0)[-1]) + 1
        cells = f["dvs/data"][:n]
    return [(int(stamps[i]), cells[i, 1], cells[i, 2]) for i in range(n)]


def reset_packet() -> tuple[np.ndarray, np.ndarray]:
    header = np.zeros(1, caer.HEADER_DTYPE)
    header[0] = (caer.SPECIAL, 1, caer.SPECIAL_SIZE, 4, 0, 1, 1, 1)
    return header.view(np.uint8), caer.special_payload(caer.TIMESTAMP_RESET, 0)


@pytest.fixture(params=[True, False], ids=["reset-event", "clock-jump-only"])
def restarted(request, tmp_path, make_events):
    """2 s of events and frames, then the device clock restarts (at 7.5 s host) for 2 s more."""
    parts = []
    for name, clock, t0, seed in (("a", CLOCK_A, 5_000_000, 1), ("b", CLOCK_B, 20_000, 2)):
        ev = make_events(40_000, t0, 2.0, seed)
        frame_t = np.arange(t0 + 50_000, t0 + 2_000_000, 100_000)
        images = np.random.default_rng(seed).integers(0, 65_535, (len(frame_t), HEIGHT, WIDTH)).astype(np.uint16)
        path = write_recording(tmp_path / f"{name}.hdf5", ev, frames=images, frame_times=frame_t, clock=clock)
        parts.append((ev, frame_t, read_rows(path)))
    a_rows, b_rows = parts[0][2], parts[1][2]
    marker = [(b_rows[0][0] - 1, *reset_packet())] if request.param else []
    write_rows(tmp_path / "rec.hdf5", a_rows + marker + b_rows)
    first_b = len(a_rows) + len(marker)
    first_b_packet = first_b + next(
        i for i, (_, h, _) in enumerate(b_rows) if h.view(caer.HEADER_DTYPE)["etype"][0] in (caer.POLARITY, caer.FRAME)
    )
    return tmp_path / "rec.hdf5", parts, first_b if request.param else first_b_packet, len(marker)


def test_each_clock_segment_lands_on_the_host_timeline(restarted):
    path, ((ev_a, ft_a, _), (ev_b, ft_b, _)), boundary, markers = restarted
    with Recording(path) as rec:
        segments = rec.clock_segments
        got = rec.events()
        ft, _ = rec.frames()
        resets = rec.diagnostics.timestamp_resets
    assert [(s.start_row, s.stop_row) for s in segments] == [(0, boundary), (boundary, segments[1].stop_row)]
    assert np.all(np.diff(got["t"]) >= 0) and np.all(np.diff(ft) >= 0)
    n_a = int(np.count_nonzero(got["t"] < H0 + 7_250_000))
    for part, ev, clock in ((got[:n_a], ev_a, CLOCK_A), (got[n_a:], ev_b, CLOCK_B)):
        assert len(part) > 0.9 * len(ev)
        for field in ("x", "y", "p"):
            np.testing.assert_array_equal(part[field], ev[field][: len(part)])
        assert np.abs(part["t"] - truth(clock, ev["t"][: len(part)])).max() < 1_000
    n_fa = int(np.count_nonzero(ft < H0 + 7_250_000))
    assert np.abs(ft[:n_fa] - truth(CLOCK_A, ft_a[:n_fa])).max() < 1_000
    assert np.abs(ft[n_fa:] - truth(CLOCK_B, ft_b[: len(ft) - n_fa])).max() < 1_000
    assert resets == markers  # the diagnostics count reset events; a clock jump alone is found all the same


def test_a_window_across_the_reset_reads_as_the_full_read(restarted):
    path = restarted[0]
    with Recording(path) as rec:
        full = rec.events()
        t = full["t"]
        for a, b in ((H0 + 6_900_000, H0 + 7_600_000), (H0 + 7_000_000, H0 + 7_520_000)):
            np.testing.assert_array_equal(rec.events(a, b), full[(t >= a) & (t < b)])
        ft, img = rec.frames()
        wt, wimg = rec.frames(H0 + 6_800_000, H0 + 7_700_000)
        inside = (ft >= H0 + 6_800_000) & (ft < H0 + 7_700_000)
        np.testing.assert_array_equal(wt, ft[inside])
        np.testing.assert_array_equal(wimg, img[inside])


def test_inspect_prints_every_clock_segment(restarted, capsys):
    path = restarted[0]
    assert main([str(path), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert len(s["clock"]["segments"]) == 2 and s["clock"]["drift_se_ppm"] > 0
    assert main([str(path)]) == 0
    out = capsys.readouterr().out
    assert "2 clock segment(s)" in out and "  segment 1   rows" in out and "+-" in out


# ---------------------------------------------------------------- a late frame packet
def test_a_frame_packet_arriving_after_the_margin_is_still_read(tmp_path, make_events):
    """A 300 ms stall from the start of a 128-row block: the frame inside it arrives long after its end of frame."""
    frame_t = np.arange(1_050_000, 4_000_000, 50_000)
    images = np.random.default_rng(0).integers(0, 65_535, (len(frame_t), HEIGHT, WIDTH)).astype(np.uint16)
    ev = make_events(30_000, 1_000_000, 3.0)
    path = write_recording(
        tmp_path / "rec.hdf5", ev, frames=images, frame_times=frame_t, clock=CLOCK_A, packet_us=1_000, imu_rate_hz=None
    )
    rows = read_rows(path)
    stall = 8 * CHUNK_ROWS
    late = next(i for i in range(stall, len(rows)) if rows[i][1].view(caer.HEADER_DTYPE)["etype"][0] == caer.FRAME)
    hosts = np.array([r[0] for r in rows])
    hosts[stall] += 300_000
    hosts = np.maximum.accumulate(hosts)
    write_rows(path, [(int(h), header, payload) for h, (_, header, payload) in zip(hosts, rows)])
    k = int(np.flatnonzero(frame_t == rows[late][2][8:12].view("<u4")[0])[0])
    with Recording(path) as rec:
        ft, img = rec.frames()
        assert abs(ft[k] - truth(CLOCK_A, frame_t[k])) < 1_000
        assert hosts[late] - ft[k] > 250_000  # the packet arrived long after its frame ended
        t1 = int(ft[k]) + 1
        wt, wimg = rec.frames(t1 - 120_000, t1)
        inside = (ft >= t1 - 120_000) & (ft < t1)
        np.testing.assert_array_equal(wt, ft[inside])
        np.testing.assert_array_equal(wimg, img[inside])
        assert wt[-1] == ft[k]
