"""Synthetic datasets: manifest, config-hash reuse / regeneration, interrupted runs, parallel jobs, previews, CLI."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from PIL import Image

import evsteer.data.synthetic.config as synth_config
import evsteer.data.synthetic.dataset as synth_dataset
import evsteer.data.synthetic.recording as synth_recording
from evsteer.data.manifest import SUBSETS, read_manifest
from evsteer.data.synthetic import ensure_dataset, generate_recording
from evsteer.data.synthetic.dataset import is_complete, plan
from evsteer.data.synthetic.preview import write_preview
from evsteer.paths import CONF_DIR, PROJECT_ROOT

TINY = """name: tiny
seed: 4
seconds: {seconds}
recordings_per_subset: 1
conditions: [day, night]
"""


@pytest.fixture
def tiny(tmp_path, monkeypatch):
    """A two-recording preset of half-second recordings, in a preset folder of its own."""
    folder = tmp_path / "presets"
    folder.mkdir()
    (folder / "tiny.yaml").write_text(TINY.format(seconds=0.5))
    monkeypatch.setattr(synth_config, "PRESET_DIR", folder)
    return folder / "tiny.yaml"


def recordings(root):
    return sorted(p.name for p in root.glob("rec*.hdf5"))


def test_dataset_is_generated_with_manifest_then_reused(tmp_path, tiny, monkeypatch):
    root = tmp_path / "data"
    manifest = ensure_dataset(root, "tiny")
    entries = read_manifest(manifest)
    assert [e.subset for e in entries] == ["day", "night"]
    assert [e.seed for e in entries] == [4000, 4001] and all(e.duration_s == 0.5 for e in entries)
    assert len({e.config_hash for e in entries}) == 1 and entries[0].config_hash
    assert recordings(root) == sorted(e.file.name for e in entries)
    before = {p.name: p.stat().st_mtime_ns for p in root.iterdir()}

    def must_not_run(*args, **kwargs):
        raise AssertionError("a complete dataset was regenerated")

    monkeypatch.setattr(synth_dataset, "generate_recording", must_not_run)
    assert ensure_dataset(root, "tiny") == manifest
    assert {p.name: p.stat().st_mtime_ns for p in root.iterdir()} == before


def test_changed_config_regenerates(tmp_path, tiny):
    root = tmp_path / "data"
    old = read_manifest(ensure_dataset(root, "tiny"))
    old_bytes = (root / old[0].file.name).read_bytes()
    tiny.write_text(TINY.format(seconds=0.4))
    assert not is_complete(root, "tiny")
    new = read_manifest(ensure_dataset(root, "tiny"))
    assert new[0].config_hash != old[0].config_hash and new[0].duration_s == 0.4
    assert (root / new[0].file.name).read_bytes() != old_bytes


def test_interrupted_generation_is_never_taken_as_complete(tmp_path, tiny, monkeypatch):
    root = tmp_path / "data"
    ensure_dataset(root, "tiny")
    tiny.write_text(TINY.format(seconds=0.4))  # a regeneration that will be interrupted
    real_write = synth_recording.write_recording
    calls = []

    def write_then_die(path, *args, **kwargs):
        calls.append(path)
        if len(calls) == 2:  # the second recording dies half-written
            path.write_bytes(b"\x89HDF half a file")
            raise KeyboardInterrupt
        return real_write(path, *args, **kwargs)

    monkeypatch.setattr(synth_recording, "write_recording", write_then_die)
    with pytest.raises(KeyboardInterrupt):
        ensure_dataset(root, "tiny")
    assert all(not p.name.startswith("rec") for p in calls)  # only temporary names are ever written
    assert not (root / "manifest.csv").exists() and not is_complete(root, "tiny")
    assert not list(root.glob(".*tmp*"))
    # a killed process leaves its temporary file behind: still not complete, and cleaned up by the next run
    leftover = root / f".{plan('tiny')[1].file}.12345.tmp"
    leftover.write_bytes(b"partial")
    assert not is_complete(root, "tiny")
    monkeypatch.setattr(synth_recording, "write_recording", real_write)
    entries = read_manifest(ensure_dataset(root, "tiny"))
    assert not leftover.exists()
    assert recordings(root) == sorted(e.file.name for e in entries) and all(e.duration_s == 0.4 for e in entries)


def test_parallel_jobs_give_the_same_files(tmp_path, tiny):
    serial, parallel = tmp_path / "serial", tmp_path / "parallel"
    ensure_dataset(serial, "tiny", n_jobs=1)
    ensure_dataset(parallel, "tiny", n_jobs=2)
    assert recordings(serial) == recordings(parallel)
    for name in recordings(serial):
        assert (serial / name).read_bytes() == (parallel / name).read_bytes()


def test_bad_dataset_arguments(tmp_path, tiny):
    with pytest.raises(ValueError, match="unknown preset 'huge'"):
        ensure_dataset(tmp_path, "huge")
    with pytest.raises(ValueError, match="n_jobs"):
        ensure_dataset(tmp_path, "tiny", n_jobs=0)
    tiny.write_text(TINY.format(seconds=-1))
    with pytest.raises(ValueError, match="seconds must be > 0"):
        ensure_dataset(tmp_path, "tiny")


def test_presets_cover_every_subset():
    smoke, default = plan("smoke"), plan("default")
    assert sorted({j.subset for j in smoke}) == sorted(SUBSETS) and len(smoke) == len(SUBSETS)
    assert all(sum(j.subset == s for j in default) >= 2 for s in SUBSETS)
    assert all(j.seconds >= 60 for j in default)  # room for 40 s train / 20 s test blocks
    assert len({j.file for j in default}) == len(default)


def test_preview_strip_is_written_and_not_blank(tmp_path):
    path = generate_recording(tmp_path / "rec.hdf5", "day", 1.0, 2, speed_kmh=50)
    png = write_preview(path)
    assert png == tmp_path / "rec.png"
    image = np.asarray(Image.open(png).convert("L"), np.float64)
    assert image.shape[0] > 100 and image.shape[1] > 600
    assert image.std() > 20  # frame, histogram and plot drawn, not a blank canvas
    thirds = np.array_split(image, 3, axis=1)
    assert all(part.std() > 5 for part in thirds)


def test_cli_config_writes_where_the_training_config_reads():
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        synth = compose("synth", overrides=["dataset.preset=smoke"])
    assert synth.dataset.root == str(PROJECT_ROOT / "data" / "synthetic" / "smoke")
    assert synth.dataset.n_jobs == 2 and synth.preview is False


@pytest.mark.slow
def test_cli_generates_smoke_dataset_with_previews(tmp_path):
    root = tmp_path / "smoke"
    run = subprocess.run(
        [sys.executable, "-m", "evsteer.data.synthetic.cli", "dataset.preset=smoke", f"dataset.root={root}",
         "dataset.n_jobs=2", "preview=true", f"hydra.run.dir={tmp_path / 'hydra'}"],
        capture_output=True, text=True, timeout=600,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    entries = read_manifest(root / "manifest.csv")
    assert sorted(e.subset for e in entries) == sorted(SUBSETS)
    assert all(e.file.with_suffix(".png").is_file() for e in entries)
