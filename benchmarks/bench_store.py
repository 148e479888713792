"""The local SQLite store under parallel writers: 1 to 4 real processes write one ``mlflow.db`` at once, each the
way a run does (``ensure_experiment``, the dead-run sweep, ``MLFlowLogger``'s run with its tags, a params batch, one
metrics batch per step, a late tag, ``set_terminated``), with reader processes beside them (``evsteer-table``,
``mlflow ui``), in each journal mode, against 1 writer in the same mode (the baseline).

Counted: calls that failed with ``database is locked`` (or any other error), metric values missing when the runs are
read back, runs not FINISHED with all their params, and writes per second over all writers (with no training between
writes, far more than real runs write). Target: every metric kept (100 %) with any number of writers.

MLflow opens every SQLite session with ``PRAGMA busy_timeout = 20000`` (``mlflow.store.db.utils``), so a writer
waits up to 20 s for another's lock instead of failing; this measures whether that suffices in each journal mode.

    python benchmarks/bench_store.py [--writers 1 2 3 4] [--runs 3] [--steps 40] [--readers 1] [--modes delete wal]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sqlite3
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mlflow.tracking import MlflowClient
from pytorch_lightning.loggers import MLFlowLogger
from report import Figures, json_argument, print_machine

from evsteer.training.store import create_store
from evsteer.training.tracking import ensure_experiment, mark_dead_runs_killed, process_tags

HERE = Path(__file__).resolve()
EXPERIMENT = "bench_store"
METRIC_KEYS = ("train/loss", "train/rmse_deg", "val/loss", "val/rmse_deg")
N_PARAMS = 150  # about what ``tracking.flat_params`` logs for a smoke run
TIMEOUT_S = 600


@dataclass
class Outcome:
    """What N writers (and the readers beside them) did to one store: failed calls, the metric values and runs
    checked when read back, calls made, and the writers' seconds."""

    writers: int
    readers: int
    locked: int
    other_errors: int
    metrics_expected: int
    metrics_found: int
    runs_expected: int
    runs_complete: int
    writes: int
    reads: int  # by the readers
    seconds: float  # from the first writer's start to the last one's end, process starts left out

    @property
    def metrics_lost(self) -> int:
        return self.metrics_expected - self.metrics_found


