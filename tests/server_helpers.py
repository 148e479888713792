"""For the tests that start real servers on 127.0.0.1 (an MLflow server, a Ray head): free ports, and stopping a
server with everything it started."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import time
from contextlib import suppress


def free_ports(n: int) -> list[int]:
    """``n`` distinct ports free on 127.0.0.1 now (all bound at once, so the kernel gives different ones)."""
    sockets = [socket.socket() for _ in range(n)]
    for s in sockets:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in sockets]
    for s in sockets:
        s.close()
    return ports


def stop_group(process: subprocess.Popen, timeout_s: float = 60.0, grace_s: float = 10.0) -> None:
    """Stop ``process``, started with ``start_new_session=True``, and its process group: SIGTERM to the process alone
    (``ray start --block`` then stops the Ray processes it started, in order: a SIGTERM to all of them at once leaves
    it waiting for the gone GCS), SIGKILL after ``timeout_s``; then ``grace_s`` for the rest of the group to end,
    and SIGKILL to what is left of it (a worker left behind, also by a server that exited by itself)."""
    process.terminate()
    try:
        process.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
    deadline = time.monotonic() + grace_s
    while time.monotonic() < deadline:
        try:
            os.killpg(process.pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.5)
    with suppress(ProcessLookupError):
        os.killpg(process.pid, signal.SIGKILL)
