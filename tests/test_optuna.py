"""hparams_search=optuna (``evsteer.training.search``): Hydra's Optuna sweeper runs trials that fit and validate only,
each a FINISHED child run of one FINISHED parent run that records the search space and the best trial; trials never
pass for table results; a sweep that stops on an error leaves its parent FAILED."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from mlflow.entities import Metric, Run, RunData, RunInfo
from mlflow.tracking import MlflowClient
from omegaconf import OmegaConf
from prepare_helpers import write_dataset

from evsteer.tables.spec import compose_job, compose_train
from evsteer.training import search, tracking
from evsteer.training import train as train_module
from evsteer.training.module import NonFiniteMetricsError
from evsteer.training.train import check_config

# The configured search space (conf/hparams_search/optuna.yaml).
LR, WEIGHT_DECAY, BATCH_SIZES = (1e-5, 1e-2), (1e-6, 1e-2), {8, 16, 32, 64}
FAST = [  # two tiny recordings of a manifest dataset, one batch per epoch, two epochs
    "trainer.limit_train_batches=1",
    "trainer.limit_val_batches=1",
    "trainer.max_epochs=2",
    "subset=all",
    "preparation.split.train_s=4",
    "preparation.split.test_s=2",
    "preparation.split.val_fraction=0.34",
]


def sweep(root: Path, *overrides: str) -> subprocess.CompletedProcess:
    args = ["-m", "hparams_search=optuna", "preset=smoke", "model=pilotnet", f"paths.root_dir={root}", *overrides]
    return subprocess.run(
        [sys.executable, "-m", "evsteer.training.train", *args], capture_output=True, text=True, timeout=600
    )


def store(root: Path) -> tuple[MlflowClient, list[Run]]:
    client = MlflowClient(tracking_uri=f"sqlite:///{root}/mlflow.db")
    return client, client.search_runs([e.experiment_id for e in client.search_experiments()])


def manifest_overrides(tmp_path: Path) -> list[str]:
    manifest = write_dataset(tmp_path / "raw", n=2)
    return ["dataset=manifest", f"dataset.manifest={manifest}", *FAST]


@pytest.mark.parametrize(
    "n_trials, dataset",
    [
        pytest.param(2, "manifest", id="2-trials-tiny"),
        pytest.param(3, "synthetic", id="3-trials-smoke", marks=pytest.mark.slow),
    ],
)
def test_a_search_logs_its_trials_under_one_finished_parent(tmp_path, n_trials, dataset):
    data = manifest_overrides(tmp_path) if dataset == "manifest" else []
    out = sweep(tmp_path, f"hydra.sweeper.n_trials={n_trials}", *data)
    assert out.returncode == 0, out.stderr[-3000:]
    client, runs = store(tmp_path)
    (parent,) = [r for r in runs if r.data.tags.get("search_role") == "parent"]
    children = sorted((r for r in runs if r is not parent), key=lambda r: int(r.data.tags["search_trial"]))
    assert parent.info.status == "FINISHED" and search.PARENT_TAG not in parent.data.tags
    assert [r.info.status for r in children] == ["FINISHED"] * n_trials
    assert {r.data.tags[search.PARENT_TAG] for r in children} == {parent.info.run_id}
    assert [r.data.tags["search_trial"] for r in children] == [str(i) for i in range(n_trials)]
    subset = "all" if dataset == "manifest" else "day_sun"
    assert children[0].info.run_name == f"pilotnet-random-events50ms-{subset}-smoke-seed0-trial0"
    assert parent.info.run_name == f"optuna-pilotnet-random-events50ms-{subset}-smoke-seed0"

    sampled = [
        (float(p["optimizer.lr"]), float(p["optimizer.weight_decay"]), int(p["data.batch_size"]))
        for p in (r.data.params for r in children)
    ]
    assert len(set(sampled)) == n_trials
    for lr, weight_decay, batch_size in sampled:
        assert LR[0] <= lr <= LR[1] and WEIGHT_DECAY[0] <= weight_decay <= WEIGHT_DECAY[1]
        assert batch_size in BATCH_SIZES

    objective = search.best_key("val/rmse_deg")
    for run in children:
        metrics = run.data.metrics
        assert {"val/rmse_deg", "val/loss", "val/eva", objective} <= set(metrics)
        assert not [k for k in metrics if "test" in k], metrics  # no test split, and no probe (it reports test too)
        history = [m.value for m in client.get_metric_history(run.info.run_id, "val/rmse_deg")]
        assert metrics[objective] == min(history)
        assert "test_predictions.csv" not in {a.path for a in client.list_artifacts(run.info.run_id)}
        assert not tracking.tested_run(run)  # no table, estimate or table sweep takes a trial for a result
        experiment = run.info.experiment_id
        assert tracking.finished_run(client, experiment, run.data.tags) is None  # nor adopts it as a finished cell
    if dataset == "manifest":
        assert [len(client.get_metric_history(r.info.run_id, "val/rmse_deg")) for r in children] == [2] * n_trials

    best = min(children, key=lambda r: r.data.metrics[objective])
    assert parent.data.metrics[objective] == best.data.metrics[objective]
    assert parent.data.tags["best_trial_run_id"] == best.info.run_id
    assert parent.data.metrics["n_trials_finished"] == n_trials
    params = parent.data.params
    for key in ("optimizer.lr", "optimizer.weight_decay", "data.batch_size"):
        assert params[f"best.{key}"] == best.data.params[key]
        assert params[f"search_space.{key}"]
    assert params["objective"] == "val/rmse_deg" and params["n_trials"] == str(n_trials)
    # What the sweeper saw: each trial returned the best validation RMSE it logged.
    (results,) = tmp_path.glob("multirun/train/*/*/optimization_results.yaml")
    assert yaml.safe_load(results.read_text())["best_value"] == pytest.approx(parent.data.metrics[objective])


@pytest.mark.slow
def test_a_sweep_that_stops_on_an_error_leaves_its_parent_failed(tmp_path):
    out = sweep(tmp_path, "hydra.sweeper.n_trials=2", "preparation.output_size=[32,32]")  # PilotNet needs 61 x 61
    assert out.returncode != 0 and "model=pilotnet needs inputs of at least 61 x 61 pixels" in out.stderr
    _, runs = store(tmp_path)
    (parent,) = runs
    assert parent.data.tags["search_role"] == "parent" and parent.info.status == "FAILED"


def test_the_parent_run_ends_with_its_sweep_or_fails_at_exit(tmp_path, monkeypatch):
    """The fast twin of the test above: the parent's callback in this process, the process's exit played by calling
    what the callback registered for it."""
    at_exit = []  # the callbacks' exit hooks (the atexit module is patched for everyone: MLflow registers too)
    monkeypatch.setattr(search.atexit, "register", at_exit.append)
    monkeypatch.setattr(search.atexit, "unregister", at_exit.remove)

    def hooks() -> list:
        return [hook for hook in at_exit if isinstance(getattr(hook, "__self__", None), search.SearchParentRun)]

    monkeypatch.setenv(search.PARENT_ENV, "outer")
    config = compose_train(["hparams_search=optuna", "preset=smoke", f"paths.root_dir={tmp_path}"], with_hydra=True)
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/mlflow.db")

    ended = search.SearchParentRun()
    ended.on_multirun_start(config)
    run_id = os.environ[search.PARENT_ENV]
    run = client.get_run(run_id)
    assert run.info.status == "RUNNING" and run.data.params["search_space.optimizer.lr"].startswith("tag(log")
    assert run.data.tags["search_role"] == "parent" and "config_hash" not in run.data.tags
    ended.on_multirun_end(config)
    run = client.get_run(run_id)
    assert run.info.status == "FINISHED" and run.data.metrics["n_trials_finished"] == 0
    assert os.environ[search.PARENT_ENV] == "outer" and not hooks()

    failed = search.SearchParentRun()
    failed.on_multirun_start(config)
    (exit_hook,) = hooks()
    exit_hook()
    assert client.get_run(os.environ[search.PARENT_ENV]).info.status == "FAILED"


@pytest.mark.parametrize(
    "overrides, multirun, message",
    [
        ([], False, "hparams_search=optuna is a sweep of trials: run it with -m"),
        (["table=table1"], True, "hparams_search=optuna with table=table1"),
        (["search.objective=test/rmse_deg"], True, "search.objective=test/rmse_deg: choose a validation metric"),
        (["trainer.limit_val_batches=0"], True, "trainer.limit_val_batches=0"),
    ],
)
def test_a_search_that_could_not_search_or_would_see_the_test_split_is_refused(overrides, multirun, message):
    cfg = compose_job(["hparams_search=optuna", "preset=smoke", "paths.root_dir=/tmp/h", *overrides])
    with pytest.raises(search.SearchError, match=message):
        search.check_search(cfg, multirun)


def test_outside_a_search_nothing_is_refused_and_the_config_hash_stays():
    cfg = compose_job(["preset=smoke", "paths.root_dir=/tmp/h"])
    check_config(cfg)
    assert search.objective(cfg) is None and "search" not in cfg
    assert OmegaConf.select(compose_train(["hparams_search=optuna"]), "search.objective") == "val/rmse_deg"


def test_the_search_space_is_the_sweeper_params_and_the_command_lines_sweeps():
    config = OmegaConf.create(
        {
            "hydra": {
                "sweeper": {"params": {"optimizer.lr": "tag(log, interval(1e-5, 1e-2))"}},
                "overrides": {"task": ["hparams_search=optuna", "seed=choice(0, 1)", "model=pilotnet"]},
            }
        }
    )
    assert search.search_space(config) == {"optimizer.lr": "tag(log, interval(1e-5, 1e-2))", "seed": "choice(0, 1)"}


@pytest.mark.parametrize(
    "overrides, outcome, value",
    [
        (["hparams_search=optuna"], {"best/val/rmse_deg": 3.0, "test/rmse_deg": 1.0}, 3.0),
        (["hparams_search=optuna"], NonFiniteMetricsError("train/loss is nan"), math.inf),  # diverged: the worst
        ([], {"best/val/rmse_deg": 3.0, "test/rmse_deg": 1.0}, 1.0),  # outside a search, as before
    ],
)
def test_a_trial_gives_the_sweeper_its_best_validation_value(monkeypatch, overrides, outcome, value):
    def fake_train(cfg):
        if isinstance(outcome, Exception):
            raise outcome
        return outcome

    monkeypatch.setattr(train_module, "train", fake_train)
    assert train_module.sweeper_value(compose_train(overrides)) == value


def fake_run(status: str, value: float | None) -> Run:
    metrics = [] if value is None else [Metric(search.best_key("val/loss"), value, 0, 0)]
    info = RunInfo(str(id(metrics)), "0", "u", status, 0, None, "active")
    return Run(info, RunData(metrics=metrics))


def test_the_best_trial_is_the_finished_one_of_least_finite_value():
    runs = [
        fake_run("FINISHED", 2.0),
        fake_run("FAILED", 0.5),
        fake_run("FINISHED", math.nan),
        fake_run("FINISHED", None),
        fake_run("FINISHED", 1.5),
    ]
    assert search.best_trial(runs, "val/loss") is runs[4]
    assert search.best_trial(runs[1:4], "val/loss") is None


def test_the_optuna_sweeper_outside_a_search_is_refused():
    """Outside ``hparams_search`` a run returns its test RMSE: an optimising sweeper would tune on the test split."""
    cfg = compose_job(["hydra/sweeper=optuna", "preset=smoke", "paths.root_dir=/tmp/h"])
    with pytest.raises(search.SearchError, match="hydra/sweeper=optuna without hparams_search=optuna"):
        search.check_search(cfg, True)
    search.check_search(compose_job(["preset=smoke", "paths.root_dir=/tmp/h"]), True)
