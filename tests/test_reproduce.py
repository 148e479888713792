"""evsteer-reproduce end to end on the smoke preset: a table sweep, its estimate, its table beside a fuller committed
one, and resuming it without re-training."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from mlflow.tracking import MlflowClient

from evsteer.cli import reproduce as reproduce_cli
from evsteer.cli.reproduce import Interrupted, run_child
from evsteer.tables.spec import load_table_spec


def reproduce(root, *overrides, lead=()):
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "evsteer.cli.reproduce",
            *lead,
            "table1",
            "preset=smoke",
            "modality.window_ms=10,50",
            f"paths.root_dir={root}",
            *overrides,
        ],
        capture_output=True,
        text=True,
        timeout=900,
    )


def commit_three_seed_table1(results):
    """A committed Table 1 of 3 seeds in every cell (EVA 0.1 ± 0.2, RMSE 5 ± 1), as the repository has one."""
    results.mkdir(parents=True)
    (results / "table1.md").write_text("# Table 1: committed\n")
    lines = ["table,row,column,metric,ours_mean,ours_std,n_seeds,paper,status,run_ids"]
    for (row, column), (eva, rmse) in load_table_spec("table1").paper.items():
        lines += [
            f"table1,{row},{column},eva,0.1,0.2,3,{eva},ok,a b c",
            f"table1,{row},{column},rmse_deg,5,1,3,{rmse},ok,a b c",
        ]
    (results / "table1.csv").write_text("\n".join(lines) + "\n")
    return (results / "table1.md").read_bytes(), (results / "table1.csv").read_bytes()


def test_smoke_table_goes_beside_a_fuller_committed_one_then_resumes_and_replaces_it_with_force(tmp_path):
    results = tmp_path / "results"
    committed = commit_three_seed_table1(results)
    first = reproduce(tmp_path)
    assert first.returncode == 0, first.stderr[-3000:]
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/mlflow.db")
    experiments = [e.experiment_id for e in client.search_experiments()]
    runs = client.search_runs(experiments)
    assert sorted(r.data.tags["row"] for r in runs) == ["10", "50"]
    assert all(r.info.status == "FINISHED" and r.data.tags["table"] == "table1" for r in runs)
    out = first.stdout
    assert "table1 estimate: 2 runs in the grid, 2 to train, 0 already finished" in out
    assert "2 x resnet50, time unknown (no finished resnet50 smoke run in the store)" in out
    warning = "evsteer-reproduce: WARNING: no ImageNet weights for resnet50 ("  # once, before the sweep
    assert first.stderr.count(warning) == 1 and "init.weights_path=" in first.stderr
    assert ((results / "table1.md").read_bytes(), (results / "table1.csv").read_bytes()) == committed
    assert "has 3 seeds and 5 finished cells, this table 1 seed and 2 finished cells: kept it" in out
    assert "10 ms, EVA: new " in out and "kept 0.100 ± 0.200 (3 seeds): " in out and "--force" in out
    table = (results / "local" / "table1.md").read_text()
    assert "| 10 ms |" in table and "0.790" in table and table.count("missing") == 6  # 25, 100, 200 ms not run
    assert "Training preset: smoke" in table and "size smoke)" in table
    assert (results / "local" / "fig7_rmse_vs_integration_time.png").stat().st_size > 10_000
    ending = out[out.index("Table 1: ResNet50 on the day_sun subset") :]  # the table printed at the end
    row_10 = next(line for line in ending.splitlines() if line.startswith("| 10 ms |"))
    assert row_10 in table and "0.790" in row_10 and "11.53°" in row_10  # ours beside the paper's
    cell = {r["metric"]: r for r in csv.DictReader(open(results / "local" / "table1.csv")) if r["row"] == "10"}
    test_eva, train_eva, probe_eva = (float(cell["eva"][key]) for key in ("ours_mean", "train_mean", "probe_mean"))
    assert float(cell["rmse_deg"]["train_mean"]) > 0 and float(cell["rmse_deg"]["probe_mean"]) > 0
    marked = " †" if test_eva < probe_eva else ""
    assert f"| {test_eva:.3f}{marked} | {train_eva:.3f} / {probe_eva:.3f} | 0.790 |" in row_10  # test, train / probe
    assert f"wrote {results / 'local' / 'table1.md'}" in ending and "evsteer-reproduce: table1 took " in ending
    assert ending.rstrip().endswith("(estimated: unknown)")

    second = reproduce(tmp_path, lead=("--force",))  # e.g. after an interruption: every cell already has a finished run
    assert second.returncode == 0, second.stderr[-3000:]
    assert "2 runs in the grid, 0 to train, 2 already finished (a run of the same config): nothing to train" in (
        second.stdout
    )
    again = client.search_runs(experiments)
    assert sorted(r.info.run_id for r in again) == sorted(r.info.run_id for r in runs)  # nothing trained twice
    sweeps = {s for r in again for s in r.data.tags["sweeps"].split(",")}
    assert len(sweeps) == 2 and all(len(r.data.tags["sweeps"].split(",")) == 2 for r in again)
    rebuilt = (results / "table1.md").read_text()  # --force: the committed table is replaced
    assert f"Sweep: {max(sweeps)} (2 finished runs)" in rebuilt and "kept it" not in second.stdout
    assert f"wrote {results / 'table1.md'}" in second.stdout and "(estimated: nothing to train)" in second.stdout


def test_a_table_cell_without_imagenet_weights_is_recorded_as_unavailable_once(tmp_path):
    """Its record says why, holds no metrics, and a re-run in another sweep updates it instead of adding one."""
    for sweep in ("first", "second"):
        out = subprocess.run(
            [
                sys.executable,
                "-m",
                "evsteer.training.train",
                "table=table6",
                "+arm=resnet50_imagenet",
                "preset=smoke",
                f"table.sweep_id={sweep}",
                f"paths.root_dir={tmp_path}",
                f"init.weights_path={tmp_path}/absent.pth",
            ],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert out.returncode == 0, out.stderr[-3000:]
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/mlflow.db")
    (run,) = client.search_runs([e.experiment_id for e in client.search_experiments()])
    assert run.info.status == "FINISHED" and run.data.tags["unavailable"] == "ImageNet weights unavailable"
    assert run.data.tags["row"] == "resnet50_imagenet" and not run.data.metrics
    assert (run.data.tags["sweep_id"], run.data.tags["sweeps"]) == ("first", "first,second")
    assert not (tmp_path / "data").exists()  # nothing was generated or trained


def test_an_interrupted_reproduce_stops_its_sweep_process(tmp_path):
    pid_file = tmp_path / "child.pid"
    child = f"import os, time; open({str(pid_file)!r}, 'w').write(str(os.getpid())); time.sleep(60)"

    def terminate_when_started():
        while not pid_file.exists() or not pid_file.read_text():
            time.sleep(0.05)
        os.kill(os.getpid(), signal.SIGTERM)

    before = signal.getsignal(signal.SIGTERM)
    threading.Thread(target=terminate_when_started, daemon=True).start()
    start = time.monotonic()
    with pytest.raises(Interrupted, match="SIGTERM"):
        run_child([sys.executable, "-c", child], dict(os.environ))
    assert time.monotonic() - start < 30
    with pytest.raises(ProcessLookupError):
        os.kill(int(pid_file.read_text()), 0)  # the child is gone (and reaped)
    assert signal.getsignal(signal.SIGTERM) is before  # the handler is only there while the child runs
    assert run_child([sys.executable, "-c", "raise SystemExit(3)"], dict(os.environ)) == 3


@pytest.mark.parametrize("stop, code", [(Interrupted(signal.SIGTERM), 143), (KeyboardInterrupt(), 130)])
def test_an_interrupted_reproduce_exits_as_evsteer_train_does(stop, code, monkeypatch):
    """128 + the signal's number, so that a scheduler tells a stopped sweep from a finished one."""

    def interrupted(*args):
        raise stop

    monkeypatch.setattr(reproduce_cli, "reproduce", interrupted)
    assert reproduce_cli.main(["table1", "preset=smoke"]) == code
