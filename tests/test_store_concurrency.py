"""The local SQLite store under parallel writers: real processes started at once write one ``mlflow.db`` the way runs
do, with a reader beside them, and no call fails, no metric is lost, every run ends complete (the measurement itself
is ``benchmarks/bench_store.py``, whose writers these are)."""

from __future__ import annotations

import sqlite3
import sys
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCHMARKS))

import bench_store  # noqa: E402


def test_three_writers_and_a_reader_at_once_lose_nothing(tmp_path):
    template = bench_store.template_store(tmp_path)  # as a run creates it: store.create_store
    with sqlite3.connect(template) as db:
        assert db.execute("PRAGMA journal_mode").fetchone()[0] == "delete"  # WAL: only on one machine
    outcome = bench_store.measure(writers=3, runs=2, steps=20, template=template, readers=1)
    assert (outcome.locked, outcome.other_errors) == (0, 0)
    assert outcome.metrics_found == outcome.metrics_expected == 3 * 2 * 20 * len(bench_store.METRIC_KEYS)
    assert outcome.runs_complete == outcome.runs_expected == 6
    assert outcome.reads > 0  # the reader read while they wrote (until the last writer was done)
