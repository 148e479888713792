"""The local SQLite store under parallel writers: real processes started at once write one ``mlflow.db`` the way runs
do, with a reader beside them, and no call fails, no metric is lost, every run ends complete (the measurement itself
is ``benchmarks/bench_store.py``, whose writers these are)."""

from __future__ import annotations

import sqlite3
import sys
from pathlib import Path

import sqlalchemy as sql
from mlflow.store.tracking.sqlalchemy_store import SqlAlchemyStore

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCHMARKS))

import bench_store  # noqa: E402

MIN_BUSY_TIMEOUT_MS = 10_000  # above the 5 s that Python's sqlite3 gives a connection anyway, without the PRAGMA


def test_three_writers_and_a_reader_at_once_lose_nothing(tmp_path):
    template = bench_store.template_store(tmp_path)  # as a run creates it: store.create_store
    with sqlite3.connect(template) as db:
        assert db.execute("PRAGMA journal_mode").fetchone()[0] == "delete"  # WAL: only on one machine
    outcome = bench_store.measure(writers=3, runs=2, steps=20, template=template, readers=1)
    assert (outcome.locked, outcome.other_errors) == (0, 0)
    assert outcome.metrics_found == outcome.metrics_expected == 3 * 2 * 20 * len(bench_store.METRIC_KEYS)
    assert outcome.runs_complete == outcome.runs_expected == 6
    assert outcome.reads > 0  # the reader read while they wrote (until the last writer was done)


def test_mlflow_makes_each_sqlite_session_wait_for_a_busy_database(tmp_path):
    """The store relies on MLflow's own ``PRAGMA busy_timeout`` (20 s in mlflow/store/db/utils.py) for writers that
    meet: an MLflow that dropped it would leave sqlite3's 5 s, and parallel jobs whose writes queue longer would fail
    with "database is locked"."""
    template = bench_store.template_store(tmp_path)
    store = SqlAlchemyStore(f"sqlite:///{template}", str(tmp_path / "artifacts"))
    with store.ManagedSessionMaker() as session:
        busy_timeout_ms = session.execute(sql.text("PRAGMA busy_timeout")).scalar()
    store.engine.dispose()
    assert busy_timeout_ms >= MIN_BUSY_TIMEOUT_MS
