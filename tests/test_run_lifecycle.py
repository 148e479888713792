"""How a run ends: SIGTERM and SIGINT exit 128 + signum with the run KILLED, a run left RUNNING by a dead process is
marked KILLED at the next start, and NaN metrics fail a run that no sweep then adopts as done."""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
import pytorch_lightning as pl
import torch
from mlflow.tracking import MlflowClient
from steering_fakes import FakePreparedData
from torch import nn

from evsteer.models import PilotNet
from evsteer.tables.spec import compose_job
from evsteer.training import tracking
from evsteer.training import train as train_module
from evsteer.training.datamodule import SteeringDataModule
from evsteer.training.module import MSELoss, NonFiniteMetricsError, SteeringRegressor
from evsteer.training.signals import Killed, StopOnSignals

# A run that trains until it is stopped: many epochs, no early stopping.
ENDLESS = ("trainer.max_epochs=100000", "~callbacks.early_stopping")


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory) -> Path:
    """Synthetic smoke recordings and their prepared samples, shared by the tests of this module."""
    return tmp_path_factory.mktemp("data")


def overrides(root: Path, data_dir: Path, *extra: str) -> list[str]:
    return [
        "preset=smoke",
        "model=pilotnet",
        "modality=grayscale",
        f"paths.root_dir={root}",
        f"paths.data_dir={data_dir}",
        *extra,
    ]


def store(root: Path) -> MlflowClient:
    """A client of the store under ``root``, its schema made now, before a child process can race on it."""
    client = MlflowClient(tracking_uri=f"sqlite:///{root}/mlflow.db")
    client.search_experiments()
    return client


def start_train(root: Path, data_dir: Path, log: Path) -> subprocess.Popen:
    """``evsteer-train`` as a child process, SIGINT at its default even when this test runs as a background job."""
    with open(log, "w") as out:
        return subprocess.Popen(
            [sys.executable, "-m", "evsteer.training.train", *overrides(root, data_dir, *ENDLESS)],
            stdout=out,
            stderr=subprocess.STDOUT,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )


