"""Synthetic recordings: decoding, determinism, and the physics the paper's argument rests on (short recordings)."""

from __future__ import annotations

import numpy as np
import pytest
from hydra import compose, initialize_config_dir

from evsteer.data.ddd17 import Recording
from evsteer.data.synthetic import generate_recording, load_condition
from evsteer.data.synthetic.aps import window_weights
from evsteer.data.synthetic.config import condition_names
from evsteer.data.synthetic.dvs import DvsSensor, log_response
from evsteer.data.synthetic.render import HEIGHT, WIDTH, shift_rows
from evsteer.data.synthetic.road import make_road
from evsteer.data.synthetic.vehicle import DriverParams, body_pitch, drive

FULL_SCALE = 1023 << 6  # 10-bit code left-aligned in uint16


def record(tmp_path_factory, condition, seconds=1.5, seed=1, traffic=False, **kwargs):
    """Generate and decode a recording (without other vehicles unless ``traffic``, so that only our car's motion
    moves the scene): (events, frame times, frames, {signal: (t, v)})."""
    path = tmp_path_factory.mktemp("rec") / "rec.hdf5"
    generate_recording(path, condition, seconds, seed, traffic=traffic, **kwargs)
    with Recording(path) as rec:
        events = rec.events()
        times, frames = rec.frames()
        signals = {name: rec.signal(name) for name in rec.signal_names}
    return events, times, frames, signals


def rate(events, seconds):
    return len(events) / seconds


@pytest.fixture(scope="module")
def day_moving(tmp_path_factory):
    return record(tmp_path_factory, "day", 2.0, speed_kmh=60, scenes=["rural"])


@pytest.fixture(scope="module")
def day_stopped(tmp_path_factory):
    return record(tmp_path_factory, "day", 2.0, speed_kmh=0, scenes=["rural"])


@pytest.fixture(scope="module")
def night_stopped(tmp_path_factory):
    return record(tmp_path_factory, "night", 2.0, speed_kmh=0, scenes=["rural"])


def test_recording_decodes_with_real_driving_rates(day_moving):
    events, times, frames, signals = day_moving
    assert 0.1e6 <= rate(events, 2.0) <= 3e6
    assert set(np.unique(events["p"])) == {0, 1}
    assert events["x"].max() < WIDTH and events["y"].max() < HEIGHT
    assert np.all(np.diff(events["t"]) >= 0)
    assert frames.dtype == np.uint16 and frames.shape[1:] == (HEIGHT, WIDTH)
    # 20 fps over the events written (the writer loses the last packets, fewer than one 128-row block)
    assert np.all(np.abs(np.diff(times) - 50_000) < 1_000)
    assert abs(len(frames) - (events["t"][-1] - events["t"][0]) / 50_000) <= 2 and len(frames) >= 30
    assert np.all(frames % 64 == 0)  # 10-bit ADC codes
    for name in (
        "steering_wheel_angle",
        "vehicle_speed",
        "accelerator_pedal_position",
        "brake_pedal_status",
        "headlamp_status",
        "latitude",
        "longitude",
    ):
        assert name in signals
    t, v = signals["steering_wheel_angle"]
    assert 90_000 <= np.median(np.diff(t)) <= 110_000  # ~10 Hz CAN ...
    assert len(t) == 128  # ... 20 samples in the 2 s, logged on to one whole block
    assert events["t"][0] - 1_000_000 < t[0] < events["t"][-1]  # one host timeline
    np.testing.assert_allclose(signals["vehicle_speed"][1], 60.0)


def test_standing_still_gives_noise_only(day_moving, day_stopped, night_stopped):
    moving = rate(day_moving[0], 2.0)
    assert rate(day_stopped[0], 2.0) < 0.01 * moving
    noise_hz = load_condition("night").dvs.shot_noise_hz
    assert rate(night_stopped[0], 2.0) < 1.5 * noise_hz * HEIGHT * WIDTH  # shot noise and leak, nothing more
    assert np.all(day_stopped[3]["vehicle_speed"][1] < 20)


