"""Mechanics every layer shares: the sensor geometry, one ``n_jobs`` rule with a parallel map, atomic writes, the
locks that make a shared product once, and stable hashes. It imports nothing else of the package, so any module may
use it."""

from __future__ import annotations

import ctypes
import errno
import hashlib
import json
import logging
import math
import multiprocessing
import os
import re
import secrets
import shutil
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, MutableMapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any, TypeVar

import psutil
from filelock import FileLock, Timeout
from tqdm import tqdm

SENSOR_HEIGHT = 260  # DAVIS346: pixel rows ...
SENSOR_WIDTH = 346  # ... and columns, for APS frames and DVS events alike
LOG_BAR_INTERVAL_S = 30.0  # tqdm's mininterval where stderr is no terminal (a log file): a bar line at most this often
PR_SET_PDEATHSIG = 1  # prctl option (linux/prctl.h): the signal this process gets when its parent thread exits
PARENT_POLL_S = 1.0  # where there is no prctl: how often a worker looks whether its parent is still there
LAUNCHER_PID = "EVSTEER_LAUNCHER_PID"  # the pid of the process a child dies with (die_with_launcher)
LOCKS_DIR = ".locks"  # the folder, beside the products, of the locks that ``make_once`` takes
LOCK_TIMEOUT = "EVSTEER_LOCK_TIMEOUT_S"  # seconds a job waits for another job's product; unset: as long as it takes
NO_SPACE_CHECK = "EVSTEER_NO_SPACE_CHECK"  # =1: start even where the disk seems to lack the bytes a job will write
START_TIME_SLACK_S = 2.0  # process start times are only as exact as the boot time the kernel gives (whole seconds)
# the writer's pid in a ``temporary_path`` name, or in the ``<name>.tmp<pid>`` of the cache writer before it
WRITER_PID = re.compile(r"\.(\d+)-[0-9a-f]+(?:@([0-9a-f]{8}))?\.tmp|\.tmp(\d+)$")

log = logging.getLogger(__name__)

Job = TypeVar("Job")
Result = TypeVar("Result")
Item = TypeVar("Item")


def resolve_n_jobs(value: int | str, what: str = "n_jobs") -> int:
    """Worker processes for ``value``: a positive count as given, -1 for all cores (``os.cpu_count()``)."""
    try:
        n = int(value)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a whole number (>= 1, or -1 for all cores), got {value!r}") from None
    if n == -1:
        return os.cpu_count() or 1
    if n < 1:
        raise ValueError(f"{what} must be >= 1, or -1 for all cores, got {value!r}")
    return n


class DiskSpaceError(OSError):
    """A job would write more than its folder's file system has free; raised before it starts."""


def format_bytes(n: float) -> str:
    """``850 MB``, ``1.2 GB`` (decimal units, as ``df -H``)."""
    return f"{n / 1e9:.1f} GB" if n >= 1e9 else f"{n / 1e6:.0f} MB"


def _existing(folder: Path) -> Path:
    """``folder``, or its nearest ancestor that exists (the file system it will be on)."""
    folder = folder.absolute()
    while not folder.exists():
        folder = folder.parent
    return folder


def check_free_space(needs: Mapping[str | os.PathLike, int], what: str, override: str = f"{NO_SPACE_CHECK}=1") -> None:
    """Raise ``DiskSpaceError`` (one line: the need, the free space, the folders, the way out) when the bytes that
    ``what`` will write into the folders of ``needs`` (folder -> bytes) exceed what their file system has free (the
    folders on one file system are summed), unless ``EVSTEER_NO_SPACE_CHECK=1``."""
    if os.environ.get(NO_SPACE_CHECK) == "1":
        return
    devices: dict[int, list[tuple[Path, int]]] = {}
    for folder, needed in needs.items():
        if needed > 0:
            devices.setdefault(_existing(Path(folder)).stat().st_dev, []).append((Path(folder), needed))
    for items in devices.values():
        needed, free = sum(n for _, n in items), shutil.disk_usage(_existing(items[0][0])).free
        if free < needed:
            where = " and ".join(str(folder) for folder, _ in items)
            raise DiskSpaceError(
                f"{what} needs about {format_bytes(needed)} in {where}, which has {format_bytes(free)} free: free "
                f"some space (evsteer-clean --dry-run lists what can be regenerated), write elsewhere, or use "
                f"{override} to start anyway"
            )


