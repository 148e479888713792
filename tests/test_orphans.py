"""Killed jobs leave no processes behind: SIGKILL of ``evsteer-synth`` or ``evsteer-reproduce`` (which no handler
sees) takes their pool workers and training child with them, and no recording is written afterwards.

The test process makes itself a child subreaper for the while (Linux), so that any descendant the killed process
leaves is reparented to it, and so found, rather than to init."""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc, uses prctl")

PR_SET_CHILD_SUBREAPER = 36  # linux/prctl.h
GRACE_S = 5.0  # how long the dead parent's descendants may take to go
SPAWNED = "multiprocessing.spawn"  # in the command line of a spawned pool worker


def stat(pid: int) -> tuple[int, bool] | None:
    """(parent pid, whether it is alive rather than a zombie) of a process, None for a gone one."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    state, ppid = text.rsplit(")", 1)[1].split()[:2]  # the name, in parentheses, may hold spaces
    return int(ppid), state not in ("Z", "X")


def command_line(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def children_of(parent: int, zombies: bool = False) -> list[int]:
    pids = [int(p.name) for p in Path("/proc").iterdir() if p.name.isdigit()]
    return [pid for pid in pids if (s := stat(pid)) is not None and s[0] == parent and (s[1] or zombies)]


def descendants(root: int) -> list[int]:
    found, todo = [], [root]
    while todo:
        kids = children_of(todo.pop())
        found += kids
        todo += kids
    return found


def wait_for(condition: Callable[[], object], timeout: float, what: str) -> object:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if value := condition():
            return value
        time.sleep(0.1)
    raise AssertionError(f"gave up after {timeout:.0f} s waiting for {what}")


def reap(pids: list[int]) -> None:
    for pid in pids:
        try:
            os.waitpid(pid, os.WNOHANG)
        except ChildProcessError:
            pass


@contextmanager
def subreaper() -> Iterator[Callable[[], list[int]]]:
    """While inside, orphans of this process's descendants become its children; yields the function that lists
    those still alive (the children this process had before are not counted)."""
    prctl = ctypes.CDLL(None, use_errno=True).prctl
    before = set(children_of(os.getpid()))
    assert prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) == 0
    adopted = lambda: [pid for pid in children_of(os.getpid()) if pid not in before]  # noqa: E731
    try:
        yield adopted
    finally:
        prctl(PR_SET_CHILD_SUBREAPER, 0, 0, 0, 0)
        for pid in adopted():  # a failed test's survivors: not left behind either
            os.kill(pid, signal.SIGKILL)
        time.sleep(0.2)
        reap([pid for pid in children_of(os.getpid(), zombies=True) if pid not in before])


def start(args: list[str], cwd: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    return subprocess.Popen(args, cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def recordings(root: Path) -> set[str]:
    return {p.name for p in root.glob("rec*.hdf5")}


def kill_and_expect_no_survivor(proc: subprocess.Popen, adopted: Callable[[], list[int]]) -> None:
    """SIGKILL ``proc`` and wait until none of its descendants lives."""
    os.kill(proc.pid, signal.SIGKILL)
    assert proc.wait(timeout=10) == -signal.SIGKILL
    try:
        wait_for(lambda: not adopted(), GRACE_S, "the killed process's descendants to die")
    except AssertionError:
        survivors = {pid: command_line(pid) for pid in adopted()}
        raise AssertionError(f"{len(survivors)} descendant(s) outlived their killed parent: {survivors}") from None


def test_synth_workers_die_with_a_killed_parent_and_write_nothing_more(tmp_path):
    root = tmp_path / "data"
    tiny = "{seed: 4, seconds: 1.0, recordings_per_subset: 3, conditions: [day,night]}"
    args = [sys.executable, "-m", "evsteer.data.synthetic.cli", f"paths.root_dir={tmp_path}", f"dataset.root={root}"]
    args += ["dataset.size=tiny", "dataset.n_jobs=2", f"+dataset.sizes.tiny={tiny}"]
    with subreaper() as adopted:
        proc = start(args, tmp_path)
        wait_for(lambda: recordings(root), 120, "a first recording (the pool at work)")
        assert len([pid for pid in descendants(proc.pid) if SPAWNED in command_line(pid)]) == 2
        kill_and_expect_no_survivor(proc, adopted)
        written = recordings(root)
        time.sleep(6.0)  # longer than two workers take for a recording each (~2 s a recording, 2 at a time)
    assert recordings(root) == written, "a recording appeared after its generator was killed"
    assert len(written) < 6 and not (root / "manifest.csv").exists()


STAND_IN = """
import sys, time
from pathlib import Path
from evsteer.common import die_with_launcher, parallel_map

