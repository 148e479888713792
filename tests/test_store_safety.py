"""The store and the tables are safe: a table is never written without a number, a mistyped SQLite URI creates
nothing, a fresh store survives two first runs at once, and a re-run cell has one 'unavailable' record."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
import time

import pytest
from mlflow.tracking import MlflowClient

from evsteer.cli.table import main as table_main
from evsteer.tables.aggregate import collect
from evsteer.tables.spec import load_table_spec
from evsteer.training.store import MissingStoreError, require_store, sqlite_file
from evsteer.training.tracking import record_unavailable

TABLE2_CELLS = [(m, x) for m in ("resnet18", "resnet50") for x in ("grayscale", "diff", "events")]


def add_run(client, experiment, table, row, column, sweep, seed=0, eva=None, **tags):
    """A finished run of one cell, with test metrics where ``eva`` is given."""
    tags = {"table": table, "row": row, "column": column, "seed": str(seed), "sweep_id": sweep, **tags}
    run_id = client.create_run(experiment, tags=tags).info.run_id
    if eva is not None:
        client.log_metric(run_id, "test/eva", eva)
        client.log_metric(run_id, "test/rmse_deg", 5.0)
    client.set_terminated(run_id, "FINISHED")
    time.sleep(0.002)  # distinct start times
    return run_id


@pytest.fixture(scope="module")
def empty_store(tmp_path_factory):
    """An MLflow store with its schema and no runs, made once (the schema takes seconds) and copied per store."""
    path = tmp_path_factory.mktemp("empty") / "mlflow.db"
    MlflowClient(tracking_uri=f"sqlite:///{path}").search_experiments()
    return path


@pytest.fixture
def new_store(empty_store):
    """A fresh store at ``path`` with experiment ``synthetic``: its client and the experiment id."""

    def make(path):
        shutil.copyfile(empty_store, path)
        client = MlflowClient(tracking_uri=f"sqlite:///{path}")
        return client, client.create_experiment("synthetic", artifact_location=str(path.parent / "artifacts"))

    return make


def build(uri, results, *args):
    return table_main([*args, "--tracking-uri", uri, "--results-dir", str(results)])


def snapshot(results):
    return {p.name: p.read_bytes() for p in sorted(results.rglob("*")) if p.is_file()}


@pytest.fixture
def committed(tmp_path, capsys, new_store):
    """A results folder with a full Table 2 written from its own store, and a second store with no Table 2 run
    (one finished Table 3 cell, and a Table 6 sweep whose only record says its cell was unavailable)."""
    client, experiment = new_store(tmp_path / "full.db")
    for row, column in TABLE2_CELLS:
        add_run(client, experiment, "table2", row, column, "t2", eva=0.5)
    results = tmp_path / "results"
    assert build(f"sqlite:///{tmp_path}/full.db", results, "table2") == 0
    client, experiment = new_store(tmp_path / "other.db")
    add_run(client, experiment, "table3", "resnet18", "events", "t3", eva=0.4)
    add_run(client, experiment, "table6", "resnet50_imagenet", "all", "t6", unavailable="ImageNet weights unavailable")
    capsys.readouterr()
    return results, f"sqlite:///{tmp_path}/other.db"


def test_a_table_without_a_finished_run_is_refused_and_the_committed_one_stays(committed, capsys):
    results, other = committed
    before = snapshot(results)
    for flags in ((), ("--force",)):
        assert build(other, results, "table2", *flags) == 2
        out, err = capsys.readouterr()
        assert err.splitlines() == [
            f"evsteer-table: table2: the store {other} has no finished run of table2, nothing written: make them "
            f"with evsteer-reproduce table2, or give the store that has them with --tracking-uri"
        ]
        assert out == "" and snapshot(results) == before

    assert build(other, results, "table6", "--force") == 2  # a sweep whose only cell is unavailable
    err = capsys.readouterr().err
    assert "table6: sweep t6 in" in err and "no cell with a number (unavailable: ImageNet weights" in err
    assert snapshot(results) == before


def test_all_writes_the_tables_that_have_runs_and_refuses_the_others(committed, capsys):
    results, other = committed
    table2 = snapshot(results)
    assert build(other, results, "all") == 2
    out, err = capsys.readouterr()
    refused = err.splitlines()
    assert len(refused) == 7 and all(line.startswith("evsteer-table: ") for line in refused)
    assert {line.split(":")[1].strip() for line in refused} == {
        "fusion",
        "learning_curve",
        "table1",
        "table2",
        "table4",
        "table5",
        "table6",
    }
    assert f"wrote {results / 'table3.csv'}" in out
    assert {k: v for k, v in snapshot(results).items() if k.startswith("table2")} == table2


def test_a_mistyped_sqlite_uri_is_one_line_and_creates_no_file(tmp_path):
    results = tmp_path / "results"
    results.mkdir()
    (results / "table1.md").write_text("committed")
    run = subprocess.run(
        [sys.executable, "-m", "evsteer.cli.table", "table1", "--tracking-uri", "sqlite:///mlfow_typo.db"]
        + ["--results-dir", str(results)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 2, run.stderr
    assert run.stderr.splitlines() == [
        f"evsteer-table: sqlite:///mlfow_typo.db: no MLflow store there ({tmp_path / 'mlfow_typo.db'} does not "
        "exist): check the URI for a typo, or make runs first (evsteer-train, evsteer-reproduce), which create the "
        "store"
    ]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results"]  # no database, no lock
    assert (results / "table1.md").read_text() == "committed"


def test_only_sqlite_files_are_checked(tmp_path):
    assert sqlite_file("sqlite:////abs/mlflow.db").as_posix() == "/abs/mlflow.db"
    assert sqlite_file("sqlite:///rel.db").as_posix() == "rel.db"
    assert sqlite_file("sqlite://") is None and sqlite_file("sqlite:///:memory:") is None
    assert sqlite_file("http://mlflow.example:5000") is None
    require_store("http://mlflow.example:5000")  # a server: nothing to check here
    with pytest.raises(MissingStoreError, match="no MLflow store there"):
        require_store(f"sqlite:///{tmp_path}/none.db")
    assert not (tmp_path / "none.db").exists()


# Each process waits at a barrier (a file per process and trial) until both are there, then opens the fresh store.
FIRST_RUN = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from evsteer.training.tracking import ensure_experiment

    name, folder, trials = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3])
    for trial in range(trials):
        (folder / f"ready-{trial}-{name}").touch()
        deadline = time.monotonic() + 60
        while len(list(folder.glob(f"ready-{trial}-*"))) < 2:
            if time.monotonic() > deadline:
                sys.exit(f"trial {trial}: the other process never came (did it die?)")
            time.sleep(0.001)
        db = folder / f"trial{trial}" / "mlflow.db"
        print(ensure_experiment(f"sqlite:///{db}", "synthetic", str(db.parent / "artifacts")), flush=True)
    """
)