def _parent_death_signal() -> Callable[[], bool]:
    """A function that asks the kernel to SIGKILL the calling process when its parent thread exits (Linux's
    ``prctl(PR_SET_PDEATHSIG)``) and returns whether it could; elsewhere one that does nothing and returns False."""
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (AttributeError, OSError):  # no prctl: not Linux
        return lambda: False
    return lambda: prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0


# Looked up once, at import, so that a child between fork and exec (a ``preexec_fn``) only calls it.
set_parent_death_signal = _parent_death_signal()


def die_with_parent(parent_pid: int, watch: bool = True) -> None:
    """Make this process die when ``parent_pid``, its parent, does, even by SIGKILL (which lets no parent clean up).

    On Linux the kernel kills it; a parent that died before the signal was set is caught by the check that follows
    (the process has then been reparented). Elsewhere, with ``watch``, a daemon thread polls the parent's pid."""
    if set_parent_death_signal():
        if os.getppid() != parent_pid:
            os._exit(1)
        return
    if not watch:
        return

    def poll_parent() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=poll_parent, name="die-with-parent", daemon=True).start()


def die_with_launcher(environ: MutableMapping[str, str] = os.environ) -> None:
    """``die_with_parent`` for a process started by ``launch_dying_with_me``'s environment: the launcher's pid comes
    in ``LAUNCHER_PID`` (taken out, so that this process's own children are not misled). The child sets the signal
    itself, as a first step: a ``preexec_fn`` would run between fork and exec in a parent whose other threads (torch,
    MLflow) may hold locks, which Python's docs warn can deadlock."""
    pid = environ.pop(LAUNCHER_PID, None)
    if pid is not None:
        die_with_parent(int(pid))


def launch_dying_with_me(environ: Mapping[str, str]) -> dict[str, str]:
    """``environ`` for a child that calls ``die_with_launcher`` first: it then dies with this process."""
    return {**environ, LAUNCHER_PID: str(os.getpid())}


def set_environ(name: str, value: str) -> Callable[[], None]:
    """Set ``os.environ[name]`` to ``value`` for a while: the function returned puts back what was there before, or
    unsets it (a Hydra callback sets a variable for a sweep's jobs, and a later sweep in the process must not see
    it)."""
    previous = os.environ.get(name)
    os.environ[name] = value

    def restore() -> None:
        if previous is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = previous

    return restore


def parallel_map(
    fn: Callable[[Job], Result], jobs: Sequence[Job], n_jobs: int | str = 1, desc: str = "", unit: str = "job"
) -> list[Result]:
    """``[fn(job) for job in jobs]`` in up to ``n_jobs`` spawned processes (-1: all cores), with a progress bar.

    Spawned, not forked, so that no HDF5 handle or thread state of the caller is shared with a worker. The workers
    die with this process, even if it is killed, so none goes on writing unowned (one still starting, importing the
    caller's main module, exits as soon as it has started, before it takes a job). The results come in the order
    of ``jobs``; the first failure cancels the jobs not yet started and is raised.
    """
    n_jobs = min(resolve_n_jobs(n_jobs), max(len(jobs), 1))
    interval = 0.1 if sys.stderr.isatty() else LOG_BAR_INTERVAL_S  # 0.1: tqdm's default
    with tqdm(total=len(jobs), desc=desc, unit=unit, mininterval=interval) as bar:
        if n_jobs == 1:
            results = []
            for job in jobs:
                results.append(fn(job))
                bar.update()
            return results
        # The parent-death signal fires when the thread that started a worker exits: the pool starts its spawned
        # workers in submit(), in this thread, which waits below until they are done.
        pool = ProcessPoolExecutor(
            n_jobs,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=die_with_parent,
            initargs=(os.getpid(),),
        )
        try:
            futures = [pool.submit(fn, job) for job in jobs]
            for future in as_completed(futures):
                future.result()
                bar.update()
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        pool.shutdown(wait=True)
        return [future.result() for future in futures]


