"""Recordings made with the camera upside down: read turned by 180 degrees, prepared turned, and cached apart."""

from __future__ import annotations

import numpy as np
import pytest
from prepare_helpers import compose_cfg, prepare_config, run_out

from evsteer.data.ddd17 import ClockModel, Recording, write_recording
from evsteer.data.ddd17.caer import HEIGHT, WIDTH
from evsteer.data.manifest import COLUMNS, ManifestDataset, ManifestEntry, ManifestError, read_manifest, write_manifest

CLOCK = ClockModel(drift_ppm=0.0)


def random_frames(times: np.ndarray, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 65_535, (len(times), HEIGHT, WIDTH)).astype(np.uint16)


def test_a_rotated_read_gives_the_rotated_events_and_frames(tmp_path, make_events):
    ev = make_events(20_000, 1_000_000, 1.0)
    ev["x"][7::500] = 400  # off the sensor: skipped before the rotation, never turned onto it
    frame_t = np.arange(1_050_000, 2_000_000, 50_000)
    path = write_recording(tmp_path / "rec.hdf5", ev, frames=random_frames(frame_t, 0), frame_times=frame_t)
    with Recording(path) as plain, Recording(path, rotate180=True) as turned:
        a, b = plain.events(), turned.events()
        np.testing.assert_array_equal(b["t"], a["t"])
        np.testing.assert_array_equal(b["p"], a["p"])
        np.testing.assert_array_equal(b["x"], WIDTH - 1 - a["x"].astype(int))
        np.testing.assert_array_equal(b["y"], HEIGHT - 1 - a["y"].astype(int))
        assert turned.diagnostics.out_of_bounds_events == plain.diagnostics.out_of_bounds_events > 0
        t0, t1 = int(a["t"][1000]), int(a["t"][5000])
        np.testing.assert_array_equal(turned.events(t0, t1)["x"], WIDTH - 1 - plain.events(t0, t1)["x"].astype(int))
        (fa, ia), (fb, ib) = plain.frames(), turned.frames()
        np.testing.assert_array_equal(fb, fa)
        np.testing.assert_array_equal(ib, ia[:, ::-1, ::-1])
        np.testing.assert_array_equal(turned.frames(t0, t1)[1], plain.frames(t0, t1)[1][:, ::-1, ::-1])
        scanned = np.concatenate([y for _, _, y, _, _ in turned.scan()])
        np.testing.assert_array_equal(np.sort(scanned), np.sort(HEIGHT - 1 - a["y"].astype(int)))


# ---------------------------------------------------------------- the manifest column and the dataset option
def test_the_manifest_column_overrides_the_dataset_option(tmp_path):
    path = tmp_path / "manifest.csv"
    path.write_text("file,subset,rotate180\na.hdf5,day,1\nb.hdf5,day,false\nc.hdf5,night,\nd.hdf5,day, TRUE \n")
    assert [e.rotate180 for e in read_manifest(path)] == [True, False, None, True]
    assert [e.rotate180 for e in ManifestDataset("d", path).entries()] == [True, False, False, True]
    assert [e.rotate180 for e in ManifestDataset("d", path, rotate180=True).entries()] == [True, False, True, True]
    with pytest.raises(ValueError, match="dataset.rotate180 must be true or false"):
        ManifestDataset("d", path, rotate180="yes")


def test_a_bad_rotation_value_names_the_file_and_line(tmp_path):
    path = tmp_path / "manifest.csv"
    path.write_text("file,subset,rotate180\na.hdf5,day,0\nb.hdf5,day,yes\n")
    with pytest.raises(ManifestError, match=rf"{path}:3: rotate180 'yes' is not one of 0, 1, false, true"):
        read_manifest(path)


def test_the_rotation_column_is_written_only_when_set(tmp_path):
    plain = write_manifest(tmp_path / "plain.csv", [ManifestEntry(tmp_path / "a.hdf5", "day")])
    assert plain.read_text().splitlines()[0] == ",".join(COLUMNS)
    entries = [ManifestEntry(tmp_path / "a.hdf5", "day", rotate180=True), ManifestEntry(tmp_path / "b.hdf5", "day")]
    turned = write_manifest(tmp_path / "turned.csv", entries)
    assert [e.rotate180 for e in read_manifest(turned)] == [True, None]


# ---------------------------------------------------------------- preparation
def write_drive(path, seconds: float = 9.0) -> None:
    """Random events and frames (nothing symmetric to hide a missed rotation), steering and speed at 100 Hz
    logged from 0.5 s before the events to 0.5 s after them and then run out to whole blocks."""
    rng = np.random.default_rng(0)
    t0, t1 = 1_000_000, 1_000_000 + int(seconds * 1e6)
    ev = np.empty(int(seconds * 10_000), [("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "u1")])
    ev["t"] = np.sort(rng.integers(t0, t1, len(ev)))
    ev["x"], ev["y"], ev["p"] = (
        rng.integers(0, WIDTH, len(ev)),
        rng.integers(0, HEIGHT, len(ev)),
        rng.integers(0, 2, len(ev)),
    )
    frame_t = np.arange(t0 + 50_000, t1, 50_000)
    host = CLOCK.to_host(np.arange(t0 - 500_000, t1 + 500_000, 10_000))
    signals = {
        "steering_wheel_angle": run_out(host, 30 * np.sin((host - host[0]) / 1e6)),
        "vehicle_speed": run_out(host, np.full(len(host), 50.0)),
    }
    write_recording(path, ev, frames=random_frames(frame_t, 1), frame_times=frame_t, clock=CLOCK, signals=signals)


@pytest.mark.parametrize("modality", ["events", "grayscale"])
def test_preparation_turns_a_flagged_recording_and_caches_it_apart(tmp_path, modality):
    write_drive(tmp_path / "rec.hdf5")
    plain_manifest = write_manifest(tmp_path / "plain.csv", [ManifestEntry(tmp_path / "rec.hdf5", "day")])
    turned_manifest = write_manifest(
        tmp_path / "turned.csv", [ManifestEntry(tmp_path / "rec.hdf5", "day", rotate180=True)]
    )
    cache = tmp_path / "cache"
    plain = prepare_config(compose_cfg(plain_manifest, cache, f"modality={modality}"))
    turned = prepare_config(compose_cfg(turned_manifest, cache, f"modality={modality}"))
    assert plain.info["rotate180"] == [False] and turned.info["rotate180"] == [True]
    x, y = (d.split("test").inputs(np.arange(len(d.split("test")))) for d in (plain, turned))
    assert x.shape[0] > 10 and not np.array_equal(x, x[..., ::-1, ::-1])  # so that the check below means something
    np.testing.assert_array_equal(y, x[..., ::-1, ::-1])
    np.testing.assert_array_equal(turned.split("test").labels_deg, plain.split("test").labels_deg)
    assert turned.info["cache_files"] != plain.info["cache_files"] and len(list(cache.glob("*.h5"))) == 2
    # the dataset-level option turns every recording whose column is empty: the same cache as the flagged entry
    again = prepare_config(compose_cfg(plain_manifest, cache, f"modality={modality}", "dataset.rotate180=true"))
    assert not again.info["prepared_now"] and again.info["cache_files"] == turned.info["cache_files"]
