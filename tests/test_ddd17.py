"""Raw DDD17 recordings: writer/reader round trips, window reads, diagnostics and every bad-input case."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
from prepare_helpers import run_out, written_counts

from evsteer.data.ddd17 import ClockModel, Recording, RecordingError, caer, robust_clock_fit, write_recording
from evsteer.data.ddd17.caer import ALLOC_ROWS, CHUNK_ROWS, EVENT_DTYPE, HEIGHT, WIDTH
from evsteer.data.ddd17.example import write_example_recording

WRAP = 1 << 31
CLOCK = ClockModel(offset_us=1_499_000_000_000_000, drift_ppm=40.0, latency_us=1_000, jitter_us=800)


def expected_host(clock: ClockModel, device_t: np.ndarray) -> np.ndarray:
    return clock.to_host(device_t) + clock.latency_us


@pytest.fixture
def wrapped(tmp_path, make_events):
    """3 s of events, frames and signals across a device-clock wrap, with IMU packets; the signals are logged for
    the 3 s and then run out to one whole 128-sample block."""
    t0 = WRAP - 1_500_000
    ev = make_events(300_000, t0, 3.0)
    frame_end = np.arange(t0 + 40_000, t0 + 3_000_000, 40_000)
    times = np.stack([frame_end - 40_000, frame_end, frame_end - 20_000, frame_end], axis=1)
    images = np.random.default_rng(1).integers(0, 65_535, (len(frame_end), HEIGHT, WIDTH)).astype(np.uint16)
    sig_t = CLOCK.to_host(np.arange(t0, t0 + 3_000_000, 100_000))
    signals = {
        "steering_wheel_angle": run_out(sig_t, np.linspace(-90, 90, len(sig_t))),
        "vehicle_speed": run_out(sig_t, np.linspace(0, 60, len(sig_t))),
    }
    path = write_recording(
        tmp_path / "rec.hdf5", ev, frames=images, frame_times=times, signals=signals, clock=CLOCK, packet_events=2048
    )
    return path, ev, times, images, signals


def test_round_trip_across_a_clock_wrap(wrapped):
    path, ev, times, images, signals = wrapped
    written = written_counts(path)
    ev, times, images = ev[: written[caer.POLARITY]], times[: written[caer.FRAME]], images[: written[caer.FRAME]]
    assert ev["t"][0] < WRAP <= ev["t"][-1] and WRAP <= times[-1, 1]  # the wrap is inside what was written
    with Recording(path) as rec:
        got = rec.events()
        assert len(got) == len(ev)
        assert np.all(np.diff(got["t"]) >= 0), "event times go backwards"
        np.testing.assert_array_equal(got["x"], ev["x"])
        np.testing.assert_array_equal(got["y"], ev["y"])
        np.testing.assert_array_equal(got["p"], ev["p"])
        # mapped onto the host clock within the arrival jitter
        assert np.abs(got["t"] - expected_host(CLOCK, ev["t"])).max() < 1_000
        ft, img = rec.frames()
        np.testing.assert_array_equal(img, images)
        assert np.abs(ft - expected_host(CLOCK, times[:, 1])).max() < 1_000
        exposure = rec.frame_exposures()
        np.testing.assert_array_less(np.abs(exposure - expected_host(CLOCK, times[:, 2:])), 1_000)
        for name, (t, v) in signals.items():
            st, sv = rec.signal(name)
            np.testing.assert_array_equal(st, t)
            np.testing.assert_array_equal(sv, v)
        assert rec.signal_names == sorted(caer.SIGNAL_GROUPS)  # the recorder's groups, given or not
        assert len(rec.signal("engine_speed")[0]) == 0
        d = rec.diagnostics
        assert d.clock_wraps == 1
        assert d.packets[caer.IMU6] > 0 and d.packets[caer.FRAME] == len(images)
        assert d.damaged_packets == d.invalid_events == d.out_of_bounds_events == 0


def test_zero_tail_is_allocated_and_never_read_as_data(wrapped):
    path, ev, *_ = wrapped
    with h5py.File(path) as f:
        n = len(f["dvs/timestamp"])
        assert n % ALLOC_ROWS == 0 and f["dvs/data"].chunks == (CHUNK_ROWS, 3)
        assert f["dvs/timestamp"][-1] == 0 and f["dvs/data"][-1, 1].size == 0
        assert len(f["vehicle_speed/data"]) == ALLOC_ROWS and f["vehicle_speed/data"][-1].tolist() == [0, 0]
        row = f["dvs/data"][0]
        assert bytes(row[0]).decode("ascii") == str(f["dvs/timestamp"][0])  # row[0] is ASCII digits
    with Recording(path) as rec:
        assert len(rec.signal("vehicle_speed")[0]) == CHUNK_ROWS
        assert rec.diagnostics.tail_rows > 0
        assert len(rec.events()) == written_counts(path)[caer.POLARITY]


def test_window_reads_match_the_full_read_at_packet_boundaries(wrapped):
    path, *_ = wrapped
    with Recording(path) as rec:
        full = rec.events()
        t = full["t"]
        # packet boundaries: 2048 events per packet in this recording
        edges = [int(t[i]) for i in range(0, len(t), 2048)][:20]
        windows = [(a, b) for a, b in zip(edges, edges[1:])]
        windows += [(int(t[0]) - 10, int(t[0]) + 1), (int(t[-1]), int(t[-1]) + 1), (int(t[-1]) + 1, int(t[-1]) + 5)]
        windows += [(int(t[100]), int(t[100])), (int(t[5000]), int(t[-1000]))]
        for a, b in windows:
            got = rec.events(a, b)
            np.testing.assert_array_equal(got, full[(t >= a) & (t < b)])


def test_window_read_decodes_only_the_rows_it_needs(tmp_path, make_events):
    ev = make_events(400_000, 10_000_000, 20.0)
    path = write_recording(tmp_path / "long.hdf5", ev, packet_events=32, imu_rate_hz=None)
    with Recording(path) as rec:
        total = rec.diagnostics.rows
        assert total > 80 * CHUNK_ROWS
        fitted = rec.clock  # the fit samples a fixed number of blocks
        t0 = int(fitted.to_host(np.array([15_000_000]))[0])
        window = rec.events(t0, t0 + 200_000)
        assert len(window) > 0
        assert rec.diagnostics.rows_decoded < total / 2


def test_invalid_and_out_of_sensor_events_are_skipped_and_counted(tmp_path, make_events):
    ev = make_events(25_000, 0, 2.5)
    with_valid = np.empty(len(ev), EVENT_DTYPE.descr + [("valid", "u1")])
    for name in EVENT_DTYPE.names:
        with_valid[name] = ev[name]
    with_valid["valid"] = 1
    with_valid["valid"][::10] = 0
    with_valid["x"][5::50] = 400  # outside 0..345 (every 50th from 5: none of them invalid)
    path = write_recording(tmp_path / "rec.hdf5", with_valid)
    with_valid = with_valid[: written_counts(path)[caer.POLARITY]]
    with Recording(path) as rec:
        got = rec.events()
        keep = (with_valid["valid"] == 1) & (with_valid["x"] < WIDTH)
        np.testing.assert_array_equal(got["x"], with_valid["x"][keep])
        assert rec.diagnostics.invalid_events == np.count_nonzero(with_valid["valid"] == 0) > 0
        outside = (with_valid["valid"] == 1) & (with_valid["x"] >= WIDTH)
        assert rec.diagnostics.out_of_bounds_events == int(outside.sum())


def _overwrite_row(path, row: int, header: np.ndarray | None = None, payload: np.ndarray | None = None):
    with h5py.File(path, "r+") as f:
        cells = f["dvs/data"][row]
        if header is not None:
            cells[1] = header
        if payload is not None:
            cells[2] = payload
        f["dvs/data"][row] = cells


def _polarity_rows_of_size(path, size: int) -> list[int]:
    with h5py.File(path) as f:
        return [i for i, h in enumerate(f["dvs/data"][:, 1]) if h.size == size]


def _polarity_rows(path) -> list[int]:
    with h5py.File(path) as f:
        headers = f["dvs/data"][:, 1]
    return [i for i, h in enumerate(headers) if h.size == 28 and h[:2].view("<i2")[0] == caer.POLARITY]


def test_a_damaged_packet_in_the_middle_is_skipped_and_the_rest_is_read(tmp_path, make_events):
    ev = make_events(100_000, 0, 4.0)
    path = write_recording(tmp_path / "rec.hdf5", ev, packet_events=1000, imu_rate_hz=None)
    n_written = written_counts(path)[caer.POLARITY]
    rows = _polarity_rows(path)
    bad = rows[len(rows) // 2]
    with h5py.File(path) as f:
        lost = f["dvs/data"][bad, 1][:28].view(caer.HEADER_DTYPE)["enumber"][0]
        truncated = f["dvs/data"][bad, 2][:-8]
    _overwrite_row(path, bad, payload=truncated)
    with Recording(path) as rec:
        got = rec.events()
        assert len(got) == n_written - lost
        d = rec.diagnostics
        assert d.damaged_packets == 1
        assert f"row {bad}" in d.damage_examples[0] and "payload" in d.damage_examples[0]
    with Recording(path, strict=True) as rec, pytest.raises(RecordingError, match="payload is"):
        rec.events()


def test_header_of_the_wrong_size(tmp_path, make_events):
    path = write_recording(tmp_path / "rec.hdf5", make_events(30_000, 0, 3.0), imu_rate_hz=None)
    for row in _polarity_rows(path):
        _overwrite_row(path, row, header=np.zeros(27, np.uint8))
    rec = Recording(path)
    with pytest.raises(RecordingError, match=r"rec\.hdf5.*no polarity events") as info:
        rec.events()
    assert isinstance(info.value, ValueError)
    assert rec.diagnostics.damaged_packets == len(_polarity_rows_of_size(path, 27))  # each counted once
    with Recording(path, strict=True) as rec, pytest.raises(RecordingError, match="header is 27 bytes"):
        rec.events()


@pytest.mark.parametrize(
    "make_bad, message",
    [
        (lambda p: p.write_bytes(b""), "empty file"),
        (lambda p: p.write_bytes(b"this is not hdf5" * 100), "not an HDF5 file"),
        (lambda p: h5py.File(p, "w").close(), "no 'dvs' group"),
    ],
)
def test_bad_files_get_a_recording_error_naming_the_file(tmp_path, make_bad, message):
    path = tmp_path / "bad.hdf5"
    make_bad(path)
    with pytest.raises(RecordingError, match=message) as info:
        Recording(path)
    assert str(path) in str(info.value)


def test_truncated_file(tmp_path):
    path = write_example_recording(tmp_path / "rec.hdf5", seconds=1.0)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordingError, match="rec.hdf5"):
        with Recording(path) as rec:
            rec.events()
            rec.frames()


def test_unknown_signal_lists_the_signals_present(wrapped):
    with Recording(wrapped[0]) as rec, pytest.raises(RecordingError, match=", ".join(sorted(caer.SIGNAL_GROUPS))):
        rec.signal("wheel_speed")


def test_recording_without_polarity_events(tmp_path):
    """Frames and IMU packets only (~300 rows over 3 s): all frames but the last are in the blocks written."""
    frames = np.zeros((4, HEIGHT, WIDTH), np.uint16)
    path = write_recording(
        tmp_path / "frames_only.hdf5",
        np.zeros(0, EVENT_DTYPE),
        frames=frames,
        frame_times=np.array([10_000, 60_000, 110_000, 3_000_000]),
    )
    assert written_counts(path)[caer.FRAME] == 3
    with Recording(path) as rec:
        assert len(rec.frames()[0]) == 3
        with pytest.raises(RecordingError, match="no polarity events"):
            rec.events()


def test_frames_then_events_count_each_row_once(tmp_path, make_events):
    ev = make_events(40_000, 0, 2.0)
    valid = np.empty(len(ev), EVENT_DTYPE.descr + [("valid", "u1")])
    for name in EVENT_DTYPE.names:
        valid[name] = ev[name]
    valid["valid"] = np.arange(len(ev)) % 4 != 0
    path = write_recording(
        tmp_path / "rec.hdf5",
        valid,
        frames=np.zeros((5, HEIGHT, WIDTH), np.uint16),
        frame_times=np.arange(1, 6) * 150_000,
        packet_events=1000,
    )
    valid = valid[: written_counts(path)[caer.POLARITY]]
    with Recording(path) as rec:
        rec.frames()
        rec.frames()
        assert rec.diagnostics.invalid_events == 0  # frames alone do not decode events
        rec.events()
        rec.events()
        d = rec.diagnostics
        invalid = np.count_nonzero(valid["valid"] == 0)
        assert d.invalid_events == invalid > 0 and d.packets[caer.FRAME] == 5 and d.rows_decoded == d.rows


def test_empty_rows_in_the_middle_are_counted(tmp_path, make_events):
    ev = make_events(60_000, 0, 3.0)
    path = write_recording(tmp_path / "rec.hdf5", ev, packet_events=1000, imu_rate_hz=None)
    n_written = written_counts(path)[caer.POLARITY]
    with h5py.File(path, "r+") as f:
        cells = f["dvs/data"][3]
        lost = cells[1][:28].view(caer.HEADER_DTYPE)["enumber"][0] if cells[1][:2].view("<i2")[0] == 1 else 0
        f["dvs/data"][3] = np.array([np.zeros(0, np.uint8)] * 3, dtype=object)
        f["dvs/timestamp"][3] = 0
    with Recording(path) as rec:
        assert len(rec.events()) == n_written - lost
        assert rec.diagnostics.empty_rows == 1


def test_robust_clock_fit_ignores_stalled_packets():
    rng = np.random.default_rng(0)
    device = np.sort(rng.integers(0, 600_000_000, 2000))
    host = 1_500_000_000_000_000 + device + (device * 50e-6).astype(np.int64) + 1_000 + rng.integers(-400, 400, 2000)
    host[::100] += 250_000  # queue stalls: late arrivals
    fit = robust_clock_fit(device, host)
    assert fit.packets_rejected >= 20
    assert abs(fit.drift_ppm - 50.0) < 1.0
    assert np.abs(fit.to_host(device) - (host - 0)).max() > 200_000  # stalls stay outliers
    clean = np.ones(len(device), bool)
    clean[::100] = False
    assert np.abs(fit.to_host(device[clean]) - host[clean]).max() < 1_000