def wait_until_training(client: MlflowClient, child: subprocess.Popen, log: Path, timeout: float = 300):
    """The child's run once it is RUNNING and has finished an epoch (``train/loss`` logged): it is inside fit."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert child.poll() is None, f"evsteer-train ended early ({child.returncode}):\n{log.read_text()[-3000:]}"
        experiment = client.get_experiment_by_name("synthetic")
        if experiment is not None:
            runs = client.search_runs([experiment.experiment_id], filter_string=f"tags.pid = '{child.pid}'")
            if runs and runs[0].info.status == "RUNNING" and "train/loss" in runs[0].data.metrics:
                return runs[0]
        time.sleep(0.5)
    child.kill()
    raise AssertionError(f"evsteer-train did not start training in {timeout} s:\n{log.read_text()[-3000:]}")


def status(client: MlflowClient, run) -> str:
    return client.get_run(run.info.run_id).info.status


def test_sigkilled_run_is_marked_killed_at_the_next_start_and_sigterm_exits_143(tmp_path, data_dir):
    client = store(tmp_path)
    first = start_train(tmp_path, data_dir, tmp_path / "first.log")
    killed = wait_until_training(client, first, tmp_path / "first.log")
    assert killed.data.tags["host"] == socket.gethostname() and killed.data.tags["pid"] == str(first.pid)
    os.kill(first.pid, signal.SIGKILL)
    assert first.wait(timeout=60) == -signal.SIGKILL
    assert status(client, killed) == "RUNNING"  # nobody could mark it

    second = start_train(tmp_path, data_dir, tmp_path / "second.log")
    terminated = wait_until_training(client, second, tmp_path / "second.log")
    assert status(client, killed) == "KILLED"  # marked before the second run trained
    log = (tmp_path / "second.log").read_text()
    assert f"run {killed.info.run_id} ({killed.info.run_name}) was left RUNNING by process {first.pid}" in log
    os.kill(second.pid, signal.SIGTERM)
    assert second.wait(timeout=120) == 128 + signal.SIGTERM, (tmp_path / "second.log").read_text()[-3000:]
    assert status(client, terminated) == "KILLED"


def test_sigint_exits_130_and_marks_the_run_killed(tmp_path, data_dir):
    client = store(tmp_path)
    child = start_train(tmp_path, data_dir, tmp_path / "train.log")
    run = wait_until_training(client, child, tmp_path / "train.log")
    os.kill(child.pid, signal.SIGINT)
    assert child.wait(timeout=120) == 128 + signal.SIGINT, (tmp_path / "train.log").read_text()[-3000:]
    assert status(client, run) == "KILLED"


def test_sigterm_outside_a_trainer_call_stops_at_once_and_handlers_come_back():
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(Killed) as stopped, StopOnSignals():
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)  # the handler raises before this ends
    assert stopped.value.code == 143 and str(stopped.value) == "stopped by SIGTERM"
    assert signal.getsignal(signal.SIGTERM) is before


def tagged_run(client: MlflowClient, experiment_id: str, **tags: str) -> str:
    return client.create_run(experiment_id, tags=tags).info.run_id


def test_only_runs_of_dead_processes_on_this_host_are_marked_killed(tmp_path):
    client = store(tmp_path)
    experiment_id = client.create_experiment("synthetic")
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    child_started = repr(psutil.Process(child.pid).create_time())
    os.kill(child.pid, signal.SIGKILL)
    child.wait(timeout=30)
    host, me = socket.gethostname(), tracking.process_tags()
    dead = tagged_run(client, experiment_id, host=host, pid=str(child.pid), pid_started=child_started)
    reused_pid = tagged_run(  # this pid is alive, but it is not the process that started the run
        client, experiment_id, host=host, pid=me["pid"], pid_started=repr(float(me["pid_started"]) - 100)
    )
    alive = tagged_run(client, experiment_id, **me)
    other_host = tagged_run(client, experiment_id, host="another-host", pid=str(child.pid), pid_started=child_started)
    untagged = tagged_run(client, experiment_id)
    finished = tagged_run(client, experiment_id, host=host, pid=str(child.pid), pid_started=child_started)
    client.set_terminated(finished, "FINISHED")

    assert sorted(tracking.mark_dead_runs_killed(client, experiment_id)) == sorted([dead, reused_pid])
    statuses = {run: client.get_run(run).info.status for run in (dead, reused_pid, alive, other_host, untagged)}
    assert statuses == {
        dead: "KILLED",
        reused_pid: "KILLED",
        alive: "RUNNING",
        other_host: "RUNNING",
        untagged: "RUNNING",
    }
    assert client.get_run(finished).info.status == "FINISHED"


def finished_with(client: MlflowClient, experiment_id: str, config: str, **metrics: float) -> str:
    run_id = tagged_run(client, experiment_id, config_hash=config)
    for key, value in metrics.items():
        client.log_metric(run_id, key, value)
    client.set_terminated(run_id, "FINISHED")
    return run_id


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_a_finished_run_with_non_finite_metrics_is_never_adopted(tmp_path, bad):
    client = store(tmp_path)
    experiment_id = client.create_experiment("synthetic")
    good = finished_with(client, experiment_id, "h", **{"test/rmse_deg": 5.0, "test/eva": 0.5})
    time.sleep(0.01)  # a later start time
    finished_with(client, experiment_id, "h", **{"test/rmse_deg": bad, "test/eva": 0.5})
    finished_with(client, experiment_id, "only-bad", **{"test/rmse_deg": 5.0, "train/eva": bad})
    assert tracking.finished_run(client, experiment_id, {"config_hash": "h"}).info.run_id == good
    assert tracking.finished_run(client, experiment_id, {"config_hash": "only-bad"}) is None


def test_nan_training_loss_fails_the_fit():
    data = FakePreparedData(channels=1, n={"train": 16, "val": 8, "test": 8})
    data.split("train").labels_norm[3] = np.nan
    module = SteeringRegressor(
        PilotNet((1, 64, 64)), MSELoss(), lambda p: torch.optim.Adam(p, lr=1e-3), data.denormalize
    )
    trainer = pl.Trainer(
        max_epochs=3,
        accelerator="cpu",
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
    )
    with pytest.raises(NonFiniteMetricsError, match=r"train/loss is nan in epoch 0: the training samples hold NaN"):
        trainer.fit(module, datamodule=SteeringDataModule(data, batch_size=8, seed=0))


class NaNInEvaluation(nn.Module):
    """A network that trains normally and predicts NaN in evaluation: finite training loss, NaN test metrics."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.net(x)
        return out if self.training else out * math.nan


def test_nan_test_metrics_fail_the_run(tmp_path, data_dir, monkeypatch):
    build = train_module.build_module

    def nan_in_evaluation(*args, **kwargs):
        module = build(*args, **kwargs)
        module.net = NaNInEvaluation(module.net)
        return module

    monkeypatch.setattr(train_module, "build_module", nan_in_evaluation)
    cfg = compose_job(overrides(tmp_path, data_dir, f"paths.output_dir={tmp_path}/run"))
    message = r"seed0: non-finite metrics test/eva=nan, test/loss=nan, test/rmse_deg=nan, train/eva=nan, train/rmse"
    with pytest.raises(NonFiniteMetricsError, match=message):
        train_module.train(cfg)
    client = store(tmp_path)
    (run,) = client.search_runs([client.get_experiment_by_name("synthetic").experiment_id])
    assert run.info.status == "FAILED" and math.isnan(run.data.metrics["test/rmse_deg"])
