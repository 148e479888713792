"""Parallel jobs on one data folder make each shared product once: two real processes started at once on an empty
folder generate each recording and prepare each cache once between them and end with the same valid files; a job
waiting for a lock whose holder is SIGKILLed goes on; jobs making different subsets merge their manifest entries."""

from __future__ import annotations

import errno
import fcntl
import inspect
import os
import re
import signal
import subprocess
import sys
import time
import tomllib
from collections import Counter
from pathlib import Path

import pytest
from filelock import FileLock
from hydra.utils import instantiate
from packaging.version import Version

from evsteer.common import LOCK_TIMEOUT, LOCKS_DIR, LockTimeoutError, LockUnsupportedError, lock_path, locked
from evsteer.data.cache import cache_damage
from evsteer.data.manifest import read_manifest
from evsteer.data.synthetic import SyntheticDataset, compose_config

JOB_S = 120  # a job that takes longer is stuck on a lock
PYPROJECT = Path(__file__).resolve().parents[1] / "pyproject.toml"
FILELOCK_WITH_FALLBACK_TO_SOFT = Version("3.30.0")
HOLDER = """import sys, time
from evsteer.common import locked
with locked(sys.argv[1]):
    print("held", flush=True)
    time.sleep(600)
"""
GENERATE = """import logging, sys
logging.basicConfig(level=logging.INFO, format="%(message)s")
from hydra.utils import instantiate
from evsteer.data.synthetic import compose_config
instantiate(compose_config("synth", sys.argv[2:]).dataset).generate([sys.argv[1]])
"""


def tiny_overrides(root: Path) -> list[str]:
    """A size of two half-second recordings, day and night, into ``root``."""
    return [
        f"dataset.root={root}",
        "dataset.size=tiny",
        "dataset.n_jobs=1",
        "+dataset.sizes.tiny={seed: 4, seconds: 0.5, recordings_per_subset: 1, conditions: [day, night]}",
    ]


def tiny(root: Path) -> SyntheticDataset:
    return instantiate(compose_config("synth", tiny_overrides(root)).dataset)


def start(args: list[str], log: Path) -> subprocess.Popen:
    """A real process whose stdout and stderr go to ``log``."""
    with open(log, "w") as out:
        return subprocess.Popen([sys.executable, *args], stdout=out, stderr=subprocess.STDOUT, text=True)


def finish(job: subprocess.Popen, log: Path) -> str:
    """The output of ``job``, which must end well within ``JOB_S``."""
    assert job.wait(JOB_S) == 0, log.read_text()[-3000:]
    return log.read_text()


def logged(outputs: list[str], verb: str) -> Counter:
    """How many times each file was ``verb`` ("generating", "preparing") in the jobs' logs, all together."""
    return Counter(m for out in outputs for m in re.findall(rf"\b{verb} (\S+)$", out, re.MULTILINE))


def start_holder(product: Path) -> subprocess.Popen:
    """A real process holding the lock of ``product`` (as a job making it does) until it is killed."""
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(product)], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    return holder


def wait_for_line(log: Path, text: str) -> None:
    deadline = time.monotonic() + JOB_S
    while text not in log.read_text():
        assert time.monotonic() < deadline, f"no '{text}' in {log}: {log.read_text()[-2000:]}"
        time.sleep(0.1)


def test_two_jobs_at_once_on_an_empty_folder_make_each_file_once(tmp_path):
    ws = tmp_path / "ws"
    overrides = [
        f"paths.root_dir={ws}",
        "dataset.size=smoke",
        "dataset.sizes.smoke.conditions=[day,night]",
        "dataset.n_jobs=2",  # each job's own pool still makes its recordings side by side
        "preparation.n_jobs=2",
        "preparation.output_size=[64,86]",
    ]
    logs = [tmp_path / f"job{i}.log" for i in (1, 2)]
    jobs = [
        start(["-m", "evsteer.cli.prepare", *overrides, f"hydra.run.dir={tmp_path}/run{i}"], logs[i]) for i in (0, 1)
    ]
    outputs = [finish(job, log) for job, log in zip(jobs, logs)]
    root, cache_dir = ws / "data/synthetic/smoke", ws / "data/cache/samples"
    entries = read_manifest(root / "manifest.csv")
    recordings = sorted(str(e.file) for e in entries)
    caches = sorted(str(p) for p in cache_dir.glob("*.h5"))
    assert [e.subset for e in entries] == ["day", "night"] and len(caches) == 2  # no second copy, no orphan cache
    assert logged(outputs, "generating") == Counter(recordings)  # each recording made once, by one of the jobs
    assert logged(outputs, "preparing") == Counter(caches)  # each cache prepared once
    assert all(cache_damage(Path(c)) is None for c in caches)
    waited = [w for out in outputs for w in re.findall(r"waiting for (\S+): another job is making it", out)]
    assert waited, "the jobs never overlapped: neither waited for a lock the other held"
    summaries = [out[out.index("prepared {") :] for out in outputs]
    assert summaries[0].split('"prepared_now"')[0] == summaries[1].split('"prepared_now"')[0]  # the same samples
    assert not list(root.glob(".*.tmp*")) and not list(cache_dir.glob(".*.tmp*"))