def host_tag() -> str:
    """8 hex digits naming this host in temporary names, so that a folder shared between hosts tells whose pid a
    temporary carries."""
    return hashlib.sha256(socket.gethostname().encode()).hexdigest()[:8]


def temporary_path(path: str | os.PathLike) -> Path:
    """A hidden name beside ``path``, unique to this process and call, naming its pid and host and ending like
    ``path`` (so that writers that go by the suffix still work), e.g. ``.rec1.1234-9f2c6a01@5e0c8b1d.tmp.hdf5``
    for ``rec1.hdf5``."""
    path = Path(path)
    return path.with_name(f".{path.stem}.{os.getpid()}-{secrets.token_hex(4)}@{host_tag()}.tmp{path.suffix}")


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path to write ``path`` under; it is renamed to ``path`` when the block ends without an
    error, and removed otherwise, so that a reader never sees a partly written file under the final name."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_path(path)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def stable_hash(material: Any) -> str:
    """16 hex digits of the SHA-256 of ``material`` as canonical JSON (sorted keys; non-JSON values as ``str``):
    equal for equal content, whatever the key order or the process."""
    return hashlib.sha256(json.dumps(material, sort_keys=True, default=str).encode()).hexdigest()[:16]


def leftover_temporaries(folder: str | os.PathLike, pattern: str = "*", recursive: bool = False) -> list[Path]:
    """The temporary files of writers in ``folder`` (and below it, if ``recursive``) whose names match ``pattern``:
    ``atomic_path``'s, and the ``<name>.tmp<pid>`` of earlier cache writers (a killed process cannot remove its
    own); whether their writer is gone is ``writer_gone``'s question."""
    folder = Path(folder)
    glob = folder.rglob if recursive else folder.glob
    found = {*glob(f".{pattern}.tmp*"), *glob(f"{pattern}.tmp[0-9]*")}
    return sorted(path for path in found if path.is_file())


def process_start_time(pid: int) -> float | None:
    """When process ``pid`` started (seconds since the epoch, as exact as ``START_TIME_SLACK_S``), ``None`` when no
    live process has that pid (a zombie is not live), and ``inf`` when it cannot be looked at: a caller that must not
    harm a live process takes that as "alive and unknown"."""
    try:
        process = psutil.Process(pid)
        return None if process.status() == psutil.STATUS_ZOMBIE else process.create_time()
    except psutil.NoSuchProcess:
        return None
    except psutil.AccessDenied:
        return math.inf


def writer_gone(temporary: Path) -> bool:
    """Whether the process named in ``temporary``'s name can no longer be writing it: no process has its pid, it
    is a zombie, or the pid now belongs to a process started after the file was last written (the pid was reused).
    A name without a pid, one written on another host (a shared folder), or a writer that cannot be looked at counts
    as alive: when in doubt, keep the file. Names of earlier versions carry no host: they are taken as this host's."""
    match = WRITER_PID.search(temporary.name)
    if match is None or match.group(2) not in (None, host_tag()):
        return False
    started = process_start_time(int(match.group(1) or match.group(3)))
    if started is None:
        return True
    try:
        written = temporary.stat().st_mtime
    except FileNotFoundError:
        return False
    return math.isfinite(started) and started > written + START_TIME_SLACK_S


