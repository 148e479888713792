"""The DDD20 protocol of Hu et al. (ITSC 2020): the per-recording fraction split, the frame cuts, the label of the
same bin, the speed filter, their 30-recording manifest and its rotation, through ``preparation=ddd20`` and
``dataset=ddd20``; and the paper's split left as it was."""

from __future__ import annotations

import os
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import h5py
import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from omegaconf import OmegaConf
from prepare_helpers import compose_cfg, prepare_config, write_drive

from evsteer.data.ddd17 import Recording
from evsteer.data.manifest import CUT_COLUMNS, ManifestEntry, ManifestError, read_manifest, write_manifest
from evsteer.data.settings import PreparationError, recording_spec
from evsteer.data.split import TEST_PART, TRAIN_PART, VAL_PART, fraction_parts, near_other_sequence
from evsteer.paths import CONF_DIR
from evsteer.tables.spec import compose_job
from evsteer.training.tracking import config_hash

S, MS = 1_000_000, 1000
WINDOW_US = 50 * MS
PAPER_CACHE_KEY = "bb7626ea80933a6c"  # RecordingSpec.key of preparation=paper, events at 50 ms


def reference_parts(starts: np.ndarray, first: int, stop: int, train: float, val: float) -> list[int]:
    """The part of each window start, one window at a time, in exact fractions of the span."""
    parts = []
    for t in starts.tolist():
        position = Fraction(max(t - first, 0), stop - first)  # the share of the span before the window starts
        if position >= Fraction(train):
            parts.append(TEST_PART)
        elif position >= Fraction(train) * (1 - Fraction(val)):
            parts.append(VAL_PART)
        else:
            parts.append(TRAIN_PART)
    return parts


def boundaries(first: int, stop: int, train: float, val: float) -> list[float]:
    test_from = first + train * (stop - first)
    return [test_from - val * (test_from - first), test_from]


def reference_near(starts: np.ndarray, ends: np.ndarray, cuts: list[float], guard_us: int) -> list[bool]:
    """A window is within a guard > 0 when a boundary lies in (start - guard, end - 1 + guard]: some time within the
    guard before its start, or after its end, is in another part."""
    pairs = zip(starts.tolist(), ends.tolist())
    return [guard_us > 0 and any(s - guard_us < b <= e - 1 + guard_us for b in cuts) for s, e in pairs]


# ---------------------------------------------------------------- the split on windows
def test_the_first_70_percent_of_the_span_trains_its_end_validates_and_the_rest_tests():
    first, stop = 2 * S + 123_457, 63 * S + 358_024  # boundaries that fall inside windows, not on their edges
    starts = np.arange(7, 66 * S, WINDOW_US)
    parts = fraction_parts(starts, first, stop, 0.7, 0.1)
    assert parts.tolist() == reference_parts(starts, first, stop, 0.7, 0.1)
    inside = (starts >= first) & (starts + WINDOW_US <= stop)
    n = int(inside.sum())
    n_train, n_val, n_test = (int(np.sum(parts[inside] == p)) for p in (TRAIN_PART, VAL_PART, TEST_PART))
    assert abs(n_train + n_val - 0.7 * n) <= 1 and abs(n_val - 0.07 * n) <= 1 and n_train + n_val + n_test == n
    assert np.all(np.diff(parts[inside] % 2) >= 0)  # by time: the training portion, then the test portion
    assert fraction_parts(starts, first, stop, 0.7, 0.0).tolist() == reference_parts(starts, first, stop, 0.7, 0)
    with pytest.raises(ValueError, match="train fraction"):
        fraction_parts(starts, first, stop, 1.0, 0.1)


def test_the_guard_drops_the_windows_near_each_boundary_of_the_parts():
    first, stop = 1 * S + 3, 31 * S + 77_001
    starts = np.arange(0, 33 * S, WINDOW_US)
    ends = starts + WINDOW_US

    def part(t):
        return fraction_parts(t, first, stop, 0.7, 0.2)

    near = near_other_sequence(starts, ends, part, 400 * MS)
    assert near.tolist() == reference_near(starts, ends, boundaries(first, stop, 0.7, 0.2), 400 * MS)
    assert 2 * 15 <= near.sum() <= 2 * 17  # 8 windows each side of 2 boundaries, give or take the one split
    assert not near_other_sequence(starts, ends, part, 0).any()


