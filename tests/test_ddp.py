"""Multi-device training through Lightning: ``evsteer-train trainer.devices=2 trainer.strategy=ddp`` (and
``ddp_spawn``) as 2 CPU processes on the gloo backend, against one process with twice the batch size.

Each process gets half of every batch (``EpochBatches``): with the same seed, 2 processes with ``data.batch_size=3``
train on the samples that 1 process with ``data.batch_size=6`` does, step by step. PilotNet runs without BatchNorm
here (``model.net.batch_norm=false``): per-process BatchNorm statistics differ from one batch's, and torch's
SyncBatchNorm, which makes them equal, runs on GPUs only.
"""

from __future__ import annotations

import csv
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mlflow.tracking import MlflowClient
from omegaconf import OmegaConf

from evsteer.tables.spec import compose_job
from evsteer.training.datamodule import EpochBatches
from evsteer.training.tracking import HASHED_AWAY_FROM, config_hash
from evsteer.training.train import ConfigError, check_config, relaunches_command, train

BATCH, EVAL_BATCH = 6, 8  # one process; each of the two gets half
# Measured: 2 processes against 1, 2 epochs of 2 steps, the largest relative difference of a loss or an RMSE is
# 8e-8 (val/loss) and of an EVA (near 0 here) 1.1e-9 in absolute terms: float32 sums in another order (each process
# averages its half batch, the all-reduce averages the halves), a few ulps. 1e-6 leaves a 10x margin; what trains or
# evaluates other samples, or otherwise, is off by far more: per-process BatchNorm by 1.6e-4 (val/rmse_deg) to 8e-3
# (train/loss), validation on rank zero's part alone by 4e-2.
REL_TOL, EVA_ABS_TOL = 1e-6, 1e-6


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory) -> Path:
    """Synthetic smoke recordings and their prepared samples, shared by the runs of this module."""
    return tmp_path_factory.mktemp("data")


def overrides(root: Path, data_dir: Path, *extra: str) -> list[str]:
    return [
        "preset=smoke",
        "model=pilotnet",
        "model.net.batch_norm=false",
        "trainer.max_epochs=2",
        "trainer.limit_train_batches=2",  # 12 of the 15 training samples: batches that split evenly
        "trainer.limit_val_batches=2",  # 16 of the 40 validation samples, the same with any number of processes
        "trainer.limit_test_batches=1.0",  # the whole test split
        "trainer.limit_predict_batches=1",  # the training-split metrics on 8 samples, evaluated on one device
        f"paths.root_dir={root}",
        f"paths.data_dir={data_dir}",
        *extra,
    ]


def the_run(root: Path):
    client = MlflowClient(tracking_uri=f"sqlite:///{root}/mlflow.db")
    (run,) = client.search_runs([e.experiment_id for e in client.search_experiments()])
    return client, run


def histories(client: MlflowClient, run) -> dict[str, list[tuple[int, float]]]:
    return {
        key: [(m.step, m.value) for m in client.get_metric_history(run.info.run_id, key)] for key in run.data.metrics
    }


@pytest.fixture(scope="module")
def one_process(tmp_path_factory, data_dir):
    """The reference: one process, the whole batches; its metric histories and its checkpoint files."""
    root = tmp_path_factory.mktemp("one")
    extra = (f"data.batch_size={BATCH}", f"data.eval_batch_size={EVAL_BATCH}", f"paths.output_dir={root}/run")
    train(compose_job(overrides(root, data_dir, *extra)))
    return histories(*the_run(root)), sorted(p.name for p in (root / "run").rglob("*.ckpt"))


def close(key: str, value: float, reference: float) -> bool:
    if key.endswith("/eva"):
        return abs(value - reference) <= EVA_ABS_TOL
    return math.isclose(value, reference, rel_tol=REL_TOL)