def remove_stale_temporaries(folder: str | os.PathLike, pattern: str = "*") -> list[Path]:
    """Remove the temporaries in ``folder`` (those of ``pattern``) whose writer is gone, as a writer does before it
    starts there, and return them (those named ``<name>.tmp<pid>`` by earlier versions too); a live writer's
    temporary is kept, and so is one written on another host, whose processes this host cannot see."""
    removed = [tmp for tmp in leftover_temporaries(folder, pattern) if writer_gone(tmp)]
    for tmp in removed:
        tmp.unlink(missing_ok=True)
    if removed:
        log.info("removed %d temporary file(s) of killed writers in %s", len(removed), folder)
    return removed


class LockTimeoutError(TimeoutError):
    """A job waited ``EVSTEER_LOCK_TIMEOUT_S`` in vain for another job's product or table cell; the message names
    the lock."""


class EnvSettingError(ValueError):
    """An ``EVSTEER_*`` environment variable holds a value that evsteer cannot use; the message names the variable,
    the value and the fix."""


def lock_path(product: str | os.PathLike) -> Path:
    """The lock file of ``product``: ``<folder>/.locks/<name>.lock``, out of the way of globs for the products
    and of the temporaries' names, and in the product's own folder (so on its file system)."""
    product = Path(product)
    return product.parent / LOCKS_DIR / f"{product.name}.lock"


def lock_timeout() -> float:
    """Seconds to wait for a lock (``EVSTEER_LOCK_TIMEOUT_S``; -1, the default, waits as long as it takes)."""
    value = os.environ.get(LOCK_TIMEOUT, "-1")
    try:
        return float(value)
    except ValueError:
        raise EnvSettingError(
            f"{LOCK_TIMEOUT}={value!r}: not a number of seconds (unset it to wait as long as it takes)"
        ) from None