def job(path):
    time.sleep(0.5)
    Path(path).write_text("done")

if __name__ == "__main__":
    die_with_launcher()
    parallel_map(job, [f"{sys.argv[1]}/rec{i}.hdf5" for i in range(40)], 2)
"""
RUN_CHILD = (
    "import os, sys; from evsteer.cli.reproduce import run_child; sys.exit(run_child(sys.argv[1:], {**os.environ}))"
)


def test_run_child_and_its_workers_die_with_a_killed_parent(tmp_path):
    """run_child, as evsteer-reproduce uses it, with a stand-in training child that writes files from a pool."""
    (tmp_path / "child.py").write_text(STAND_IN)
    with subreaper() as adopted:
        proc = start(
            [sys.executable, "-c", RUN_CHILD, sys.executable, str(tmp_path / "child.py"), str(tmp_path)], tmp_path
        )
        wait_for(lambda: recordings(tmp_path), 120, "the stand-in child's pool at work")
        assert len([pid for pid in descendants(proc.pid) if SPAWNED in command_line(pid)]) == 2
        kill_and_expect_no_survivor(proc, adopted)
        written = recordings(tmp_path)
        time.sleep(2.0)  # four jobs' time
    assert recordings(tmp_path) == written and len(written) < 40


@pytest.mark.slow  # 35-120 s on 2 cores, by their load: the stand-in above checks run_child in CI
def test_reproduce_child_and_its_workers_die_with_a_killed_reproduce(tmp_path):
    # three short day_sun recordings, so that the training child generates them with a pool of two workers
    args = [sys.executable, "-m", "evsteer.cli.reproduce", "table1", "preset=smoke", f"paths.root_dir={tmp_path}"]
    args += ["dataset.sizes.smoke.seconds=1.0", "dataset.sizes.smoke.recordings_per_subset=3", "dataset.n_jobs=2"]
    with subreaper() as adopted:
        proc = start(args, tmp_path)
        trainer = wait_for(
            lambda: [p for p in children_of(proc.pid) if "evsteer.training.train" in command_line(p)],
            180,
            "the training child",
        )
        root = tmp_path / "data" / "synthetic" / "smoke"
        wait_for(lambda: recordings(root), 180, "a first recording (the training child's pool at work)")
        assert len([pid for pid in descendants(trainer[0]) if SPAWNED in command_line(pid)]) == 2
        kill_and_expect_no_survivor(proc, adopted)
        written = recordings(root)
        time.sleep(6.0)
    assert recordings(root) == written and len(written) < 3


def test_a_process_whose_parent_died_before_the_signal_was_set_exits():
    """The race die_with_parent closes: a worker whose parent is gone before the signal is set would never get it.
    Here the expected parent is a pid that is not the process's parent, as after a reparenting."""
    code = "from evsteer.common import die_with_parent; die_with_parent({}); print('alive')"
    gone = subprocess.run([sys.executable, "-c", code.format(1)], capture_output=True, text=True, timeout=60)
    assert (gone.returncode, gone.stdout) == (1, "")
    kept = subprocess.run([sys.executable, "-c", code.format(os.getpid())], capture_output=True, text=True, timeout=60)
    assert (kept.returncode, kept.stdout) == (0, "alive\n")
