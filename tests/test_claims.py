"""A table cell's claim (``evsteer.training.claims``): where it lies, that a second process waits for it, and that a
holder killed with SIGKILL leaves it free (its sweep's cells are then trained by the next sweep that reaches them).
tests/test_launchers.py runs two whole sweeps of one table against each other."""

from __future__ import annotations

import errno
import fcntl
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from evsteer.common import LOCK_TIMEOUT, LockUnsupportedError
from evsteer.training.claims import claim, claims_dir

HOLD = """
import logging, sys, time
from pathlib import Path
from evsteer.training.claims import claim
logging.basicConfig(level=logging.INFO)
with claim(Path(sys.argv[1]), "cell", "test"):
    Path(sys.argv[2]).write_text(str(time.time()))
    while not Path(sys.argv[3]).exists():
        time.sleep(0.05)
"""


def hold(folder: Path, name: str, release: Path, env: dict[str, str] | None = None) -> subprocess.Popen:
    """A process that takes the claim on ``cell``, writes the time it got it into ``folder/name`` and holds it until
    ``release`` exists."""
    return subprocess.Popen(
        [sys.executable, "-c", HOLD, str(folder), str(folder / name), str(release)],
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


def wait_for_file(path: Path, timeout: float = 120) -> float:
    deadline = time.monotonic() + timeout
    while not (path.exists() and path.read_text()):
        assert time.monotonic() < deadline, f"{path} never written"
        time.sleep(0.05)
    return float(path.read_text())


def test_claims_lie_beside_a_sqlite_store_or_under_the_root_for_a_server(tmp_path):
    assert claims_dir(f"sqlite:///{tmp_path}/s/mlflow.db", tmp_path / "root") == tmp_path / "s" / "mlflow.db.claims"
    assert claims_dir("http://127.0.0.1:5000", tmp_path / "root") == tmp_path / "root" / ".claims"


def test_a_second_claim_waits_for_the_first_and_a_killed_holder_frees_it(tmp_path):
    release = tmp_path / "release"
    first = hold(tmp_path, "first", release)
    wait_for_file(tmp_path / "first")
    second = hold(tmp_path, "second", release)
    assert "another sweep is training this config" in second.stderr.readline()  # it waits ...
    assert not (tmp_path / "second").exists()
    released = time.time()
    release.touch()
    assert first.wait(timeout=60) == 0 and second.wait(timeout=60) == 0
    assert wait_for_file(tmp_path / "second") >= released  # ... until the first lets go

    killed = hold(tmp_path, "killed", tmp_path / "never")
    wait_for_file(tmp_path / "killed")
    killed.send_signal(signal.SIGKILL)
    killed.wait(timeout=10)
    after = hold(tmp_path, "after", release)
    assert after.wait(timeout=60) == 0 and wait_for_file(tmp_path / "after") > 0


def test_a_claim_held_past_the_lock_timeout_ends_the_waiter_in_one_clear_error(tmp_path):
    first = hold(tmp_path, "first", tmp_path / "release")
    try:
        wait_for_file(tmp_path / "first")
        second = hold(tmp_path, "second", tmp_path / "release", env={**os.environ, LOCK_TIMEOUT: "0.5"})
        _, err = second.communicate(timeout=60)  # without the timeout it would wait for the first as long as it holds
        assert second.returncode != 0 and not (tmp_path / "second").exists()
        assert f"LockTimeoutError: {tmp_path / 'cell.lock'}: another job held the claim of test for more than" in err
    finally:
        (tmp_path / "release").touch()
        first.wait(timeout=60)


def test_a_claim_on_a_file_system_without_flock_is_a_clear_error_not_a_soft_lock(tmp_path, monkeypatch):
    """As on NFS mounted ``nolock``: a soft lock file would outlive a killed sweep and keep its cell claimed."""

    def no_flock(fd: int, operation: int) -> None:
        raise OSError(errno.ENOSYS, os.strerror(errno.ENOSYS))

    monkeypatch.setattr(fcntl, "flock", no_flock)
    with pytest.raises(LockUnsupportedError, match=re.escape(str(tmp_path / "cell.lock")) + ".*paths.root_dir"):
        with claim(tmp_path, "cell", "test"):
            pass
