"""A table with fewer seeds or finished cells never replaces a fuller one: it goes beside it, unless forced."""

from __future__ import annotations

import csv
import time

import pytest
from mlflow.tracking import MlflowClient

from evsteer.cli.table import main as table_main
from evsteer.tables.aggregate import collect
from evsteer.tables.guard import comparison, coverage, read_committed
from evsteer.tables.render import write_table
from evsteer.tables.spec import load_table_spec

CELLS = [(m, x) for m in ("resnet18", "resnet50") for x in ("grayscale", "diff", "events")]  # Table 2's
ONE_EVA = (0.55, 0.65, 0.9, 0.5, 0.5, 0.5)  # against 0.5 ± 0.1: within 1 std, within 2 std, outside, 3 x within 1


@pytest.fixture
def store(tmp_path):
    """A store with Table 2 sweeps: ``three`` (3 seeds, every cell: EVA 0.5 ± 0.1, RMSE 6 ± 1), ``one`` (seed 0,
    every cell, EVA as in ``ONE_EVA``, RMSE 6) and ``partial`` (3 seeds, one cell missing)."""
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    client = MlflowClient(tracking_uri=uri)
    experiment = client.create_experiment("synthetic", artifact_location=str(tmp_path / "artifacts"))

    def add(sweep: str, cell: tuple[str, str], seed: int, eva: float, rmse: float) -> None:
        tags = {"table": "table2", "row": cell[0], "column": cell[1], "seed": str(seed), "sweep_id": sweep}
        run_id = client.create_run(experiment, tags=tags).info.run_id
        client.log_metric(run_id, "test/eva", eva)
        client.log_metric(run_id, "test/rmse_deg", rmse)
        client.set_terminated(run_id, "FINISHED")
        time.sleep(0.002)  # distinct start times

    for sweep, cells in (("three", CELLS), ("partial", CELLS[:-1])):
        for cell in cells:
            for seed in range(3):
                add(sweep, cell, seed, 0.4 + 0.1 * seed, 5.0 + seed)
    for cell, eva in zip(CELLS, ONE_EVA):
        add("one", cell, 0, eva, 6.0)
    return client, uri, tmp_path


def table(uri, results, sweep, *flags):
    return table_main(["table2", "--sweep", sweep, "--tracking-uri", uri, "--results-dir", str(results), *flags])


def seeds_in(path):
    return {r["n_seeds"] for r in csv.DictReader(open(path))}


def test_a_thinner_table_goes_beside_the_committed_one_and_force_replaces_it(store, capsys):
    _, uri, tmp = store
    results = tmp / "results"
    assert table(uri, results, "three") == 0  # nothing there yet: written in place
    committed = (results / "table2.csv").read_bytes(), (results / "table2.md").read_bytes()
    assert seeds_in(results / "table2.csv") == {"3"} and not (results / "local").exists()
    capsys.readouterr()

    assert table(uri, results, "one") == 0  # fewer seeds
    out = capsys.readouterr().out
    assert ((results / "table2.csv").read_bytes(), (results / "table2.md").read_bytes()) == committed
    assert seeds_in(results / "local" / "table2.csv") == {"1"} and (results / "local" / "table2.md").exists()
    assert "has 3 seeds and 6 finished cells, this table 1 seed and 6 finished cells: kept it" in out
    assert "evsteer-table table2 --sweep one --force" in out and f"wrote {results / 'local' / 'table2.md'}" in out
    assert "ResNet18 / Events, EVA: new 0.900, kept 0.500 ± 0.100 (3 seeds): outside 2 std" in out

    assert table(uri, results, "partial") == 0  # as many seeds, fewer finished cells
    out = capsys.readouterr().out
    assert (results / "table2.csv").read_bytes() == committed[0]
    assert "this table 3 seeds and 5 finished cells: kept it" in out

    assert table(uri, results, "one", "--force") == 0
    out = capsys.readouterr().out
    assert seeds_in(results / "table2.csv") == {"1"} and "kept it" not in out
    assert f"wrote {results / 'table2.csv'}" in out

    assert table(uri, results, "three") == 0  # more seeds than the table there: replaces it without --force
    assert seeds_in(results / "table2.csv") == {"3"} and "kept it" not in capsys.readouterr().out


def test_the_comparison_places_each_new_number_against_the_committed_spread(store):
    client, _, tmp = store
    spec = load_table_spec("table2")
    _, path = write_table(collect(client, spec, "three"), tmp / "committed", command="evsteer-table table2")
    kept = read_committed(path)
    new = collect(client, spec, "one")
    assert (kept.coverage.seeds, kept.coverage.finished) == (3, 6) and coverage(new).seeds == 1
    lines = comparison(new, kept)
    for where, verdict in (("Grayscale", "within 1 std"), ("Grayscale diff.", "within 2 std"), ("Events", "outside")):
        (line,) = [line for line in lines if line.startswith(f"  ResNet18 / {where}, EVA:")]
        assert verdict in line and "kept 0.500 ± 0.100 (3 seeds)" in line
    assert "  ResNet50 / Events, RMSE: new 6.00°, kept 6.00° ± 1.00 (3 seeds): within 1 std" in lines
    assert lines[-1] == "  in all: 10 within 1 std, 1 within 2 std, 1 outside 2 std"