# ---------------------------------------------------------------- through preparation=ddd20
@pytest.fixture(scope="module")
def drives(tmp_path_factory) -> Path:
    """Two 9 s drives: steering 10 deg/s (linear, so interpolation is exact), 50 km/h, 10 km/h after 5 s."""
    root = tmp_path_factory.mktemp("drives")
    for i in range(2):
        write_drive(root / f"rec{i}.hdf5", seed=i, slow_from_s=5.0)
    return root


def ddd20(manifest: Path, cache: Path, *overrides: str):
    return prepare_config(
        compose_cfg(manifest, cache, "preparation=ddd20", "preparation.split.val_fraction=0.2", *overrides)
    )


def windows(data, name: str) -> set[tuple[int, int]]:
    split = data.split(name)
    return set(zip(split.recording.tolist(), split.window.tolist()))


def expected_windows(data, cuts: list[tuple[float, float]], guard_us: int = 0) -> dict[str, set]:
    """The windows of each split, from the cache's window grid and the recording's speed, computed apart."""
    out = {"train": set(), "val": set(), "test": set()}
    for r, (cache, recording) in enumerate(zip(data.info["cache_files"], data.info["recordings"])):
        with h5py.File(cache) as f:
            starts, ends = f["t_start_us"][:], f["t_end_us"][:]
        with Recording(recording) as rec:
            speed = np.interp(ends, *rec.signal("vehicle_speed"))
        first, stop = int(starts[0] + cuts[r][0] * S), int(ends[-1] - cuts[r][1] * S)
        parts = reference_parts(starts, first, stop, 0.7, 0.2)
        near = reference_near(starts, ends, boundaries(first, stop, 0.7, 0.2), guard_us)
        for k, (s, e, p, n) in enumerate(zip(starts, ends, parts, near)):
            if s < first or e > stop or n:
                continue
            if p == TEST_PART:
                out["test"].add((r, k))
            elif p == VAL_PART:
                out["val"].add((r, k))
            elif speed[k] >= 15:  # theirs: speed > 15 km/h for training; the test keeps every speed
                out["train"].add((r, k))
    return out


@pytest.mark.parametrize("guard_s", [0, 0.4])
def test_ddd20_splits_each_recording_after_its_cuts_and_filters_training_by_speed(drives, tmp_path, guard_s):
    cuts = [(1.0, 0.5), (None, None)]
    manifest = write_manifest(
        tmp_path / "manifest.csv",
        [ManifestEntry(drives / f"rec{i}.hdf5", "day", cut_start_s=a, cut_end_s=b) for i, (a, b) in enumerate(cuts)],
    )
    # the small-angle share is random (tests/test_prepare_protocol.py): rec1's first 0.5 s steer under 5 degrees
    data = ddd20(
        manifest,
        tmp_path / "cache",
        f"preparation.split.guard_s={guard_s}",
        "preparation.filters.train.small_angle_keep=1",
    )
    assert data.info["cuts_s"] == [(1.0, 0.5), (0.0, 0.0)]
    expected = expected_windows(data, [(1.0, 0.5), (0.0, 0.0)], int(guard_s * S))
    for name in ("train", "val", "test"):
        assert windows(data, name) == expected[name], name
    assert min(data.split("test").speed_kmh) == 10.0 and min(data.split("train").speed_kmh) >= 15


def test_ddd20_labels_are_the_steering_at_the_window_end(drives, tmp_path):
    manifest = write_manifest(tmp_path / "manifest.csv", [ManifestEntry(drives / "rec0.hdf5", "day")])
    data = ddd20(manifest, tmp_path / "cache")
    assert data.info["spec"]["label_offset_us"] == 0 and data.info["spec"]["output_size"] == (128, 172)
    with Recording(drives / "rec0.hdf5") as rec:
        t, v = rec.signal("steering_wheel_angle")
    for name in ("train", "val", "test"):
        split = data.split(name)
        assert len(split) > 5
        np.testing.assert_allclose(split.labels_deg, np.interp(split.t_us, t, v), atol=1e-4)


