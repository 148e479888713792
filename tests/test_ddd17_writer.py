"""The writer against the recorder's and libcaer's rules (ddd17-format.md, ddd20-utils, libcaer headers), byte by byte.

The rows are decoded here from those rules alone, so that a writer and a reader agreeing on a wrong layout fail.
"""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from evsteer.data.ddd17 import EVENT_DTYPE, ClockModel, Recording, write_recording
from evsteer.data.ddd17.caer import HEADER_DTYPE, HEIGHT, WIDTH
from evsteer.data.ddd17.example import write_example_recording
from evsteer.data.synthetic import generate_recording

WRAP = 1 << 31
CLOCK = ClockModel(offset_us=1_499_000_000_000_000, drift_ppm=40.0)
SIGNAL_GROUPS = {  # ddd20-utils record.py, dtypes_vi
    "accelerator_pedal_position",
    "brake_pedal_status",
    "engine_speed",
    "fine_odometer_since_restart",
    "fuel_consumed_since_restart",
    "fuel_level",
    "headlamp_status",
    "high_beam_status",
    "ignition_status",
    "lateral_acceleration",
    "latitude",
    "longitude",
    "longitudinal_acceleration",
    "odometer",
    "parking_brake_status",
    "steering_wheel_angle",
    "torque_at_transmission",
    "transmission_gear_position",
    "gear_lever_position",
    "vehicle_speed",
    "windshield_wiper_status",
}
SPECIAL, POLARITY, FRAME, IMU6 = 0, 1, 2, 3
SIZES = {SPECIAL: 8, POLARITY: 8, FRAME: 36 + 2 * WIDTH * HEIGHT, IMU6: 36}
TS_OFFSETS = {SPECIAL: 4, POLARITY: 4, FRAME: 8, IMU6: 4}  # libcaer: offsetof the main timestamp (frame: ts_endframe)


@pytest.fixture(scope="module")
def wrapped(tmp_path_factory):
    """1.4 s across a wrap: events (every 7th invalid, two on either side of the wrap), frames (one ending exactly
    on the wrap, one exposed across it), IMU, steering of 300 samples and a speed of exactly 2048."""
    rng = np.random.default_rng(3)
    t0 = WRAP - 700_000
    t = np.sort(np.r_[rng.integers(t0, t0 + 1_400_000, 40_000), WRAP - 1, WRAP])
    ev = np.empty(len(t), EVENT_DTYPE.descr + [("valid", "u1")])
    ev["t"], ev["x"], ev["y"], ev["p"] = t, rng.integers(0, WIDTH, len(t)), rng.integers(0, HEIGHT, len(t)), t % 2
    ev["valid"] = np.arange(len(t)) % 7 != 0
    ends = np.sort(np.r_[np.arange(WRAP - 650_000, WRAP + 650_001, 50_000), WRAP + 10_000])
    times = np.stack([ends - 40_000, ends, ends - 30_000, ends - 5_000], axis=1)
    images = rng.integers(0, 65_536, (len(ends), HEIGHT, WIDTH)).astype(np.uint16)
    steer_t = CLOCK.to_host(t0 + 100_000 * np.arange(300))
    speed_t = CLOCK.to_host(t0 + 1_000 * np.arange(2048))
    signals = {
        "steering_wheel_angle": (steer_t, np.linspace(-90, 90, 300)),
        "vehicle_speed": (speed_t, np.linspace(0, 60, 2048)),
    }
    path = write_recording(
        tmp_path_factory.mktemp("rec") / "rec.hdf5", ev, frames=images, frame_times=times, signals=signals, clock=CLOCK
    )
    return path, ev, times, images, signals


def raw_packets(path) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """(host µs, headers, payloads) of the non-empty dvs rows, in row order."""
    with h5py.File(path) as f:
        host = f["dvs/timestamp"][:]
        rows = f["dvs/data"][: int(np.count_nonzero(host))]
    headers = np.concatenate([r[1] for r in rows]).view(HEADER_DTYPE)
    return host[host > 0], headers, [r[2] for r in rows]


