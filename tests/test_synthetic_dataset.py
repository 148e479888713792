"""Synthetic datasets: the composed config node, manifest, config-hash reuse / regeneration, interrupted runs,
parallel jobs, previews, CLI."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from hydra.utils import instantiate
from PIL import Image

import evsteer.data.synthetic.dataset as synth_dataset
import evsteer.data.synthetic.recording as synth_recording
from evsteer.data.manifest import SUBSETS, read_manifest
from evsteer.data.synthetic import SyntheticDataset, compose_config, generate_recording, load_condition
from evsteer.data.synthetic.cli import synthesize
from evsteer.data.synthetic.preview import write_preview
from evsteer.paths import PROJECT_ROOT


def tiny_overrides(root, seconds=0.5, conditions="[day,night]"):
    """Command-line overrides for a size of two half-second recordings into ``root``."""
    return [
        f"dataset.root={root}",
        "dataset.size=tiny",
        "dataset.n_jobs=1",
        f"+dataset.sizes.tiny={{seed: 4, seconds: {seconds}, recordings_per_subset: 1, conditions: {conditions}}}",
    ]


def tiny(root, seconds=0.5, extra=()) -> SyntheticDataset:
    return instantiate(compose_config("synth", tiny_overrides(root, seconds) + list(extra)).dataset)


def recordings(root):
    return sorted(p.name for p in root.glob("rec*.hdf5"))


def test_dataset_is_generated_with_manifest_then_reused(tmp_path, monkeypatch):
    root = tmp_path / "data"
    dataset = tiny(root)
    manifest = dataset.manifest_path()
    assert manifest == root / "manifest.csv"
    entries = dataset.entries()
    assert [e.subset for e in entries] == ["day", "night"]
    assert [e.seed for e in entries] == [4000, 4300] and all(e.duration_s == 0.5 for e in entries)
    assert [e.config_hash for e in entries] == [dataset.subset_hash("day"), dataset.subset_hash("night")]
    assert recordings(root) == sorted(e.file.name for e in entries)
    before = {p.name: p.stat().st_mtime_ns for p in root.iterdir()}

    def must_not_run(*args, **kwargs):
        raise AssertionError("a complete dataset was regenerated")

    monkeypatch.setattr(synth_dataset, "generate_recording", must_not_run)
    assert tiny(root).manifest_path() == manifest
    assert {p.name: p.stat().st_mtime_ns for p in root.iterdir()} == before


def test_changed_config_regenerates(tmp_path):
    root = tmp_path / "data"
    old = tiny(root).entries()
    old_bytes = (root / old[0].file.name).read_bytes()
    changed = tiny(root, seconds=0.4)
    assert not changed.is_complete()
    new = changed.entries()
    assert new[0].config_hash != old[0].config_hash and new[0].duration_s == 0.4
    assert (root / new[0].file.name).read_bytes() != old_bytes


def test_a_subset_is_made_on_its_own_and_a_changed_condition_remakes_only_its_subset(tmp_path, monkeypatch):
    root = tmp_path / "data"
    tiny(root).manifest_path(["night"])
    assert [e.subset for e in read_manifest(root / "manifest.csv")] == ["night"]
    assert tiny(root).is_complete(["night"]) and not tiny(root).is_complete()
    tiny(root).manifest_path()  # day added, night kept
    night = root / tiny(root).plan(["night"])[0].file
    kept = night.stat().st_mtime_ns
    brighter = tiny(root, extra=["dataset.conditions.day.light.ambient=1.5"])
    assert brighter.is_complete(["night"]) and not brighter.is_complete(["day"])
    brighter.manifest_path(["day"])
    assert night.stat().st_mtime_ns == kept and brighter.is_complete()
    with pytest.raises(ValueError, match=r"dataset\.sizes\.tiny: no subset 'evening' \(it makes day, night\)"):
        brighter.manifest_path(["evening"])


def test_a_smaller_size_reads_the_first_recordings_of_a_larger_one_and_keeps_the_rest(tmp_path, monkeypatch):
    """A learning curve over sizes reuses one folder: the smaller size's recordings are the larger one's first."""

    def sized(n):
        return instantiate(
            compose_config(
                "synth", [*tiny_overrides(tmp_path), f"dataset.sizes.tiny.recordings_per_subset={n}"]
            ).dataset
        )

    large = sized(3).entries(["night"])
    assert [e.seed for e in large] == [4300, 4301, 4302]
    monkeypatch.setattr(synth_dataset, "generate_recording", None)  # nothing may be generated from here on
    small = sized(2).entries(["night"])
    assert [e.file for e in small] == [e.file for e in large[:2]]
    assert all(e.file.is_file() for e in large) and len(read_manifest(tmp_path / "manifest.csv")) == 3
    assert [e.seed for e in sized(3).entries(["night"])] == [4300, 4301, 4302]


def test_command_line_condition_override_reaches_the_condition_and_the_hash(tmp_path):
    base = tiny(tmp_path)
    brighter = tiny(tmp_path, extra=["dataset.conditions.night.light.headlights=0.05"])
    assert base.conditions["night"].light.headlights == load_condition("night").light.headlights != 0.05
    assert brighter.conditions["night"].light.headlights == 0.05
    assert brighter.subset_hash("night") != base.subset_hash("night")
    assert brighter.subset_hash("day") == base.subset_hash("day")  # the day recordings stay valid
    swapped = tiny(tmp_path, extra=["synth/condition@dataset.conditions.night=evening"])
    assert swapped.conditions["night"] == load_condition("evening")


@pytest.mark.parametrize(
    "override, message",
    [
        ("+dataset.conditions.night.light.headlite=1", r"dataset\.conditions\.night: .*'headlite'"),
        ("~dataset.conditions.day.dvs.leak_hz", r"dataset\.conditions\.day: .*leak_hz"),
        ("dataset.conditions.night.scene.scenes=[moon]", r"dataset\.conditions\.night: unknown scene type 'moon'"),
        ("dataset.size=huge", r"unknown size 'huge' \(choose from default, smoke, tiny\)"),
        ("dataset.n_jobs=0", "dataset.n_jobs must be >= 1"),
    ],
)
def test_bad_dataset_config_is_a_clear_error(tmp_path, override, message):
    dataset = tiny(tmp_path / "data", extra=[override])
    with pytest.raises(ValueError, match=message):
        dataset.manifest_path()
    assert not (tmp_path / "data").exists()


def test_bad_size_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="seconds must be > 0"):
        tiny(tmp_path, seconds=-1).plan()
    for conditions, message in [("[day,fog]", "'fog' is not a lighting subset"), ("[day,day]", "listed twice")]:
        dataset = instantiate(compose_config("synth", tiny_overrides(tmp_path, conditions=conditions)).dataset)
        with pytest.raises(ValueError, match=message):
            dataset.plan()


def test_interrupted_generation_is_never_taken_as_complete(tmp_path, monkeypatch):
    root = tmp_path / "data"
    tiny(root).manifest_path()
    dataset = tiny(root, seconds=0.4)  # a regeneration that will be interrupted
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
        dataset.manifest_path()
    assert all(not p.name.startswith("rec") for p in calls)  # only temporary names are ever written
    assert not (root / "manifest.csv").exists() and not dataset.is_complete()
    assert not list(root.glob(".*tmp*"))
    # a killed process leaves its temporary file behind: still not complete, and cleaned up by the next run (a
    # live writer's temporary is kept: tests/test_cache_integrity.py)
    target = root / dataset.plan()[1].file
    writer = f"from evsteer.common import temporary_path; temporary_path({str(target)!r}).write_bytes(b'partial')"
    subprocess.run([sys.executable, "-c", writer], check=True)
    (leftover,) = root.glob(".*tmp*")
    assert not dataset.is_complete()
    monkeypatch.setattr(synth_recording, "write_recording", real_write)
    entries = dataset.entries()
    assert not leftover.exists()
    assert recordings(root) == sorted(e.file.name for e in entries) and all(e.duration_s == 0.4 for e in entries)


def test_parallel_jobs_give_the_same_files(tmp_path):
    serial, parallel = tmp_path / "serial", tmp_path / "parallel"
    tiny(serial, extra=["dataset.n_jobs=1"]).manifest_path()
    tiny(parallel, extra=["dataset.n_jobs=2"]).manifest_path()
    assert recordings(serial) == recordings(parallel)
    for name in recordings(serial):
        assert (serial / name).read_bytes() == (parallel / name).read_bytes()


def test_cli_takes_all_cores_for_n_jobs_minus_one(tmp_path, monkeypatch):
    used = []

    def spy(fn, jobs, n_jobs, **kwargs):
        used.append(n_jobs)
        return [fn(job) for job in jobs]  # in this process: the spawned pool is tested above

    monkeypatch.setattr(synth_dataset, "parallel_map", spy)
    root = tmp_path / "data"
    cfg = compose_config("synth", tiny_overrides(root, seconds=0.3) + ["dataset.n_jobs=-1"])
    assert synthesize(cfg) == root / "manifest.csv"
    assert used == [os.cpu_count()]
    assert recordings(root) == sorted(e.file.name for e in read_manifest(root / "manifest.csv"))


def test_cli_refuses_a_dataset_that_is_not_synthetic():
    with pytest.raises(SystemExit, match="dataset=ddd17 is not one"):
        synthesize(compose_config("synth", ["dataset=ddd17"]))


def test_sizes_cover_every_subset():
    smoke, default = (
        instantiate(compose_config("synth", [f"dataset.size={s}"]).dataset).plan() for s in ("smoke", "default")
    )
    assert sorted({j.subset for j in smoke}) == sorted(SUBSETS) and len(smoke) == len(SUBSETS)
    assert all(sum(j.subset == s for j in default) >= 2 for s in SUBSETS)
    assert all(j.seconds >= 60 for j in default)  # room for 40 s train / 20 s test blocks
    assert len({j.file for j in default}) == len(default)


def test_preview_strip_is_written_and_not_blank(tmp_path):
    path = generate_recording(tmp_path / "rec.hdf5", "day", 1.0, 2, speed_kmh=50)
    png = write_preview(path)
    assert png == tmp_path / "rec.png"
    assert not list(tmp_path.glob(".*tmp*"))
    image = np.asarray(Image.open(png).convert("L"), np.float64)
    assert image.shape[0] > 100 and image.shape[1] > 600
    assert image.std() > 20  # frame, histogram and plot drawn, not a blank canvas
    thirds = np.array_split(image, 3, axis=1)
    assert all(part.std() > 5 for part in thirds)


@pytest.mark.parametrize("size", ["smoke", "default"])
def test_cli_config_writes_where_the_training_config_reads(size):
    synth = compose_config("synth", [f"dataset.size={size}"])
    train = compose_config("train", [f"dataset.size={size}"])
    assert synth.dataset.root == train.dataset.root == str(PROJECT_ROOT / "data" / "synthetic" / size)
    assert synth.dataset.manifest == train.dataset.manifest
    made, read = instantiate(synth.dataset), instantiate(train.dataset)
    assert made.manifest == read.manifest and made.subset_hash("day_sun") == read.subset_hash("day_sun")
    assert synth.dataset.n_jobs == 2 and synth.preview is False


def test_training_smoke_preset_selects_the_smoke_size():
    train = compose_config("train", ["preset=smoke"])
    assert train.dataset.size == "smoke" and train.dataset.root.endswith("/synthetic/smoke")
    assert (
        instantiate(train.dataset).plan() == instantiate(compose_config("synth", ["dataset.size=smoke"]).dataset).plan()
    )


@pytest.mark.slow
def test_cli_generates_smoke_dataset_with_previews(tmp_path):
    root = tmp_path / "smoke"
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "evsteer.data.synthetic.cli",
            "dataset.size=smoke",
            f"dataset.root={root}",
            "dataset.n_jobs=2",
            "preview=true",
            f"hydra.run.dir={tmp_path / 'hydra'}",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.strip().splitlines()[-1] == str(root / "manifest.csv")
    entries = read_manifest(root / "manifest.csv")
    assert sorted(e.subset for e in entries) == sorted(SUBSETS)
    assert all(e.file.with_suffix(".png").is_file() for e in entries)
