"""SIGTERM and SIGINT end a run as killed: the process exits with 128 + the signal number, as shells report a job
killed by a signal, so that a scheduler never records a stopped run as a success.

Lightning has its own SIGTERM handler while a ``Trainer`` call runs: it calls the handler it found (ours) and stops
the loops at the next batch with ``SIGTERMException``, a ``SystemExit`` with exit code 0. ``StopOnSignals`` keeps
that graceful stop and only turns its outcome into ``Killed``; outside a ``Trainer`` call it raises ``Killed`` at
once.
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Callable
from types import FrameType, TracebackType
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from evsteer.common import LAUNCHER_PID, die_with_launcher, set_environ

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


class Killed(SystemExit):
    """The run was stopped by a signal; exits the process with 128 + the signal number (143 for SIGTERM)."""

    def __init__(self, signum: int) -> None:
        super().__init__(128 + signum)
        self.signum = signum

    def __str__(self) -> str:
        return f"stopped by {signal.Signals(self.signum).name}"


class StopOnSignals:
    """Context manager for one run: SIGTERM and SIGINT raise ``Killed`` (SIGTERM at Lightning's next batch boundary
    inside a ``Trainer`` call), and ``killed()`` says whether one came. A signal that the parent process set to be
    ignored (a background job's SIGINT) stays ignored; the previous handlers come back on exit."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, object] = {}
        self._handler = self._handle  # one bound method, so that it can be recognised by identity

    def __enter__(self) -> StopOnSignals:
        if threading.current_thread() is threading.main_thread():
            for signum in STOP_SIGNALS:
                if signal.getsignal(signum) is not signal.SIG_IGN:
                    self._previous[signum] = signal.signal(signum, self._handler)
        return self

    def __exit__(self, kind: type | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous.clear()

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        self.signum = signum
        if signum == signal.SIGTERM and signal.getsignal(signum) is not self._handler:
            return  # Lightning's handler called ours: its loops stop at the next batch
        raise Killed(signum)

    def killed(self) -> Killed | None:
        """``Killed`` for the signal that came, if one did (to raise in place of Lightning's ``SIGTERMException``)."""
        return Killed(self.signum) if self.signum is not None else None

    def check(self) -> None:
        """Raise ``Killed`` if a signal came during a ``Trainer`` call too late for Lightning to stop it."""
        killed = self.killed()
        if killed is not None:
            raise killed


class DieWithSweep(Callback):
    """Hydra callback: a job that a launcher runs in a child process of the sweep's own (joblib's workers) dies with
    the sweep's process, even by SIGKILL, so that a stopped sweep (``evsteer-reproduce`` stops its sweep process)
    leaves no job training unowned. Jobs whose parent is another process (a SLURM step, a Ray worker, submitit's
    local controller) are left to their scheduler. The sweep's pid is in ``EVSTEER_LAUNCHER_PID`` while it runs."""

    def __init__(self) -> None:
        self._restore_pid: Callable[[], None] = lambda: None

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        self._restore_pid = set_environ(LAUNCHER_PID, str(os.getpid()))

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        self._restore_pid()

    def on_job_start(self, config: DictConfig, **kwargs: Any) -> None:
        if os.environ.get(LAUNCHER_PID) == str(os.getppid()):
            die_with_launcher()