def device_times(header, payload) -> np.ndarray:
    """Full device µs of the main timestamp of each event of a packet: (eoverflow << 31) | 31-bit timestamp."""
    words = payload.view("<u4").reshape(header["enumber"], header["esize"] // 4)
    ts = words[:, header["eoffset"] // 4].astype(np.int64)
    assert np.all(ts < WRAP)
    return int(header["eoverflow"]) << 31 | ts


def test_every_stream_is_written_in_whole_blocks_as_view_py_finds_its_end(wrapped):
    path, *_, signals = wrapped
    with h5py.File(path) as f:
        for name in ["dvs", *sorted(SIGNAL_GROUPS)]:
            ts = f[name]["timestamp"][:]
            n = int(np.count_nonzero(ts))
            assert n % 128 == 0 and np.all(ts[:n] > 0) and np.all(ts[n:] == 0), name
            blocks = [b for b in range(len(ts) // 128) if ts[b * 128]]
            if blocks:  # view.py: the end time is the last row of the last block whose first row is non-empty
                assert ts[(blocks[-1] + 1) * 128 - 1] > 0, name
        n = int(np.count_nonzero(f["dvs/timestamp"][:]))
        assert n >= 256 and f["dvs/data"][n - 1, 1].size == 28 and f["dvs/data"][n, 1].size == 0
        steering = f["steering_wheel_angle/timestamp"][:]
        np.testing.assert_array_equal(steering[steering > 0], signals["steering_wheel_angle"][0][:256])  # of 300
        assert np.count_nonzero(f["vehicle_speed/timestamp"][:]) == 2048  # whole blocks: nothing lost


def test_all_signal_groups_exist_with_the_recorders_allocation(wrapped):
    path, *_ = wrapped
    with h5py.File(path) as f:
        assert set(f.keys()) == SIGNAL_GROUPS | {"dvs"}
        for name in SIGNAL_GROUPS:
            data, ts = f[name]["data"], f[name]["timestamp"]
            assert data.dtype == np.float64 and ts.dtype == np.int64 and data.chunks == (128, 2)
            assert data.shape == (len(ts), 2) and len(ts) % 2048 == 0
            np.testing.assert_array_equal(data[:, 0], ts[:])
        assert np.count_nonzero(f["engine_speed/data"][:]) == 0 and len(f["engine_speed/data"]) == 2048
        assert len(f["vehicle_speed/data"]) == 4096  # the recorder grew the dataset as soon as it was full
    with pytest.raises(ValueError, match="wheel_speed"):
        write_recording(path.with_name("bad.hdf5"), np.zeros(0, EVENT_DTYPE), signals={"wheel_speed": ([1], [0.0])})


def test_headers_are_as_libcaer_fills_them(wrapped):
    _, headers, payloads = raw_packets(wrapped[0])
    assert set(headers["etype"]) == {SPECIAL, POLARITY, FRAME, IMU6}
    for h, payload in zip(headers, payloads):
        assert h["esize"] == SIZES[h["etype"]] and h["eoffset"] == TS_OFFSETS[h["etype"]]
        assert h["ecapacity"] == h["enumber"] and len(payload) == h["enumber"] * h["esize"]
        valid_bits = payload.view("<u4").reshape(h["enumber"], -1)[:, 0] & 1
        assert h["evalid"] == valid_bits.sum()


def test_frame_words_are_31_bit_with_the_epoch_in_eoverflow(wrapped):
    path, _, times, images, _ = wrapped
    _, headers, payloads = raw_packets(path)
    frames = [(h, p) for h, p in zip(headers, payloads) if h["etype"] == FRAME]
    n = len(frames)
    assert 20 < n < len(times)
    for (h, payload), given in zip(frames, times):
        words = payload[:36].view("<u4").astype(np.int64)
        assert np.all(words[1:5] < WRAP)
        epoch = int(h["eoverflow"])
        assert epoch == given[1] >> 31 and words[1:5].tolist() == (given & (WRAP - 1)).tolist()
    with Recording(path) as rec:
        ft, img = rec.frames()
        np.testing.assert_array_equal(img, images[:n])
        assert np.abs(ft - CLOCK.to_host(times[:n, 1]) - CLOCK.latency_us).max() < 1_000
        exposure = rec.frame_exposures()  # the frame ending 10 ms after the wrap was exposed from 20 ms before it
        assert np.abs(exposure - CLOCK.to_host(times[:n, 2:]) - CLOCK.latency_us).max() < 1_000


def test_frame_info_word_is_valid_grayscale(wrapped):
    _, headers, payloads = raw_packets(wrapped[0])
    info = {int(p[:4].view("<u4")[0]) for h, p in zip(headers, payloads) if h["etype"] == FRAME}
    # frame.h: bit 0 valid, bits 1..3 color channels (GRAYSCALE = 1), bits 4..7 color filter (MONO = 0), 8.. ROI 0
    assert info == {1 | 1 << 1}


def test_wrap_marker_ends_its_epoch_before_any_packet_of_the_next(wrapped):
    _, headers, payloads = raw_packets(wrapped[0])
    (row,) = np.flatnonzero(headers["etype"] == SPECIAL)
    data, ts = payloads[row].view("<u4")
    assert data & 1 == 1 and (data >> 1) & 0x7F == 0  # valid, TIMESTAMP_WRAP
    assert ts == 0x7FFFFFFF and headers["eoverflow"][row] == 0  # INT32_MAX in a packet of the epoch that ends
    assert np.all(headers["eoverflow"][:row] == 0) and np.all(headers["eoverflow"][row + 1 :] == 1)
    last = [device_times(h, p)[-1] for h, p in zip(headers, payloads)]
    # the event 1 µs before the wrap ties with the marker's time and still comes first; the frame ending on the wrap
    # comes after it
    assert headers["etype"][row - 1] == POLARITY and last[row - 1] == WRAP - 1
    assert headers["etype"][row + 1] == FRAME and last[row + 1] == WRAP


def test_no_packet_spans_a_wrap(wrapped):
    _, ev, *_ = wrapped
    _, headers, payloads = raw_packets(wrapped[0])
    for etype in (POLARITY, IMU6, FRAME):
        t = np.concatenate([device_times(h, p) for h, p in zip(headers, payloads) if h["etype"] == etype])
        assert np.all(np.diff(t) >= 0), etype  # a packet's events after a wrap read in its old epoch would go back
        assert t[0] < WRAP <= t[-1]
    polarity = [(h, p) for h, p in zip(headers, payloads) if h["etype"] == POLARITY]
    t = np.concatenate([device_times(h, p) for h, p in polarity])
    np.testing.assert_array_equal(t, ev["t"][: len(t)])  # the events written are the first ones, unwrapped right


def test_reader_agrees_on_everything_written(wrapped):
    path, ev, _, _, signals = wrapped
    _, headers, payloads = raw_packets(path)
    words = np.concatenate([p for h, p in zip(headers, payloads) if h["etype"] == POLARITY]).view("<u4")
    data, ts = words[0::2], words[1::2]
    valid = (data & 1) == 1
    with Recording(path) as rec:
        got = rec.events()
        np.testing.assert_array_equal(got["x"], data[valid] >> 17)
        np.testing.assert_array_equal(got["y"], (data[valid] >> 2) & 0x7FFF)
        np.testing.assert_array_equal(got["p"], (data[valid] >> 1) & 1)
        written = ev[: len(ts)][valid]
        assert np.abs(got["t"] - CLOCK.to_host(written["t"]) - CLOCK.latency_us).max() < 1_000
        for name, (t, v) in signals.items():
            st, sv = rec.signal(name)
            n = len(t) // 128 * 128
            np.testing.assert_array_equal(st, t[:n])
            np.testing.assert_array_equal(sv, v[:n])
        assert rec.diagnostics.clock_wraps == 1 and rec.diagnostics.damaged_packets == 0


@pytest.mark.parametrize("make", ["example", "synthetic"])
def test_signals_outlast_the_events_that_are_written(tmp_path, make):
    path = tmp_path / "rec.hdf5"
    if make == "example":
        write_example_recording(path, seconds=2.0, rate_hz=50_000)
    else:
        generate_recording(path, "day", 1.0, 0, speed_kmh=40, scenes=["rural"])
    with Recording(path) as rec:
        events = rec.events()
        for name in ("steering_wheel_angle", "vehicle_speed"):
            st, _ = rec.signal(name)
            assert len(st) % 128 == 0 and st[0] < events["t"][0] + 200_000 and st[-1] > events["t"][-1], name