def test_night_frames_are_dark_and_noisy(day_stopped, night_stopped):
    def mean_and_relative_noise(frames):
        f = frames[5:].astype(np.float64) / FULL_SCALE  # static scene: the frame-to-frame spread is noise only
        per_pixel = f.std(axis=0) / np.maximum(f.mean(axis=0), 1 / 1023)
        return f.mean(), np.median(per_pixel)

    day_mean, day_noise = mean_and_relative_noise(day_stopped[2])
    night_mean, night_noise = mean_and_relative_noise(night_stopped[2])
    assert night_mean < 0.2 < day_mean
    assert night_noise > 2 * day_noise


def test_day_sun_saturates_frames_while_events_keep_edges(tmp_path_factory):
    events, _, frames, _ = record(tmp_path_factory, "day_sun", 2.0, speed_kmh=60, scenes=["rural"])
    clipped = frames[len(frames) // 2 :] >= FULL_SCALE
    assert clipped.mean() > 0.03
    saturated = clipped.mean(axis=0) > 0.5  # saturated in most frames of the second second
    late = events[events["t"] >= events["t"][0] + 1_000_000]
    per_pixel = np.bincount(late["y"].astype(np.int64) * WIDTH + late["x"], minlength=HEIGHT * WIDTH)
    # the saturated pixels below the horizon (road towards the sun) still fire events
    rows = np.arange(HEIGHT)[:, None] > HEIGHT // 2 - 8  # below the horizon
    region = (saturated & rows).ravel()
    assert region.sum() > 50
    assert per_pixel[region].mean() > 1.0


def test_motion_blur_grows_with_speed(tmp_path_factory):
    dusk = {"base": "evening", "light": {"ambient": 0.05}}  # exposure still capped, the asphalt above the noise

    def sharpness(speed):
        frames = record(tmp_path_factory, dusk, 1.5, speed_kmh=speed, scenes=["rural"])[2]
        lane = frames[5:, 200:260, 140:206].astype(np.float64)  # asphalt just ahead, between the lane lines
        binned = lane.reshape(len(lane), 15, 4, 33, 2).mean((2, 4))  # averages the pixel noise down
        return np.abs(np.diff(binned, axis=1)).mean()  # forward motion smears the texture along the rows

    assert sharpness(15) > 1.4 * sharpness(110)


def test_event_count_grows_with_speed_and_texture(tmp_path_factory):
    def count(**kwargs):
        return len(record(tmp_path_factory, "day", 1.0, scenes=["rural"], **kwargs)[0])

    slow, fast = count(speed_kmh=20), count(speed_kmh=80)
    assert fast > 1.5 * slow
    assert count(speed_kmh=50, texture=2.0) > 1.3 * count(speed_kmh=50, texture=0.3)


def test_same_seed_same_bytes_other_seed_differs(tmp_path):
    a = generate_recording(tmp_path / "a.hdf5", "night", 0.5, 7)
    b = generate_recording(tmp_path / "b.hdf5", "night", 0.5, 7)
    c = generate_recording(tmp_path / "c.hdf5", "night", 0.5, 8)
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()


def test_folder_path_gets_recording_name(tmp_path):
    path = generate_recording(tmp_path, "day", 0.3, 12)
    assert path == tmp_path / "rec1490012000.hdf5" and path.is_file()
    assert not list(tmp_path.glob(".*tmp*"))


@pytest.mark.parametrize(
    "condition, seconds, message",
    [
        ("fog", 1.0, "unknown condition 'fog'"),
        ("day", -1.0, "seconds must be a positive"),
        ("day", 0, "seconds must be a positive"),
        ({"base": "day", "light": {"sunshine": 1.0}}, 1.0, "sunshine"),
        ({"base": "day", "scene": {"scenes": ["moon"]}}, 1.0, "unknown scene type 'moon'"),
        ({"scene": {"texture": 1.0}}, 1.0, r"condition mapping: .*missing"),
        (3, 1.0, "condition must be a name"),
        ({"base": "day", "scene": {"scenes": []}}, 1.0, "no scene type given"),
    ],
)
def test_bad_config_is_a_clear_error(tmp_path, condition, seconds, message):
    with pytest.raises(ValueError, match=message):
        generate_recording(tmp_path / "x.hdf5", condition, seconds, 0)
    assert not list(tmp_path.iterdir())


def test_condition_mapping_extends_a_named_condition():
    cond = load_condition({"base": "night", "scene": {"texture": 2.5}})
    assert cond.scene.texture == 2.5 and cond.light.ambient == load_condition("night").light.ambient


def test_conditions_inherit_from_day_through_the_hydra_defaults_list():
    day, night = load_condition("day"), load_condition("night")
    assert night.aps == day.aps and night.scene == day.scene  # night.yaml sets neither
    assert night.light.ambient < day.light.ambient and night.dvs.shot_noise_hz > day.dvs.shot_noise_hz
    assert night.dvs.threshold == day.dvs.threshold  # a parameter night.yaml leaves alone
    assert condition_names() == ["day", "day_sun", "evening", "night"]


def test_condition_lookup_leaves_a_running_hydra_alone(tmp_path):
    (tmp_path / "app.yaml").write_text("value: 1\n")
    with initialize_config_dir(config_dir=str(tmp_path), version_base="1.3"):
        assert load_condition("evening").light.lamp_spacing > 0
        assert compose("app").value == 1


@pytest.fixture(scope="module")
def long_drive():
    rng = np.random.default_rng(3)
    road = make_road(3000, ["urban"], rng)
    return road, drive(road, 120.0, rng)


def test_steering_follows_road_curvature(long_drive):
    road, traj = long_drive
    params = DriverParams()
    ahead = road.k[road.index(traj.station + 0.5 * params.lookahead_s * traj.v)]
    steer = traj.steering_wheel_deg
    expected = np.degrees(np.arctan(params.wheelbase * ahead)) * params.steering_ratio
    assert np.corrcoef(steer, expected)[0, 1] > 0.9
    assert steer[ahead > 1 / 400].mean() > 5 and steer[ahead < -1 / 400].mean() < -5  # left +, right -
    straight = np.abs(road.k[road.index(traj.station - 20 + np.arange(0, 60, 5)[:, None])]).max(0) < 1e-6
    assert straight.any() and np.abs(steer[straight]).max() < 5


def test_rural_steering_varies_all_the_time():
    """Rural roads bend continuously (radii 50-400 m): the steering is off centre most of the time, not only at
    a few junctions."""
    rng = np.random.default_rng(4)
    road = make_road(2500, ["rural"], rng)
    steer = drive(road, 100.0, rng).steering_wheel_deg
    assert (np.abs(steer) > 5).mean() > 0.5
    assert steer.std() > 10
    per_10s = np.abs(steer[:10000]).reshape(10, 1000).max(1)
    assert (per_10s > 5).all()  # every 10 s of the drive has a bend


def test_highway_changes_lanes():
    rng = np.random.default_rng(6)
    road = make_road(5000, ["highway"], rng)
    traj = drive(road, 120.0, rng)
    i = road.index(traj.station)
    left_of_centre = (traj.y - road.y[i]) * np.cos(road.theta[i]) - (traj.x - road.x[i]) * np.sin(road.theta[i])
    assert left_of_centre.min() < -1.2 and left_of_centre.max() > 1.2  # both lanes driven
    assert np.abs(np.diff(np.sign(left_of_centre))).sum() >= 2  # the dashed centre line crossed


def test_urban_drive_stops_fully():
    rng = np.random.default_rng(5)
    road = make_road(1500, ["urban"], rng)
    traj = drive(road, 90.0, rng)
    assert len(road.stops) > 0
    first = road.stops[0]
    assert traj.station.max() > first + 20  # drove on after the stop
    near = np.abs(traj.station - first) < 3
    assert traj.v[near].min() * 3.6 < 1.0
    standing = traj.v * 3.6 < 20
    assert standing.mean() > 0.03 and (traj.v * 3.6 > 30).mean() > 0.3


def test_body_pitch_has_the_configured_spread_and_none_standing_still():
    t = np.arange(0, 400, 0.01)
    v = np.where(t < 200, 50 / 3.6, 0.0)
    pitch = body_pitch(t, v, np.random.default_rng(0), std_deg=0.25, hz=1.5)
    moving, standing = pitch[2_000:20_000], pitch[25_000:]
    assert moving.std() == pytest.approx(0.25, rel=0.15)
    assert np.abs(standing).max() < 0.01  # decayed after the stop, nothing drives it
    spectrum = np.abs(np.fft.rfft(moving - moving.mean()))
    freq = np.fft.rfftfreq(len(moving), 0.01)
    assert 1.0 < freq[np.argmax(spectrum)] < 2.0  # the body's pitch mode
    assert not body_pitch(t, v, np.random.default_rng(0), std_deg=0.0, hz=1.5).any()


def test_pitch_shifts_the_image_by_whole_and_fractional_rows():
    image = np.arange(HEIGHT, dtype=np.float32)[:, None].repeat(4, axis=1)
    np.testing.assert_array_equal(shift_rows(image, 0.0), image)
    down = shift_rows(image, 2.0)
    np.testing.assert_array_equal(down[2:], image[:-2])
    np.testing.assert_array_equal(down[:2], image[:1].repeat(2, axis=0))  # the edge row repeats
    np.testing.assert_allclose(shift_rows(image, -0.25)[10], image[10] + 0.25)


def test_pitching_camera_makes_events_on_the_lane_markings(tmp_path_factory):
    """On flat asphalt (no texture) only the markings and borders can make road events; pitching makes them."""
    drive_on = {"speed_kmh": 60, "scenes": ["highway"], "texture": 0.0}
    shaken, _, _, _ = record(tmp_path_factory, "day", 1.5, seed=2, **drive_on)
    still, _, _, _ = record(tmp_path_factory, {"base": "day", "scene": {"pitch_std_deg": 0.0}}, 1.5, seed=2, **drive_on)

    def on_the_road(events):  # the lower middle of the image, where only the road and its markings are
        return ((events["y"] >= 180) & (events["x"] >= 80) & (events["x"] < 266)).sum()

    assert on_the_road(shaken) > 2 * on_the_road(still)


def test_exposure_window_average_is_exact_for_linear_irradiance():
    times = np.array([0.0, 4.0, 9.0, 13.0])
    values = 2.0 + 0.5 * times
    w = window_weights(times, 3.0, 10.0)
    assert w.sum() == pytest.approx(1.0)
    assert w @ values == pytest.approx(2.0 + 0.5 * 6.5)


def test_dvs_crossings_are_interpolated_and_respect_refractory():
    params = load_condition("day").dvs
    params.threshold_sigma, params.shot_noise_hz, params.leak_hz = 0.0, 0.0, 0.0
    params.cutoff_hz = 1e6  # no low-pass: log intensity follows the ramp
    start = np.full((HEIGHT, WIDTH), 0.5, np.float32)
    dvs = DvsSensor(params, np.random.default_rng(0), start, 0.0)
    base0 = dvs.base.copy()
    ramp = np.float32(np.exp(1.0))  # log rises by 1.0 over the step
    ev = dvs.step(start * ramp, 10_000.0)
    assert np.all(ev["p"] == 1)
    pix = ev["y"].astype(np.int64) * WIDTH + ev["x"]
    # the first crossing of each pixel happens where the linear ramp meets base + threshold
    first = np.unique(pix, return_index=True)[1]
    lp0 = log_response(start.ravel(), params.knee)
    expected = (base0[pix[first]] + params.threshold - lp0[pix[first]]) / 1.0 * 10_000.0
    np.testing.assert_allclose(ev["t"][first], expected, atol=1.0)
    order = np.lexsort((ev["t"], pix))
    same = np.diff(pix[order]) == 0
    assert np.all(np.diff(ev["t"][order])[same] >= params.refractory_us - 1)
    falling = dvs.step(start, 20_000.0)
    assert len(falling) > 0 and np.all(falling["p"] == 0)