def file_lock(path: str | os.PathLike) -> FileLock:
    """A lock at ``path`` (not yet taken; its folder made): an ``fcntl.flock`` lock, which the kernel releases when
    its holder dies, however. No soft fallback where the file system lacks flock: a lock file that outlives a killed
    holder would block every later job, so such a file system is an error (``take_if_free``, ``wait_for``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return FileLock(path, fallback_to_soft=False)


def product_lock(product: str | os.PathLike) -> FileLock:
    """The lock of ``product`` (``lock_path``), not yet taken (``file_lock``)."""
    return file_lock(lock_path(product))


class LockUnsupportedError(OSError):
    """The file system of a lock file has no working ``flock`` (NFS mounted ``nolock`` or without lockd, Lustre
    without ``-o flock``); the message names the lock file and the way out."""


NO_FLOCK = {errno.ENOSYS, errno.ENOLCK, errno.EOPNOTSUPP}  # flock(2) on a file system that has none
DATA_FOLDERS = "paths.data_dir and preparation.cache_dir"  # the folders of the products' locks (``product_lock``)


@contextmanager
def _flock_explained(lock: FileLock, folders: str) -> Iterator[None]:
    """Turn the error of a file system without ``flock`` into one line that names the lock file and the fix: mount
    it with locking, or move ``folders`` (the config keys of the lock's folder) to a file system that locks."""
    try:
        yield
    except OSError as exc:
        if exc.errno not in NO_FLOCK:
            raise
        raise LockUnsupportedError(
            exc.errno,
            f"{lock.lock_file}: the file system does not lock files ({os.strerror(exc.errno)}), and parallel jobs "
            f"need its locks to make each shared file once and train each table cell once: mount it with locking "
            f"(NFSv4, or NFSv3 with lockd; Lustre with -o flock), or put {folders} on one that locks",
        ) from None


def take_if_free(lock: FileLock, folders: str = DATA_FOLDERS) -> bool:
    """Take ``lock`` if no job holds it; ``folders``: the config keys that place it, for the error of a file system
    without locks."""
    try:
        with _flock_explained(lock, folders):
            lock.acquire(blocking=False)
    except Timeout:
        return False
    return True


def wait_for(lock: FileLock, held: str, folders: str = DATA_FOLDERS) -> None:
    """Take ``lock``, waiting for the job that holds it at most ``EVSTEER_LOCK_TIMEOUT_S``; ``held`` names what
    that job holds (for the error when the wait runs out), ``folders`` as for ``take_if_free``."""
    timeout = lock_timeout()
    try:
        with _flock_explained(lock, folders):
            lock.acquire(timeout=timeout)
    except Timeout:
        raise LockTimeoutError(
            f"{lock.lock_file}: another job held {held} for more than {LOCK_TIMEOUT}={timeout:g} s; "
            f"if that job is stuck, stop it (its lock is released when it ends), or raise {LOCK_TIMEOUT}"
        ) from None


def acquire(lock: FileLock, product: str | os.PathLike) -> None:
    """Take ``lock`` of ``product``, saying so in the log when another job holds it and the wait begins."""
    if take_if_free(lock):
        return
    log.info("waiting for %s: another job is making it (lock %s)", product, lock.lock_file)
    wait_for(lock, f"the lock of {product}")


def lock_is_free(lock_file: str | os.PathLike) -> bool:
    """Whether no job holds ``lock_file`` now (it is taken and given back at once to find out)."""
    lock = FileLock(lock_file, fallback_to_soft=False)
    if not take_if_free(lock):
        return False
    lock.release()
    return True


def remove_lock_if_free(lock_file: str | os.PathLike) -> bool:
    """Remove ``lock_file`` unless a job holds it; removed while held here, so that no job takes it meanwhile (a job
    that was about to take it finds the file unlinked, and filelock opens it again)."""
    lock = FileLock(lock_file, fallback_to_soft=False)
    if not take_if_free(lock):
        return False
    try:
        Path(lock_file).unlink(missing_ok=True)
    finally:
        lock.release()
    return True


@contextmanager
def locked(product: str | os.PathLike) -> Iterator[None]:
    """Hold the lock of ``product`` for the block (waiting for another job's hold to end)."""
    lock = product_lock(product)
    acquire(lock, product)
    try:
        yield
    finally:
        lock.release()


def make_once(
    items: Sequence[Item],
    product: Callable[[Item], Path],
    missing: Callable[[Sequence[Item]], list[Item]],
    make: Callable[[list[Item]], Result],
) -> list[Result]:
    """Make the products of ``items`` that are ``missing``, each once however many jobs want it at the same time.

    Each product has a lock (``lock_path``). This job takes the free ones at once, asks ``missing`` again under
    them (another job may have made one since the caller looked) and makes those in one ``make`` call, so that
    ``make`` may run them in parallel; then it waits for the products other jobs hold, in the order of their lock
    paths (two jobs never wait for each other), and makes what their holders left missing (a holder that failed or
    died: the kernel releases its locks). Only ``make`` may take another lock, one that nothing holds while it
    waits (the manifest's). Returns the results of the ``make`` calls that ran (none, one or two)."""
    locks = [product_lock(product(item)) for item in items]
    taken = [take_if_free(lock) for lock in locks]
    results = []
    try:
        results += _make_missing([item for item, got in zip(items, taken) if got], missing, make)
    finally:
        for lock, got in zip(locks, taken):
            if got:
                lock.release()
    busy = sorted(
        ((item, lock) for item, lock, got in zip(items, locks, taken) if not got), key=lambda pair: pair[1].lock_file
    )
    with ExitStack() as held:
        for item, lock in busy:
            acquire(lock, product(item))
            held.callback(lock.release)
        results += _make_missing([item for item, _ in busy], missing, make)
    return results


def _make_missing(items: list[Item], missing: Callable[[Sequence[Item]], list[Item]], make: Callable) -> list:
    todo = missing(items) if items else []
    return [make(todo)] if todo else []
