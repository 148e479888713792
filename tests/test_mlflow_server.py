"""A shared MLflow server: a real ``mlflow server`` on 127.0.0.1 (SQLite backend, proxied artifact root in a temporary
folder) takes a 4-cell smoke table swept by 2 parallel jobs, and ``evsteer-table --tracking-uri`` rebuilds the table
from it; nothing lost or duplicated, the artifacts held by the server and read back through it."""

from __future__ import annotations

import csv
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient
from server_helpers import free_ports, stop_group

from evsteer.cli.table import main as table_main
from evsteer.tables.spec import compose_train
from evsteer.training.store import create_store, require_store

BIN = Path(sys.executable).parent
START_TIMEOUT_S = 180  # the server imports MLflow's whole app and builds its schema: slow on a loaded machine
CELLS = {("10", "0"), ("10", "1"), ("50", "0"), ("50", "1")}  # (row = window in ms, seed)


def wait_healthy(url: str, server: subprocess.Popen, log: Path) -> None:
    """Return once the server answers ``/health``; fail with its log if it dies or never answers."""
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        assert server.poll() is None, f"mlflow server exited {server.returncode}:\n{log.read_text()[-3000:]}"
        try:
            with urllib.request.urlopen(f"{url}/health", timeout=2) as response:
                if response.status == 200:
                    return
        except OSError:
            time.sleep(0.3)
    pytest.fail(f"mlflow server did not answer {url}/health in {START_TIMEOUT_S} s:\n{log.read_text()[-3000:]}")


@pytest.fixture
def mlflow_server(tmp_path):
    """The URL of a fresh ``mlflow server`` whose store and artifacts live in ``tmp_path/server``; stopped at the end,
    also when the test fails."""
    folder = tmp_path / "server"
    folder.mkdir()
    url = f"http://127.0.0.1:{free_ports(1)[0]}"
    log = folder / "server.log"
    command = [str(BIN / "mlflow"), "server", "--host", "127.0.0.1", "--port", url.rsplit(":", 1)[1], "--workers", "1"]
    command += ["--backend-store-uri", f"sqlite:///{folder}/server.db", "--artifacts-destination", str(folder / "art")]
    with log.open("w") as out:
        server = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        wait_healthy(url, server, log)
        yield url, folder
    finally:
        stop_group(server, timeout_s=5, grace_s=0)  # it holds nothing to save: the test reads the store before


def test_a_server_uri_makes_no_file_and_resolves_artifacts_to_the_server_root(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    create_store("http://127.0.0.1:9")  # no server there: nothing to create, nothing contacted
    require_store("https://mlflow.example:5000")
    assert list(tmp_path.iterdir()) == []
    root = f"paths.root_dir={tmp_path}"
    assert compose_train([root]).logger.artifact_location == f"{tmp_path}/mlartifacts/synthetic"
    for uri in ("http://127.0.0.1:5000", "HTTPS://mlflow.example"):
        assert compose_train([root, f"logger.tracking_uri={uri}"]).logger.artifact_location is None
    chosen = compose_train([root, "logger.tracking_uri=http://h:5000", "logger.artifact_location=s3://bucket/a"])
    assert chosen.logger.artifact_location == "s3://bucket/a"  # an explicit location is kept


def test_a_parallel_sweep_and_its_table_round_trip_through_a_server(tmp_path, mlflow_server):
    url, server_folder = mlflow_server
    sweep = subprocess.run(
        [str(BIN / "evsteer-reproduce"), "table1", "preset=smoke", "model=pilotnet", "init=random"]
        + ["modality.window_ms=10,50", "seeds=2", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2"]
        + [f"logger.tracking_uri={url}", f"paths.root_dir={tmp_path / 'ws'}"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert sweep.returncode == 0, sweep.stderr[-4000:]

    client = MlflowClient(tracking_uri=url)
    experiment = client.get_experiment_by_name("synthetic")
    assert experiment.artifact_location.startswith("mlflow-artifacts:")  # the server's root, not a local folder
    runs = client.search_runs([experiment.experiment_id])
    assert len(runs) == 4 and all(r.info.status == "FINISHED" for r in runs)
    assert {(r.data.tags["row"], r.data.tags["seed"]) for r in runs} == CELLS
    assert len({r.data.tags["config_hash"] for r in runs}) == 4
    assert len({r.data.tags["sweep_id"] for r in runs}) == 1
    for run in runs:
        assert {"test/rmse_deg", "test/eva", "train/rmse_deg", "train/eva", "train/loss"} <= run.data.metrics.keys()
        assert {"config.yaml", "test_predictions.csv"} <= {f.path for f in client.list_artifacts(run.info.run_id)}
        predictions = Path(client.download_artifacts(run.info.run_id, "test_predictions.csv", str(tmp_path)))
        assert len(list(csv.DictReader(predictions.open()))) > 0
        config = Path(client.download_artifacts(run.info.run_id, "config.yaml", str(tmp_path)))
        assert f"window_ms: {run.data.tags['row']}" in config.read_text()
    held = {p.name for p in (server_folder / "art").rglob("*") if p.is_file()}
    assert {"config.yaml", "test_predictions.csv"} <= held  # uploaded to the server, not left on this side
    assert not (tmp_path / "ws" / "mlartifacts").exists()

    results = tmp_path / "rebuilt"
    sweep_id = runs[0].data.tags["sweep_id"]
    assert table_main(["table1", "--sweep", sweep_id, "--tracking-uri", url, "--results-dir", str(results)]) == 0
    rows = list(csv.DictReader((results / "table1.csv").open()))
    done = {r["row"]: r for r in rows if r["metric"] == "eva" and r["status"] == "ok"}
    assert set(done) == {"10", "50"} and all(r["n_seeds"] == "2" for r in done.values())
    run_ids = {i for r in done.values() for i in r["run_ids"].split()}
    assert run_ids == {r.info.run_id for r in runs}
