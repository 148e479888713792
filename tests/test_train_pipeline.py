"""evsteer-train end to end on the synthetic smoke dataset: synthetic recordings -> prepare -> train -> MLflow."""

import csv
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from mlflow.tracking import MlflowClient

from evsteer.data.prepare import prepare
from evsteer.probe import linear_probe
from evsteer.tables.spec import compose_job as compose_train
from evsteer.training.tracking import CreateExperiment
from evsteer.training.train import train


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory) -> Path:
    """Synthetic smoke recordings and their prepared samples, shared by the tests of this module."""
    return tmp_path_factory.mktemp("data")


def smoke(root: Path, data_dir: Path, *extra: str) -> list[str]:
    return ["preset=smoke", f"paths.root_dir={root}", f"paths.data_dir={data_dir}", *extra]


def run_cli(*overrides: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "evsteer.training.train", *overrides], capture_output=True, text=True, timeout=600
    )


def test_smoke_run_leaves_a_finished_mlflow_run(tmp_path, data_dir):
    overrides = smoke(tmp_path, data_dir, "model=resnet18", "logger.log_model=true")
    out = run_cli(*overrides)
    assert out.returncode == 0, out.stderr[-3000:]
    cfg = compose_train([*overrides, f"paths.output_dir={tmp_path}/probe"])

    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/mlflow.db")
    experiment = client.get_experiment_by_name("synthetic")
    assert experiment.artifact_location == str(tmp_path / "mlartifacts" / "synthetic")
    (run,) = client.search_runs([experiment.experiment_id])
    assert run.info.status == "FINISHED"
    assert run.info.run_name == "resnet18-random-events50ms-day_sun-smoke-seed0"
    tags = run.data.tags
    assert {k: tags[k] for k in ("subset", "modality", "window_ms", "model", "init", "preset", "seed")} == {
        "subset": "day_sun",
        "modality": "events",
        "window_ms": "50",
        "model": "resnet18",
        "init": "random",
        "preset": "smoke",
        "seed": "0",
    }
    assert len(tags["config_hash"]) == 16
    params = run.data.params
    assert params["model.net.arch"] == "resnet18" and params["optimizer.lr"] == "0.0001"
    assert params["preparation.output_size"] == "[64, 86]" and int(params["prepared.n_test"]) > 0
    for key in ("test/rmse_deg", "test/eva", "val/rmse_deg", "val/eva", "val/loss", "train/loss", "train/eva"):
        assert key in run.data.metrics, key
    assert run.data.metrics["test/rmse_deg"] > 0 and run.data.metrics["train/rmse_deg"] > 0
    probe = linear_probe(
        prepare(cfg.dataset, cfg.subset.name, cfg.modality, cfg.preparation), cfg.probe.grid, cfg.probe.alphas
    )
    assert probe.metrics() == {k: v for k, v in run.data.metrics.items() if k.startswith("probe/")}  # the same data
    (val,) = client.get_metric_history(run.info.run_id, "val/rmse_deg")  # one epoch
    (test,) = client.get_metric_history(run.info.run_id, "test/rmse_deg")
    assert test.step >= val.step > 0  # one process tests with the fit's own trainer: at the fit's last step

    artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert {"config.yaml", "test_predictions.csv", "prepared_data.json"} <= artifacts
    local = Path(client.download_artifacts(run.info.run_id, "", str(tmp_path / "download")))
    config = yaml.safe_load((local / "config.yaml").read_text())
    assert config["model"]["name"] == "resnet18" and "${" not in (local / "config.yaml").read_text()
    with open(local / "test_predictions.csv") as f:
        rows = list(csv.DictReader(f))
    assert rows and {"t_us", "truth_deg", "prediction_deg", "speed_kmh"} <= set(rows[0])
    assert any(p.name.startswith("best-epoch") for p in local.rglob("*.ckpt"))


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["model=pilotnet", "init=imagenet"], "model=pilotnet has none: use init=random"),
        (
            ["model=resnet50", "init=imagenet", "init.weights_path=/nonexistent/resnet50.pth"],
            "/nonexistent/resnet50.pth: init.weights_path names no file",
        ),
    ],
)
def test_cli_refuses_before_any_work(tmp_path, overrides, message):
    out = run_cli(*overrides, f"paths.root_dir={tmp_path}")
    assert out.returncode != 0
    assert message in out.stderr
    assert not (tmp_path / "data").exists() and not (tmp_path / "mlflow.db").exists()


def in_process(root: Path, data_dir: Path, name: str, *extra: str) -> dict[str, float]:
    cfg = compose_train(
        smoke(root, data_dir, "model=pilotnet", "modality=grayscale", f"paths.output_dir={root}/{name}", *extra)
    )
    return train(cfg)


def test_same_config_and_seed_give_the_same_test_metrics(tmp_path, data_dir):
    first = in_process(tmp_path, data_dir, "a")
    again = in_process(tmp_path, data_dir, "b")
    assert first == again
    assert {"test/eva", "train/eva", "probe/test/eva", "probe/val/eva", "probe/train/eva"} <= set(first)
    assert in_process(tmp_path, data_dir, "c", "seed=1") != first


def test_resume_from_a_checkpoint_continues_the_same_run(tmp_path, data_dir):
    straight = in_process(tmp_path, data_dir, "straight", "trainer.max_epochs=2")
    in_process(tmp_path, data_dir, "first", "trainer.max_epochs=1", "callbacks.slim_checkpoints.keep_last=true")
    resumed = in_process(
        tmp_path, data_dir, "resumed", "trainer.max_epochs=2", f"ckpt_path={tmp_path}/first/checkpoints/last.ckpt"
    )
    assert resumed == straight
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/mlflow.db")
    runs = client.search_runs([client.get_experiment_by_name("synthetic").experiment_id])
    assert len(runs) == 3 and all(r.info.status == "FINISHED" for r in runs)


def test_multirun_creates_the_experiment_first(tmp_path):
    cfg = compose_train([f"paths.root_dir={tmp_path}", "dataset=ddd17"])
    CreateExperiment().on_multirun_start(cfg)
    experiment = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/mlflow.db").get_experiment_by_name("ddd17")
    assert experiment.artifact_location == str(tmp_path / "mlartifacts" / "ddd17")
