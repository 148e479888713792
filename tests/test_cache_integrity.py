"""Sample caches are verified: a truncated, emptied, unsealed or edited cache is named, moved aside (kept) and
prepared again; temporaries of killed writers are removed at the next start, a live writer's are kept."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from prepare_helpers import compose_cfg, prepare_config, write_dataset

from evsteer.common import LOCKS_DIR, host_tag, remove_stale_temporaries
from evsteer.data.cache import INTEGRITY_ATTR, cache_damage

WRITER = """import sys, time
from evsteer.common import atomic_path
with atomic_path(sys.argv[1]) as tmp:
    tmp.write_bytes(b"partial")
    print(tmp, flush=True)
    time.sleep(600)
"""


@pytest.fixture
def prepared(tmp_path):
    """One short recording prepared once: (manifest, cache folder, its cache file, the samples)."""
    manifest = write_dataset(tmp_path / "drives", n=1, seconds=7.0, rate_hz=5_000)
    cache_dir = tmp_path / "cache"
    data = prepare_config(compose_cfg(manifest, cache_dir))
    return manifest, cache_dir, Path(data.info["cache_files"][0]), data


def truncate(cache: Path) -> None:
    with open(cache, "r+b") as f:
        f.truncate(cache.stat().st_size // 2)


def empty_file(cache: Path) -> None:
    cache.write_bytes(b"")


def delete_datasets(cache: Path) -> None:
    with h5py.File(cache, "r+") as f:
        for name in list(f):
            del f[name]


def flip_index_bytes(cache: Path) -> None:
    with h5py.File(cache, "r") as f:
        offset = f["t_start_us"].id.get_offset()  # contiguous: the raw bytes of the window start times
    with open(cache, "r+b") as f:
        f.seek(offset + 8 * 5)
        byte = f.read(1)
        f.seek(offset + 8 * 5)
        f.write(bytes([byte[0] ^ 0x40]))


def nan_labels(cache: Path) -> None:
    with h5py.File(cache, "r+") as f:
        f["steering_deg"][3:9] = np.nan


def unseal(cache: Path) -> None:
    with h5py.File(cache, "r+") as f:
        del f.attrs[INTEGRITY_ATTR]


@pytest.mark.parametrize(
    "damage", [truncate, empty_file, delete_datasets, flip_index_bytes, nan_labels, unseal], ids=lambda f: f.__name__
)
def test_damaged_cache_is_named_set_aside_and_prepared_again(prepared, damage, caplog):
    manifest, cache_dir, cache, first = prepared
    assert cache_damage(cache) is None
    damage(cache)
    damaged_bytes = cache.read_bytes()
    assert cache_damage(cache) is not None
    with caplog.at_level(logging.WARNING, logger="evsteer.data.cache"):
        again = prepare_config(compose_cfg(manifest, cache_dir))
    (aside,) = cache_dir.glob(f"{cache.name}.corrupt-*")
    assert aside.read_bytes() == damaged_bytes  # moved aside, not deleted
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and str(cache) in warnings[0] and aside.name in warnings[0]
    assert "\n" not in warnings[0]
    assert again.info["prepared_now"] and cache_damage(cache) is None
    for name in ("train", "val", "test"):
        np.testing.assert_array_equal(again.split(name).labels_deg, first.split(name).labels_deg)
    np.testing.assert_array_equal(again.split("test").inputs([0, 1]), first.split("test").inputs([0, 1]))


def test_sound_cache_is_verified_and_reused(prepared, caplog):
    manifest, cache_dir, cache, _ = prepared
    mtime = cache.stat().st_mtime_ns
    with caplog.at_level(logging.WARNING):
        again = prepare_config(compose_cfg(manifest, cache_dir))
    assert not again.info["prepared_now"] and cache.stat().st_mtime_ns == mtime
    assert sorted(p.name for p in cache_dir.iterdir() if p.name != LOCKS_DIR) == [cache.name] and not caplog.records


def start_writer(target: Path) -> tuple[subprocess.Popen, Path]:
    """A real process writing ``target`` through ``atomic_path``, paused with its temporary file on disk."""
    child = subprocess.Popen([sys.executable, "-c", WRITER, str(target)], stdout=subprocess.PIPE, text=True)
    return child, Path(child.stdout.readline().strip())


def test_temporaries_of_killed_writers_are_removed_live_ones_kept(prepared):
    manifest, cache_dir, cache, _ = prepared
    killed, killed_tmp = start_writer(cache_dir / "rec9-killed.h5")
    live, live_tmp = start_writer(cache_dir / "rec9-live.h5")
    try:
        os.kill(killed.pid, signal.SIGKILL)
        killed.wait(10)
        assert killed_tmp.is_file() and live_tmp.is_file()  # a killed process cannot remove its own
        legacy = cache_dir / f"{cache.name}.tmp{killed.pid}"  # as the cache writer of earlier versions named them
        legacy.write_bytes(b"partial")
        foreign = cache_dir / killed_tmp.name.replace(f"@{host_tag()}.", "@0123abcd.")  # the dead pid, another host
        foreign.write_bytes(b"partial")
        prepare_config(compose_cfg(manifest, cache_dir))  # the next writer to start in the folder
        assert not killed_tmp.exists() and not legacy.exists() and live_tmp.is_file()
        assert foreign.is_file()  # its pid is another host's: this host cannot tell whether its writer lives
        # the live writer's pid on a file written before that process started: the pid was reused, the file is stale
        reused = cache_dir / live_tmp.name.replace("rec9-live", "rec8-old")
        reused.write_bytes(b"partial")
        long_ago = time.time() - 3600
        os.utime(reused, (long_ago, long_ago))
        assert remove_stale_temporaries(cache_dir) == [reused]
        assert live_tmp.is_file() and not reused.exists()
    finally:
        live.kill()
        live.wait(10)
    assert remove_stale_temporaries(cache_dir) == [live_tmp] and cache.is_file() and foreign.is_file()