class Attempts:
    """Counts the store calls of one process and those that failed, by kind; a failure is printed and counted,
    never retried here (the store must take every call), and the process goes on."""

    def __init__(self, name: str) -> None:
        self.name, self.counts = name, {"locked": 0, "other_errors": 0, "writes": 0, "reads": 0}

    def __call__(self, kind: str, call: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        self.counts[kind] += 1
        try:
            return call(*args, **kwargs)
        except Exception as exc:  # noqa: BLE001 - counted, not hidden: the figure is how many fail
            self.counts["locked" if "database is locked" in str(exc) else "other_errors"] += 1
            print(f"{self.name}: {type(exc).__name__}: {str(exc).splitlines()[0][:200]}", file=sys.stderr, flush=True)
            return None


def start_together(barrier: Path, name: str, processes: int) -> float:
    """Wait until all ``processes`` have imported what they need, so that they hit the store at once."""
    (barrier / f"ready-{name}").touch()
    deadline = time.monotonic() + TIMEOUT_S
    while len(list(barrier.glob("ready-*"))) < processes:
        if time.monotonic() > deadline:
            sys.exit(f"{name}: the other processes never came")
        time.sleep(0.001)
    return time.time()


def write_runs(tracking_uri: str, name: str, barrier: Path, processes: int, runs: int, steps: int) -> dict[str, Any]:
    """One writer process: make ``runs`` runs the way ``train`` does (its experiment, the dead-run sweep, the
    logger's run with its tags, a params batch, a metrics batch per step, a late tag, the end status)."""
    attempt = Attempts(name)
    started = start_together(barrier, name, processes)
    try:
        write_each_run(attempt, tracking_uri, name, barrier, runs, steps)
    finally:
        (barrier / f"done-{name}").touch()  # the readers stop once every writer is done, or has died
    return {**attempt.counts, "start": started, "end": time.time()}


def write_each_run(attempt: Attempts, tracking_uri: str, name: str, barrier: Path, runs: int, steps: int) -> None:
    """The runs of one writer, each call through ``attempt``."""
    for run in range(runs):
        experiment_id = attempt("writes", ensure_experiment, tracking_uri, EXPERIMENT, str(barrier / "artifacts"))
        attempt("reads", mark_dead_runs_killed, MlflowClient(tracking_uri=tracking_uri), experiment_id)
        tags = {"writer": name, "run": str(run), **process_tags()}
        logger = MLFlowLogger(EXPERIMENT, run_name=f"{name}-{run}", tracking_uri=tracking_uri, tags=tags)
        run_id = attempt("writes", getattr, logger, "run_id")  # MLFlowLogger creates its run on first use
        if run_id is None:
            continue
        attempt("writes", logger.log_hyperparams, {f"group{i // 10}.key{i}": i for i in range(N_PARAMS)})
        for step in range(steps):
            attempt("writes", logger.log_metrics, {key: step + 0.5 for key in METRIC_KEYS}, step)
        attempt("writes", logger.experiment.set_tag, run_id, "init_effective", "random")
        attempt("writes", logger.experiment.set_terminated, run_id, "FINISHED")


def read_runs(tracking_uri: str, name: str, barrier: Path, processes: int, writers: int) -> dict[str, Any]:
    """One reader process, as ``evsteer-table``, ``mlflow ui`` or a sweep's resume check: search the runs and read
    a metric's history, again and again, until every writer is done."""
    attempt, client = Attempts(name), MlflowClient(tracking_uri=tracking_uri)
    started = start_together(barrier, name, processes)
    deadline = time.monotonic() + TIMEOUT_S
    while len(list(barrier.glob("done-*"))) < writers and time.monotonic() < deadline:
        experiment = attempt("reads", client.get_experiment_by_name, EXPERIMENT)
        runs = attempt("reads", client.search_runs, [experiment.experiment_id]) if experiment else None
        for run in (runs or [])[:2]:
            attempt("reads", client.get_metric_history, run.info.run_id, METRIC_KEYS[0])
    return {**attempt.counts, "start": started, "end": time.time()}


def read_back(tracking_uri: str, steps: int) -> tuple[int, int]:
    """Metric values found, and runs complete (FINISHED, every param, the late tag), reading the store afresh."""
    client = MlflowClient(tracking_uri=tracking_uri)
    experiment = client.get_experiment_by_name(EXPERIMENT)
    found = complete = 0
    for run in client.search_runs([experiment.experiment_id], max_results=10_000):
        values = sum(len(client.get_metric_history(run.info.run_id, key)) for key in METRIC_KEYS)
        found += values
        complete += (
            run.info.status == "FINISHED"
            and len(run.data.params) == N_PARAMS
            and run.data.tags.get("init_effective") == "random"
            and values == steps * len(METRIC_KEYS)
        )
    return found, complete


def template_store(folder: Path) -> Path:
    """A store made as a run makes it (``store.create_store``), to copy for each measurement (its schema takes
    seconds to build)."""
    create_store(f"sqlite:///{folder / 'mlflow.db'}")
    return folder / "mlflow.db"


def fresh_store(template: Path, folder: Path, mode: str) -> str:
    """A copy of ``template`` in ``folder``, switched to journal ``mode`` unless that is ``as-created``."""
    shutil.copyfile(template, folder / "mlflow.db")
    if mode != "as-created":
        with sqlite3.connect(folder / "mlflow.db") as db:
            db.execute(f"PRAGMA journal_mode={mode}")
    return f"sqlite:///{folder / 'mlflow.db'}"


def measure(writers: int, runs: int, steps: int, template: Path, mode: str = "as-created", readers: int = 0) -> Outcome:
    """``writers`` and ``readers`` real processes started at once on a fresh copy of ``template``; what the writers
    did to it, and the failed calls of both."""
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        uri = fresh_store(template, folder, mode)
        common = [uri, str(folder), str(writers + readers), str(writers), str(runs), str(steps)]
        roles = [("write", f"w{i}") for i in range(writers)] + [("read", f"r{i}") for i in range(readers)]
        jobs = [
            subprocess.Popen(
                [sys.executable, str(HERE), "--worker", role, *common, name], stdout=subprocess.PIPE, text=True
            )
            for role, name in roles
        ]
        outputs = [job.communicate(timeout=TIMEOUT_S)[0] for job in jobs]
        for job in jobs:
            if job.returncode != 0:
                raise SystemExit(f"a store process died (exit {job.returncode})")
        counts = [json.loads(out.splitlines()[-1]) for out in outputs]
        found, complete = read_back(uri, steps)
    written = counts[:writers]
    return Outcome(
        writers,
        readers,
        sum(c["locked"] for c in counts),
        sum(c["other_errors"] for c in counts),
        writers * runs * steps * len(METRIC_KEYS),
        found,
        writers * runs,
        complete,
        sum(c["writes"] for c in written),
        sum(c["reads"] for c in counts[writers:]),
        max(c["end"] for c in written) - min(c["start"] for c in written),
    )


def journal_mode(store: Path) -> str:
    """The journal mode of a SQLite file."""
    with sqlite3.connect(store) as db:
        return db.execute("PRAGMA journal_mode").fetchone()[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--writers", type=int, nargs="+", default=[1, 2, 3, 4])
    parser.add_argument("--runs", type=int, default=3, help="runs per writer")
    parser.add_argument("--steps", type=int, default=40, help="metric batches per run")
    parser.add_argument(
        "--modes", nargs="+", default=["delete", "wal"], help="journal modes to compare (as-created: create_store's)"
    )
    parser.add_argument("--readers", type=int, default=1, help="reader processes beside the writers (0: none)")
    parser.add_argument("--worker", nargs=8, help=argparse.SUPPRESS)
    json_argument(parser)
    args = parser.parse_args()
    if args.worker:
        role, uri, folder, processes, writers, runs, steps, name = args.worker
        if role == "write":
            print(json.dumps(write_runs(uri, name, Path(folder), int(processes), int(runs), int(steps))))
        else:
            print(json.dumps(read_runs(uri, name, Path(folder), int(processes), int(writers))))
        return
    print_machine()
    with tempfile.TemporaryDirectory() as tmp:
        template = template_store(Path(tmp))
        print(f"store.create_store makes stores in journal mode {journal_mode(template)}")
        by_mode = {
            mode: [measure(n, args.runs, args.steps, template, mode, args.readers) for n in args.writers]
            for mode in args.modes
        }
    figures = Figures("bench_store")
    for mode, outcomes in by_mode.items():
        base = outcomes[0]
        print(f"journal mode {mode}: {args.runs} runs x {args.steps} steps per writer, {args.readers} readers beside")
        for o in outcomes:
            print(
                f"  {o.writers} writers: {o.locked} 'database is locked', {o.other_errors} other errors, "
                f"{o.metrics_lost} of {o.metrics_expected} metric values lost, {o.runs_complete}/{o.runs_expected} "
                f"runs complete, {o.writes / o.seconds:,.0f} writes/s, {o.reads} reads by the readers"
            )
        for o in outcomes[1:]:
            label = f"{mode}, {o.writers} writers"
            figures.add(f"{label}: 'database is locked'", o.locked, "failed calls", "1 writer", base.locked)
            figures.add(
                f"{label}: metrics kept",
                100 * o.metrics_found / o.metrics_expected,
                "%",
                f"{base.writers} writer",
                100 * base.metrics_found / base.metrics_expected,
                100,
            )
            figures.add(
                f"{label}: writes/s",
                o.writes / o.seconds,
                "writes/s",
                f"{base.writers} writer",
                base.writes / base.seconds,
            )
    figures.write(args.json)


if __name__ == "__main__":
    main()
