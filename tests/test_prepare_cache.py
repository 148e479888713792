"""The sample cache: reuse, invalidation, interrupted writes, parallel preparation, streaming, bad input, the CLI."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from prepare_helpers import compose_cfg, prepare_config, write_dataset, write_drive

import evsteer.data.representations.event_counts as event_counts
from evsteer.common import LOCKS_DIR
from evsteer.data.ddd17 import Recording, RecordingError
from evsteer.data.manifest import ManifestEntry, ManifestError, write_manifest
from evsteer.data.prepare import PreparationError
from evsteer.errors import UserError


@pytest.fixture
def dataset(tmp_path):
    return write_dataset(tmp_path / "drives", n=2, seconds=7.0, rate_hz=5_000), tmp_path / "cache"


def cache_files(cache: Path) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in cache.iterdir() if p.name != LOCKS_DIR}  # the locks: common.make_once


def test_unchanged_config_reuses_changed_config_adds(dataset):
    manifest, cache = dataset
    first = prepare_config(compose_cfg(manifest, cache))
    before = cache_files(cache)
    assert first.info["prepared_now"] and len(before) == 2
    again = prepare_config(compose_cfg(manifest, cache))
    assert not again.info["prepared_now"] and cache_files(cache) == before
    np.testing.assert_array_equal(again.split("train").window, first.split("train").window)  # seeded
    np.testing.assert_array_equal(again.split("val").inputs([0, 1]), first.split("val").inputs([0, 1]))
    # protocol-only changes reuse the cache; preparation-relevant ones write new entries
    prepare_config(compose_cfg(manifest, cache, "preparation.filters.train.min_speed_kmh=30", "preparation.seed=4"))
    assert cache_files(cache) == before
    prepare_config(compose_cfg(manifest, cache, "modality.window_ms=25"))
    after = cache_files(cache)
    assert len(after) == 4 and all(after[k] == v for k, v in before.items())
    prepare_config(compose_cfg(manifest, cache, "preparation.output_size=[65,173]"))
    assert len(cache_files(cache)) == 6


def test_rewritten_recording_invalidates_its_entry(dataset):
    manifest, cache = dataset
    first = prepare_config(compose_cfg(manifest, cache))
    recording = Path(first.info["recordings"][0])
    os.utime(recording, ns=(recording.stat().st_atime_ns, recording.stat().st_mtime_ns + 10**9))
    second = prepare_config(compose_cfg(manifest, cache))
    assert second.info["cache_keys"][0] != first.info["cache_keys"][0]
    assert second.info["cache_keys"][1] == first.info["cache_keys"][1]


def test_interrupted_preparation_leaves_no_valid_cache(dataset, monkeypatch):
    manifest, cache = dataset
    real = event_counts.EventCounts.write_cache

    def killed(self, rec, f, *args):
        f.create_dataset("counts", data=np.zeros(3))
        raise KeyboardInterrupt

    monkeypatch.setattr(event_counts.EventCounts, "write_cache", killed)
    with pytest.raises(KeyboardInterrupt):
        prepare_config(compose_cfg(manifest, cache))
    assert not list(cache.glob("*.h5")) and not list(cache.glob("*.tmp*"))
    monkeypatch.setattr(event_counts.EventCounts, "write_cache", real)
    data = prepare_config(compose_cfg(manifest, cache))
    stale = Path(data.info["cache_files"][0])
    stale.rename(stale.with_name(stale.name + ".tmp999"))  # what a killed process leaves: never taken as valid
    again = prepare_config(compose_cfg(manifest, cache))
    assert again.info["prepared_now"] and Path(again.info["cache_files"][0]).is_file()


def test_parallel_preparation_equals_serial(dataset, tmp_path):
    manifest, cache = dataset
    serial = prepare_config(compose_cfg(manifest, cache))
    parallel = prepare_config(compose_cfg(manifest, tmp_path / "cache2", "preparation.n_jobs=2"))
    for name in ("train", "val", "test"):
        a, b = serial.split(name), parallel.split(name)
        np.testing.assert_array_equal(a.labels_deg, b.labels_deg)
        np.testing.assert_array_equal(a.inputs(np.arange(min(4, len(a)))), b.inputs(np.arange(min(4, len(b)))))


def test_events_are_read_in_bounded_spans(dataset, monkeypatch):
    manifest, cache = dataset
    spans = []
    real = Recording.events

    def spy(self, t0=None, t1=None):
        spans.append((t0, t1))
        return real(self, t0, t1)

    monkeypatch.setattr(Recording, "events", spy)
    prepare_config(compose_cfg(manifest, cache, "preparation.read_span_s=1"))
    assert len(spans) >= 2 * 6
    assert all(t0 is not None and t1 is not None and t1 - t0 <= 1_200_000 for t0, t1 in spans)


def test_missing_signals_are_named(tmp_path):
    """The recorder creates every signal group: a signal the car did not send is an empty group."""
    for missing, name, kept in (
        ("steering", "steering_wheel_angle", ("vehicle_speed",)),
        ("speed", "vehicle_speed", ("steering_wheel_angle",)),
    ):
        path = write_drive(tmp_path / f"no_{missing}.hdf5", seconds=1.0, signals=kept)
        manifest = write_manifest(tmp_path / f"{missing}.csv", [ManifestEntry(path, "day")])
        with pytest.raises(RecordingError, match=f"no_{missing}.hdf5: the {missing} signal '{name}' holds no samples"):
            prepare_config(compose_cfg(manifest, tmp_path / "cache"))


def test_missing_recording_is_named(tmp_path):
    manifest = write_manifest(tmp_path / "m.csv", [ManifestEntry(tmp_path / "gone.hdf5", "day")])
    with pytest.raises(PreparationError, match="do not exist: .*gone.hdf5"):
        prepare_config(compose_cfg(manifest, tmp_path / "cache"))


def test_recording_shorter_than_one_window(tmp_path):
    path = write_drive(tmp_path / "short.hdf5", seconds=0.9)  # ~200 packets: one 128-row block, ~0.6 s, is written
    manifest = write_manifest(tmp_path / "m.csv", [ManifestEntry(path, "day")])
    with pytest.raises(RecordingError, match="short.hdf5: the recording spans .* shorter than one 1000 ms window"):
        prepare_config(compose_cfg(manifest, tmp_path / "cache", "modality.window_ms=1000"))


@pytest.mark.parametrize("window_ms", [0, -5])
def test_integration_time_must_be_positive(dataset, window_ms):
    manifest, cache = dataset
    with pytest.raises(PreparationError, match="window_ms .* must be > 0"):
        prepare_config(compose_cfg(manifest, cache, f"modality.window_ms={window_ms}"))


def test_subset_without_recordings(dataset):
    manifest, cache = dataset
    with pytest.raises(ManifestError, match="no recordings of subset 'evening'"):
        prepare_config(compose_cfg(manifest, cache, "subset=evening"))


def test_evsteer_prepare_cli(dataset, tmp_path):
    manifest, cache = dataset
    cmd = [
        sys.executable,
        "-m",
        "evsteer.cli.prepare",
        "dataset=manifest",
        f"dataset.manifest={manifest}",
        f"preparation.cache_dir={cache}",
        "modality=grayscale",
        f"hydra.run.dir={tmp_path / 'run'}",
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert done.returncode == 0, done.stderr
    assert len(list(cache.glob("*.h5"))) == 2 and "n_samples" in done.stderr + done.stdout


@pytest.mark.parametrize("compression", ["lzf", "none", "gzip"])
def test_cache_compressions_give_the_same_samples(dataset, compression):
    """The default Blosc-LZ4 caches (hdf5plugin) hold exactly what the h5py built-in filters hold."""
    manifest, cache = dataset
    default = prepare_config(compose_cfg(manifest, cache))
    other = prepare_config(compose_cfg(manifest, cache, f"preparation.compression={compression}"))
    assert default.info["cache_keys"] != other.info["cache_keys"]
    rows = np.arange(len(default.split("train")))
    np.testing.assert_array_equal(other.split("train").inputs(rows), default.split("train").inputs(rows))


def test_unknown_compression_is_named(dataset):
    manifest, cache = dataset
    with pytest.raises(UserError, match="preparation.compression=zip is invalid: it must be one of blosc_lz4, lzf"):
        prepare_config(compose_cfg(manifest, cache, "preparation.compression=zip"))