def test_two_first_runs_on_a_fresh_store_both_succeed(tmp_path):
    trials = 3
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    jobs = [
        subprocess.Popen(
            [sys.executable, "-c", FIRST_RUN, name, str(tmp_path), str(trials)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        for name in ("a", "b")
    ]
    outputs = [job.communicate(timeout=300) for job in jobs]
    for job, (_, err) in zip(jobs, outputs):
        assert job.returncode == 0, err[-2000:]
    ids = [out.split() for out, _ in outputs]
    assert ids[0] == ids[1] and len(ids[0]) == trials  # both found the one experiment in each fresh store
    for trial in range(trials):
        client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/trial{trial}/mlflow.db")
        assert [e.name for e in client.search_experiments()] == ["synthetic", "Default"]


def test_a_rerun_of_an_unavailable_cell_updates_its_one_record(tmp_path, new_store):
    client, experiment = new_store(tmp_path / "mlflow.db")
    cell = {
        "table": "table6",
        "row": "resnet50_imagenet",
        "column": "all",
        "model": "resnet50",
        "init": "imagenet",
        "modality": "events",
        "window_ms": "50",
        "subset": "all",
        "preset": "smoke",
        "seed": "0",
        "config_hash": "h0",
    }
    real = add_run(client, experiment, "table6", "resnet50_imagenet", "all", "s0", eva=0.8, config_hash="h0")
    first = record_unavailable(client, experiment, {**cell, "sweep_id": "s1", "sweeps": "s1"}, "no weights file")
    again = record_unavailable(client, experiment, {**cell, "sweep_id": "s2", "sweeps": "s2"}, "download refused")
    other_seed = record_unavailable(client, experiment, {**cell, "seed": "1", "config_hash": "h1"}, "no weights file")

    assert again == first and len({real, first, other_seed}) == 3
    records = client.search_runs([experiment], filter_string="tags.unavailable != ''")
    assert sorted(r.info.run_id for r in records) == sorted([first, other_seed])
    tags = client.get_run(first).data.tags
    assert (tags["unavailable"], tags["sweep_id"], tags["sweeps"]) == ("download refused", "s1", "s1,s2")
    spec = load_table_spec("table6")
    for sweep in ("s1", "s2"):
        assert collect(client, spec, sweep).cells[("resnet50_imagenet", "all")].unavailable == "download refused"