def test_cuts_that_leave_no_window_are_refused(drives, tmp_path):
    manifest = write_manifest(
        tmp_path / "manifest.csv", [ManifestEntry(drives / "rec0.hdf5", "day", cut_start_s=5, cut_end_s=4.5)]
    )
    with pytest.raises(PreparationError, match=r"rec0.hdf5: cutting 5 s at the start and 4.5 s at the end leaves no"):
        ddd20(manifest, tmp_path / "cache")


def test_a_rotated_recording_prepared_the_ddd20_way_gives_rotated_inputs_and_the_same_steering(drives, tmp_path):
    rec = drives / "rec1.hdf5"
    plain, turned = (
        ddd20(write_manifest(tmp_path / f"{flag}.csv", [ManifestEntry(rec, "day", rotate180=flag)]), tmp_path / "c")
        for flag in (False, True)
    )
    assert turned.info["rotate180"] == [True] and turned.info["cache_files"] != plain.info["cache_files"]
    x, y = (d.split("test").inputs(np.arange(len(d.split("test")))) for d in (plain, turned))
    assert x.shape[1:] == (2, 128, 172) and x.shape[0] > 10 and not np.allclose(x, x[..., ::-1, ::-1])
    np.testing.assert_allclose(y, x[..., ::-1, ::-1], atol=1e-6)
    np.testing.assert_array_equal(turned.split("test").labels_deg, plain.split("test").labels_deg)


# ---------------------------------------------------------------- the manifest of their 30 recordings
def ddd20_dataset(root: Path):
    with initialize_config_dir(str(CONF_DIR), version_base="1.3"):
        cfg = compose("prepare", overrides=["dataset=ddd20", f"dataset.root={root}", f"paths.root_dir={root}"])
    return instantiate(cfg.dataset)


def test_the_ddd20_manifest_lists_their_30_recordings_turned_with_their_cuts(tmp_path):
    entries = ddd20_dataset(tmp_path).entries()
    assert len(entries) == 30 and len({e.file.name for e in entries}) == 30
    assert [e.subset for e in entries] == ["night"] * 15 + ["day"] * 15  # their night = recordings 1-15
    assert all(e.rotate180 for e in entries)  # their code turns every frame by 180 degrees
    assert all(1498 <= int(e.file.name[3:7]) <= 1502 for e in entries)  # the summer-2017 recordings
    # their frame cuts (100 ms frames, doubled for 50 ms bins) in seconds: the first, rec1501651162 and the last
    cuts = {e.file.name: e.cuts_s for e in entries}
    assert cuts["rec1499656391.hdf5"] == (200.0, 400.0) and cuts["rec1501651162.hdf5"] == (85.0, 450.0)
    assert cuts["rec1501953155.hdf5"] == (50.0, 150.0)
    assert all(e.file.parent == tmp_path for e in entries)  # found under dataset.root


def test_the_ddd20_recordings_are_found_in_subfolders_and_missing_ones_named(drives, tmp_path):
    (tmp_path / "jul09").mkdir()
    (tmp_path / "jul09" / "rec1499656391.hdf5").symlink_to(drives / "rec0.hdf5")
    entries = ddd20_dataset(tmp_path).entries()
    assert entries[0].file == tmp_path / "jul09" / "rec1499656391.hdf5" and entries[1].file == tmp_path / (
        "rec1499657850.hdf5"
    )
    with initialize_config_dir(str(CONF_DIR), version_base="1.3"):
        cfg = compose(
            "prepare",
            overrides=[
                "dataset=ddd20",
                f"dataset.root={tmp_path}",
                "subset=night",
                "preparation=ddd20",
                f"preparation.cache_dir={tmp_path}/cache",
            ],
        )
    with pytest.raises(
        ManifestError, match=r"14 of the 15 recordings chosen are not in .* \(first: rec1499657850\.hdf5\)"
    ):
        prepare_config(cfg)
    cfg.dataset.root = str(tmp_path / "absent")
    with pytest.raises(ManifestError, match=r"absent, a folder that does not exist .*point dataset.root at"):
        prepare_config(cfg)
    (tmp_path / "aug01").mkdir()
    (tmp_path / "aug01" / "rec1499656391.hdf5").symlink_to(drives / "rec1.hdf5")
    with pytest.raises(ManifestError, match="rec1499656391.hdf5 is there 2 times"):
        ddd20_dataset(tmp_path).entries()