@pytest.mark.parametrize("strategy", ["ddp", pytest.param("ddp_spawn", marks=pytest.mark.slow)])
def test_two_gloo_processes_log_and_checkpoint_once_test_the_whole_split_and_equal_one_process(
    strategy, tmp_path, data_dir, one_process
):
    extra = (f"data.batch_size={BATCH // 2}", f"data.eval_batch_size={EVAL_BATCH // 2}", "trainer.devices=2")
    command = [sys.executable, "-m", "evsteer.training.train", *overrides(tmp_path, data_dir, *extra)]
    child = subprocess.Popen(
        [*command, f"trainer.strategy={strategy}"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    out, _ = child.communicate(timeout=600)
    assert child.returncode == 0, out[-3000:]
    assert "distributed_backend=gloo" in out and "Starting with 2 processes" in out

    client, run = the_run(tmp_path)  # one run, made by rank zero: the process we started
    assert run.info.status == "FINISHED" and run.data.tags["pid"] == str(child.pid)
    logged = histories(client, run)
    reference, reference_checkpoints = one_process
    assert logged.keys() == reference.keys()
    for key, history in logged.items():  # each value logged once, at the steps one process logs it
        steps, values = [step for step, _ in reference[key]], [value for _, value in reference[key]]
        if strategy == "ddp_spawn" and (key.startswith("test/") or key == "epoch"):
            # Lightning's spawn launcher gives the run's own process the workers' weights and metrics, not their
            # loop counters: the test after the fit is logged at step 0 and epoch 0 (README, Scaling out)
            steps[-1] = 0
            values[-1] = 0 if key == "epoch" else values[-1]
        assert [step for step, _ in history] == steps, key
        assert all(close(key, v, r) for (_, v), r in zip(history, values)), (key, history, reference[key])

    (run_dir,) = (tmp_path / "outputs" / "train").glob("*/*")
    assert sorted(p.name for p in run_dir.rglob("*.ckpt")) == reference_checkpoints == ["best-epoch001.ckpt"]

    with open(run_dir / "test_predictions.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == int(run.data.params["prepared.n_test"])  # the whole test split, each sample once
    error = np.array([float(r["prediction_deg"]) - float(r["truth_deg"]) for r in rows])
    assert math.isclose(math.sqrt(np.mean(error**2)), run.data.metrics["test/rmse_deg"], rel_tol=1e-6)


def ranks_batches(n: int, batch_size: int, world_size: int, **kwargs) -> list[list[list[int]]]:
    return [
        list(EpochBatches(n, batch_size, True, 5, rank=r, world_size=world_size, **kwargs)) for r in range(world_size)
    ]


@pytest.mark.parametrize("world_size", [2, 3])
def test_the_processes_parts_of_each_batch_make_one_process_batch(world_size):
    alone = list(EpochBatches(20, 6 * world_size, True, 5))
    parts = ranks_batches(20, 6, world_size)  # with 3 processes the last batch has 2 samples: the third gets none
    for step, batch in enumerate(alone):
        assert sorted(i for part in parts if step < len(part) for i in part[step]) == sorted(batch)


def test_training_parts_make_equal_steps_and_evaluation_parts_skip_empty_ones():
    evaluation = ranks_batches(9, 2, 4)  # global batches of 8 and 1 samples
    assert [len(p) for p in evaluation] == [2, 1, 1, 1] and sorted(sum(sum(evaluation, []), [])) == list(range(9))
    training = ranks_batches(9, 2, 4, equal_steps=True)  # the 1-sample batch left out, so that no process waits
    assert [len(p) for p in training] == [1, 1, 1, 1]
    assert [len(p) for p in ranks_batches(14, 2, 4, equal_steps=True)] == [2, 2, 2, 2]  # 8 + 6: 2 2 1 1


def test_new_keys_at_their_defaults_keep_the_config_hash(tmp_path):
    cfg = compose_job(["preset=smoke", f"paths.output_dir={tmp_path}"])
    before = OmegaConf.create(OmegaConf.to_container(cfg))  # the config as it was before these keys
    for dotted in (*HASHED_AWAY_FROM, "trainer.strategy"):
        parent, leaf = dotted.rsplit(".", 1)
        del OmegaConf.select(before, parent)[leaf]
    assert config_hash(cfg) == config_hash(before)
    cfg.trainer.num_nodes = 2
    assert config_hash(cfg) != config_hash(before)
    cfg.trainer.num_nodes, cfg.optimizer.weight_decay = 1, 1e-4
    assert config_hash(cfg) != config_hash(before)


# Computed at 828eb2c, before the trainer had strategy, num_nodes and sync_batchnorm: stores made then keep their cells.
HASHES_BEFORE_DDP = {
    ("preset=smoke",): "d27bba84809ab1ce",
    (): "c147ad070e9d8baa",
    ("preset=paper", "preparation=paper"): "fe15bfec5e08ef9f",
    ("table=table1", "preset=smoke", "model=pilotnet"): "a6c1771494c68016",
}


@pytest.mark.parametrize("overrides", list(HASHES_BEFORE_DDP))
def test_config_hashes_are_those_of_the_code_before_ddp(overrides):
    assert config_hash(compose_job([*overrides, "paths.root_dir=/tmp/h"])) == HASHES_BEFORE_DDP[overrides]


@pytest.mark.parametrize(
    "strategy, devices, relaunches",
    [
        ("ddp", 2, True),
        ("ddp_find_unused_parameters_true", 2, True),
        ("fsdp", 2, True),
        ("deepspeed", 2, True),
        ("auto", 2, True),
        ("auto", "[0,1]", True),
        ("ddp_spawn", 2, False),
        ("ddp_fork", 2, False),
        ("ddp", 1, False),
        ("auto", "[0]", False),
        ("auto", "auto", False),  # on the CPU: one device
    ],
)
def test_the_strategies_that_start_copies_of_the_command_are_known(strategy, devices, relaunches):
    trainer = compose_job([f"trainer.strategy={strategy}", f"trainer.devices={devices}"]).trainer
    assert relaunches_command(trainer) is relaunches


def test_sync_batchnorm_on_the_cpu_is_refused_before_any_work(tmp_path):
    cfg = compose_job(["preset=smoke", f"paths.output_dir={tmp_path}", "trainer.sync_batchnorm=true"])
    with pytest.raises(ConfigError, match="trainer.sync_batchnorm=true needs GPUs"):
        check_config(cfg)


@pytest.mark.parametrize("launch", [["trainer.strategy=ddp"], ["trainer.strategy=auto"]])
def test_ddp_in_a_table_sweep_is_refused_before_any_work(tmp_path, launch):
    cfg = compose_job(["table=table1", "preset=smoke", f"paths.output_dir={tmp_path}", "trainer.devices=2", *launch])
    with pytest.raises(ConfigError, match="would start the whole sweep again: use trainer.strategy=ddp_spawn"):
        check_config(cfg)
    cfg.trainer.strategy = "ddp_spawn"
    check_config(cfg)