def test_a_sigkilled_holder_does_not_block_the_next_job(tmp_path):
    root = tmp_path / "data"
    day = root / tiny(root).plan(["day"])[0].file
    holder = start_holder(day)
    log = tmp_path / "job.log"
    try:
        job = start(["-c", GENERATE, "day", *tiny_overrides(root)], log)
        wait_for_line(log, f"waiting for {day}: another job is making it (lock {lock_path(day)})")
        assert job.poll() is None  # it waits for the holder...
        os.kill(holder.pid, signal.SIGKILL)  # ... which dies without releasing anything: the kernel does
    finally:
        holder.kill()
        holder.wait(10)
    output = finish(job, log)
    assert logged([output], "generating") == Counter([str(day)])  # the holder made nothing: the job makes it
    assert tiny(root).is_complete(["day"]) and lock_path(day).is_file()


def test_jobs_making_different_subsets_at_once_keep_both_entries(tmp_path):
    root = tmp_path / "data"
    logs = {subset: tmp_path / f"{subset}.log" for subset in ("day", "night")}
    jobs = {subset: start(["-c", GENERATE, subset, *tiny_overrides(root)], log) for subset, log in logs.items()}
    outputs = {subset: finish(job, logs[subset]) for subset, job in jobs.items()}
    dataset = tiny(root)
    assert dataset.is_complete()  # both subsets listed, with their current hashes: no update was lost
    assert [e.subset for e in read_manifest(dataset.manifest)] == ["day", "night"]
    for subset, out in outputs.items():
        assert logged([out], "generating") == Counter([str(root / dataset.plan([subset])[0].file)])
        waited = re.findall(r"waiting for (\S+):", out)
        assert all(Path(w) == dataset.manifest for w in waited)  # at most for the manifest's lock, for a moment


def test_a_lock_held_past_the_timeout_is_a_clear_error(tmp_path, monkeypatch):
    root = tmp_path / "data"
    dataset = tiny(root)
    day = root / dataset.plan(["day"])[0].file
    holder = start_holder(day)
    try:
        monkeypatch.setenv(LOCK_TIMEOUT, "0.5")
        with pytest.raises(LockTimeoutError, match=re.escape(str(lock_path(day))) + ".*" + LOCK_TIMEOUT):
            dataset.generate(["day"])
    finally:
        holder.kill()
        holder.wait(10)
    assert not day.exists() and not dataset.manifest.exists()


def test_clean_removes_the_free_lock_files_of_what_goes_and_keeps_held_ones(tmp_path):
    ws = tmp_path / "ws"
    root, cache_dir = ws / "data/synthetic/tiny", ws / "data/cache/samples"
    tiny(root).generate()  # leaves the locks of its recordings and manifest in root/.locks
    assert len(list((root / LOCKS_DIR).glob("*.lock"))) == 3
    with locked(cache_dir / "rec1-0a.h5"):  # a preparation that failed: a free lock, its cache never written
        pass
    holder = start_holder(cache_dir / "rec2-0b.h5")  # a job preparing this cache right now
    try:
        out = subprocess.run(
            [sys.executable, "-m", "evsteer.cli.clean", "--data", "--force", f"paths.root_dir={ws}"],
            capture_output=True,
            text=True,
            timeout=JOB_S,
        )
        assert out.returncode == 0, out.stderr[-2000:]
        assert not root.exists()  # the dataset, its manifest and its lock folder
        assert not lock_path(cache_dir / "rec1-0a.h5").exists() and lock_path(cache_dir / "rec2-0b.h5").is_file()
        assert "kept  lock file" in out.stdout and "held by a running job making rec2-0b.h5" in out.stdout
    finally:
        holder.kill()
        holder.wait(10)


def test_a_file_system_without_flock_is_a_clear_error(tmp_path, monkeypatch):
    """As on NFS mounted ``nolock`` or Lustre without ``-o flock``, where flock(2) fails with ENOSYS: no silent
    soft lock (one that a killed job would leave held), but one line naming the lock file and the fix."""

    def no_flock(fd: int, operation: int) -> None:
        raise OSError(errno.ENOSYS, os.strerror(errno.ENOSYS))

    dataset = tiny(tmp_path / "data")
    day = dataset.root / dataset.plan(["day"])[0].file
    monkeypatch.setattr(fcntl, "flock", no_flock)
    with pytest.raises(LockUnsupportedError, match=re.escape(str(lock_path(day))) + ".*mount it with locking"):
        dataset.generate(["day"])
    assert not day.exists()


def test_the_filelock_floor_has_the_locks_without_a_soft_fallback():
    """``common.file_lock`` passes ``fallback_to_soft=False``, which filelock 3.30.0 added (its changelog, PR 622;
    3.29 has no such parameter): an install at a lower floor would fail at the first lock with a TypeError."""
    (requirement,) = [r for r in tomllib.loads(PYPROJECT.read_text())["project"]["dependencies"] if "filelock" in r]
    floor = Version(requirement.split(">=")[1].split(",")[0])
    assert floor >= FILELOCK_WITH_FALLBACK_TO_SOFT, f"pyproject.toml: {requirement} allows a filelock without it"
    assert "fallback_to_soft" in inspect.signature(FileLock.__init__).parameters  # the parameter as installed
