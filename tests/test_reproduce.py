"""evsteer-reproduce end to end on the smoke preset: a table sweep, its table, and resuming it without re-training."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from mlflow.tracking import MlflowClient

from evsteer.cli.reproduce import Interrupted, run_child


def reproduce(root, *overrides):
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "evsteer.cli.reproduce",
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


def test_smoke_table_runs_writes_its_table_and_resumes_without_retraining(tmp_path):
    first = reproduce(tmp_path)
    assert first.returncode == 0, first.stderr[-3000:]
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/mlflow.db")
    experiments = [e.experiment_id for e in client.search_experiments()]
    runs = client.search_runs(experiments)
    assert sorted(r.data.tags["row"] for r in runs) == ["10", "50"]
    assert all(r.info.status == "FINISHED" and r.data.tags["table"] == "table1" for r in runs)
    table = (tmp_path / "results" / "table1.md").read_text()
    assert "| 10 ms |" in table and "0.790" in table and table.count("missing") == 6  # 25, 100, 200 ms not run
    assert "Training preset: smoke" in table and "size smoke)" in table
    assert (tmp_path / "results" / "fig7_rmse_vs_integration_time.png").stat().st_size > 10_000

    second = reproduce(tmp_path)  # e.g. after an interruption: every cell already has a finished run
    assert second.returncode == 0, second.stderr[-3000:]
    again = client.search_runs(experiments)
    assert sorted(r.info.run_id for r in again) == sorted(r.info.run_id for r in runs)  # nothing trained twice
    sweeps = {s for r in again for s in r.data.tags["sweeps"].split(",")}
    assert len(sweeps) == 2 and all(len(r.data.tags["sweeps"].split(",")) == 2 for r in again)
    rebuilt = (tmp_path / "results" / "table1.md").read_text()
    newest = max(sweeps)
    assert f"Sweep: {newest} (2 finished runs)" in rebuilt


def test_a_table_cell_without_imagenet_weights_is_recorded_as_unavailable(tmp_path):
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "evsteer.training.train",
            "table=table6",
            "+arm=resnet50_imagenet",
            "preset=smoke",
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