def test_cut_columns_are_read_written_only_when_set_and_checked(tmp_path):
    path = tmp_path / "manifest.csv"
    path.write_text("file,subset,cut_start_s,cut_end_s\na.hdf5,day,1.5,\nb.hdf5,night,,20\n")
    assert [e.cuts_s for e in read_manifest(path)] == [(1.5, 0.0), (0.0, 20.0)]
    again = write_manifest(tmp_path / "again.csv", read_manifest(path))
    assert again.read_text().splitlines()[0].endswith(",".join(CUT_COLUMNS))
    assert [(e.cut_start_s, e.cut_end_s) for e in read_manifest(again)] == [(1.5, None), (None, 20.0)]
    plain = write_manifest(tmp_path / "plain.csv", [ManifestEntry(tmp_path / "a.hdf5", "day")])
    assert "cut" not in plain.read_text()
    path.write_text("file,subset,cut_start_s\na.hdf5,day,-1\n")
    with pytest.raises(ManifestError, match=rf"{path}:2: cut_start_s '-1' is not a number of seconds >= 0"):
        read_manifest(path)


# ---------------------------------------------------------------- the paper's split, and a training run
SMOKE_HASH = "d27bba84809ab1ce"  # preset=smoke before the fraction split existed (tests/test_ddp.py pins more)


def test_the_paper_split_keeps_its_config_hash_and_ddd20_has_its_own():
    assert config_hash(compose_job(["preset=smoke", "paths.root_dir=/tmp/h"])) == SMOKE_HASH
    assert config_hash(compose_job(["preset=smoke", "preparation=ddd20", "paths.root_dir=/tmp/h"])) != SMOKE_HASH


def test_the_paper_split_keeps_its_samples(drives, tmp_path):
    manifest = write_manifest(tmp_path / "manifest.csv", [ManifestEntry(drives / "rec0.hdf5", "day")])
    data = prepare_config(compose_cfg(manifest, tmp_path / "cache"))
    assert data.info["protocol"]["split_mode"] == "alternating"
    with h5py.File(data.info["cache_files"][0]) as f:
        t0 = int(f["t_start_us"][0])
    # 4 s train / 2 s test from the recording's start: 9 s give train [0, 4) and [6, 9) s, test [4, 6) s
    test_start = data.split("test").t_us - WINDOW_US - t0
    assert test_start.min() == 4 * S and test_start.max() == 6 * S - WINDOW_US and len(test_start) == 40
    train_start = np.r_[data.split("train").t_us, data.split("val").t_us] - WINDOW_US - t0
    assert not np.any((train_start >= 4 * S) & (train_start < 6 * S))


def test_the_paper_cache_key_is_unchanged(tmp_path):
    """Computed at 99566b0, before the fraction split and the cuts: caches prepared then are found again."""
    recording = tmp_path / "rec.hdf5"
    recording.write_bytes(b"0" * 1000)
    os.utime(recording, ns=(1_700_000_000_000_000_000,) * 2)
    with initialize_config_dir(str(CONF_DIR), version_base="1.3"):
        cfg = compose("prepare", overrides=["preparation=paper"])
    spec = recording_spec(OmegaConf.to_container(cfg.preparation, resolve=True), instantiate(cfg.modality))
    assert spec.key(recording) == PAPER_CACHE_KEY


def test_the_smoke_preset_prepares_the_ddd20_protocol(tmp_path):
    """The fast twin of the training run below: the smoke recordings are seconds long."""
    cfg = compose_job(["preset=smoke", "preparation=ddd20", f"paths.root_dir={tmp_path}"])
    data = prepare_config(cfg)
    assert data.info["protocol"]["split_mode"] == "fraction" and min(data.info["n_samples"].values()) > 5
    assert max(data.split("train").t_us) < min(data.split("test").t_us)
    assert max(data.split("val").t_us) < min(data.split("test").t_us)


@pytest.mark.slow
def test_a_smoke_training_run_of_the_ddd20_protocol_finishes(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "evsteer.training.train", "preset=smoke", "preparation=ddd20", "model=pilotnet",
         f"paths.root_dir={tmp_path}"],
        capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    assert "test/rmse_deg" in out.stdout + out.stderr
