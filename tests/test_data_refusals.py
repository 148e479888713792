"""Data that would train to a run that looks finished but means nothing is refused before training, with the file
named: a recording without events, NaN or constant labels, an empty split. NaN steering samples in a recording
leave their windows out, counted in a warning."""

from __future__ import annotations

import logging
import re
from pathlib import Path

import h5py
import numpy as np
import pytest
from prepare_helpers import compose_cfg, prepare_config, write_drive

from evsteer.common import LOCKS_DIR
from evsteer.data.cache import INTEGRITY_ATTR, index_digest
from evsteer.data.ddd17 import RecordingError
from evsteer.data.manifest import ManifestEntry, write_manifest
from evsteer.data.prepare import PreparationError
from evsteer.tables.spec import compose_job as compose_train
from evsteer.training.datamodule import SteeringDataModule
from evsteer.training.train import train

STEERING = "steering_wheel_angle"


def drives(root: Path, *rates_hz: float) -> tuple[Path, list[Path]]:
    """A manifest of 7 s recordings with the given event rates, and their files."""
    root.mkdir(parents=True, exist_ok=True)
    files = [write_drive(root / f"rec{i}.hdf5", seconds=7.0, rate_hz=r, seed=i) for i, r in enumerate(rates_hz)]
    return write_manifest(root / "manifest.csv", [ManifestEntry(f, "day") for f in files]), files


def set_steering(recording: Path, rows: slice, value: float) -> None:
    """Overwrite logged steering samples in the raw recording, as a faulty logger would have written them."""
    with h5py.File(recording, "r+") as f:
        data = f[STEERING]["data"]
        values = data[:, 1]
        values[rows] = value
        data[:, 1] = values


def test_recording_without_events_is_refused_and_named(tmp_path):
    manifest, (good, silent) = drives(tmp_path / "drives", 5_000, 0)
    cache_dir = tmp_path / "cache"
    with pytest.raises(RecordingError, match=re.escape(str(silent)) + ".*no polarity events"):
        prepare_config(compose_cfg(manifest, cache_dir))
    assert not any(silent.stem in p.name for p in cache_dir.iterdir() if p.name != LOCKS_DIR)  # no cache, no temporary


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_nonfinite_steering_samples_leave_their_windows_out_counted(tmp_path, bad, caplog):
    manifest, (recording,) = drives(tmp_path / "drives", 5_000)
    clean = prepare_config(compose_cfg(manifest, tmp_path / "cache"))
    set_steering(recording, slice(20, 23), bad)
    with caplog.at_level(logging.WARNING, logger="evsteer.data.cache"):
        data = prepare_config(compose_cfg(manifest, tmp_path / "cache"))
    (warning,) = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    dropped = int(re.search(r": (\d+) of \d+ windows left out", warning).group(1))
    assert str(recording) in warning and f"3 in '{STEERING}'" in warning and dropped > 0
    with h5py.File(data.info["cache_files"][0]) as f:
        assert int(f.attrs["nonfinite_label_windows"]) == dropped
        assert np.isfinite(f["steering_deg"][:][f["label_valid"][:]]).all()
    assert all(np.isfinite(s.labels_deg).all() for s in data.splits.values())
    lost = sum(clean.info["n_samples"].values()) - sum(data.info["n_samples"].values())
    assert 0 < lost <= dropped


def test_recording_with_only_nan_steering_is_refused_and_named(tmp_path):
    manifest, (recording,) = drives(tmp_path / "drives", 5_000)
    set_steering(recording, slice(None), np.nan)
    with pytest.raises(RecordingError, match=re.escape(str(recording)) + ".*NaN or infinite"):
        prepare_config(compose_cfg(manifest, tmp_path / "cache"))


def test_constant_steering_is_refused_and_named(tmp_path):
    manifest, (recording,) = drives(tmp_path / "drives", 5_000)
    set_steering(recording, slice(None), 5.0)
    with pytest.raises(PreparationError, match=f"from {re.escape(str(recording))}.*all \\d+ train labels are 5 deg"):
        prepare_config(compose_cfg(manifest, tmp_path / "cache"))


def test_nan_labels_in_a_sealed_cache_are_refused_and_named(tmp_path):
    """A cache whose seal vouches for NaN labels (a faulty writer) is still refused, by name."""
    manifest, _ = drives(tmp_path / "drives", 5_000)
    data = prepare_config(compose_cfg(manifest, tmp_path / "cache"))
    cache = data.info["cache_files"][0]
    with h5py.File(cache, "r+") as f:
        f["steering_deg"][:] = np.nan
        f.attrs[INTEGRITY_ATTR] = index_digest(f)
    with pytest.raises(PreparationError, match=re.escape(cache) + ".* labels are NaN or infinite"):
        prepare_config(compose_cfg(manifest, tmp_path / "cache"))


def test_empty_split_is_refused_before_training(tmp_path):
    manifest, _ = drives(tmp_path / "drives", 5_000)
    data = prepare_config(compose_cfg(manifest, tmp_path / "cache", "preparation.split.val_fraction=0"))
    assert len(data.split("val")) == 0
    with pytest.raises(PreparationError, match="the val split has no samples"):
        SteeringDataModule(data)


def test_training_on_a_recording_without_events_stops_before_a_run(tmp_path):
    """Through the manifest to evsteer-train's ``train``: the refusal comes before MLflow records any run."""
    manifest, (_, silent) = drives(tmp_path / "drives", 5_000, 0)
    root = tmp_path / "work"
    dataset = ["dataset=manifest", f"dataset.manifest={manifest}", "subset=day"]
    cfg = compose_train(["preset=smoke", *dataset, f"paths.root_dir={root}", f"paths.output_dir={root}/run"])
    with pytest.raises(RecordingError, match=re.escape(str(silent))):
        train(cfg)
    assert not (root / "mlflow.db").exists() and not (root / "mlruns").exists()
