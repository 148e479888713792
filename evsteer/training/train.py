"""``evsteer-train``: prepare the samples, train and test one model, track everything in MLflow.

evsteer-train                                     # synthetic data, day_sun, events @ 50 ms, ResNet50, cpu preset
evsteer-train model=resnet18 modality=diff subset=night preset=smoke
evsteer-train modality.window_ms=10 seed=3 logger.log_model=true
evsteer-train ckpt_path=/path/to/last.ckpt        # resume
evsteer-train --cfg job                           # show the resolved config
"""

from __future__ import annotations

import json
import logging
import math
import os
import sys
import warnings
from collections.abc import Sequence
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import hydra
import numpy as np
import pytorch_lightning as pl
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from hydra.utils import instantiate
from mlflow.tracking import MlflowClient
from omegaconf import DictConfig, OmegaConf
from pytorch_lightning.loggers import MLFlowLogger
from pytorch_lightning.strategies import ParallelStrategy, StrategyRegistry
from pytorch_lightning.utilities import rank_zero_only

from evsteer.common import die_with_launcher
from evsteer.data.prepare import prepare
from evsteer.errors import UserError, reports_user_errors, user_errors_in_one_line
from evsteer.metrics import steering_metrics
from evsteer.models.resnet import ImageNetWeightsError, load_imagenet_state_dict
from evsteer.paths import CONF_SOURCE
from evsteer.probe import linear_probe
from evsteer.schema import check_ranges
from evsteer.training import search, tracking
from evsteer.training.claims import claim_cell
from evsteer.training.datamodule import SteeringDataModule
from evsteer.training.module import NonFiniteMetricsError, SteeringRegressor
from evsteer.training.record import run_record
from evsteer.training.signals import Killed, StopOnSignals

log = logging.getLogger(__name__)


class ConfigError(UserError, ValueError):
    """A combination of config choices that cannot run; raised before any work starts."""


def check_config(cfg: DictConfig) -> None:
    """Refuse incompatible choices up front, with the way out in the message."""
    if cfg.init.pretrained and not cfg.model.imagenet:
        raise ConfigError(
            f"init=imagenet needs an ImageNet-pretrained architecture (model=resnet18 or model=resnet50); "
            f"model={cfg.model.name} has none: use init=random"
        )
    min_px = cfg.model.min_input_px
    size = list(cfg.preparation.output_size)
    if min_px is not None and min(size) < min_px:
        raise ConfigError(
            f"model={cfg.model.name} needs inputs of at least {min_px} x {min_px} pixels, but "
            f"preparation.output_size is {size}: choose a larger preparation.output_size or another model"
        )
    multirun = HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN
    search.check_search(cfg, multirun)
    if cfg.ckpt_path is not None and not Path(cfg.ckpt_path).is_file():
        raise ConfigError(f"ckpt_path={cfg.ckpt_path}: no checkpoint file there")
    if cfg.trainer.sync_batchnorm and cfg.trainer.accelerator == "cpu":
        raise ConfigError(
            "trainer.sync_batchnorm=true needs GPUs (torch's SyncBatchNorm does not run on the CPU): leave it false "
            "with trainer.accelerator=cpu"
        )
    if relaunches_command(cfg.trainer) and multirun:
        raise ConfigError(
            f"trainer.strategy={cfg.trainer.strategy} with trainer.devices={cfg.trainer.devices} starts every other "
            f"process as a copy of this command, which in a Hydra multirun (-m, or a table sweep) would start the "
            f"whole sweep again: use trainer.strategy=ddp_spawn in sweeps (or trainer.devices=1)"
        )


def listed_devices(devices: Any) -> list | None:
    """``trainer.devices`` as a list of device indices, or None where it is a count or ``auto``."""
    return list(devices) if isinstance(devices, Sequence) and not isinstance(devices, str) else None


def device_count(trainer: DictConfig) -> int:
    """How many devices of a node ``trainer.devices`` names: a count, a list of indices, or ``auto``/-1 (every GPU
    of the machine, one CPU)."""
    devices = trainer.devices
    if isinstance(devices, str) and devices.strip().lstrip("-").isdigit():
        devices = int(devices)
    if devices in ("auto", -1):
        return 1 if trainer.accelerator == "cpu" else max(1, torch.cuda.device_count())
    listed = listed_devices(devices)
    return len(listed) if listed is not None else int(devices)


def relaunches_command(trainer: DictConfig) -> bool:
    """Whether Lightning starts the other processes as copies of this command: for several devices, ``auto`` (it
    picks ``ddp``) and every parallel strategy that does not spawn or fork its processes from this one (``ddp``,
    ``ddp_find_unused_parameters_true``, ``fsdp``, ``deepspeed``, ...); not ``ddp_spawn`` or ``ddp_fork``."""
    if device_count(trainer) * trainer.num_nodes <= 1:
        return False
    if trainer.strategy == "auto":
        return True
    if trainer.strategy not in StrategyRegistry:  # a strategy object or an unknown name: Lightning says
        return False
    entry = StrategyRegistry[trainer.strategy]
    start = entry["init_params"].get("start_method")
    return issubclass(entry["strategy"], ParallelStrategy) and start not in ("spawn", "fork", "forkserver")


def launched_as_global_zero() -> bool:
    """Whether this process is DDP's global rank zero, or runs alone, as its launcher's environment says (Lightning
    reads LOCAL_RANK, RANK or SLURM_PROCID when it is imported; NODE_RANK names the node): Lightning's ``ddp``
    starts the other processes as copies of this command once rank zero's fit begins, and only rank zero may decide
    whether a table cell trains, or touch MLflow, before the trainer that knows the ranks exists."""
    return rank_zero_only.rank == 0 and int(os.environ.get("NODE_RANK", "0")) == 0


def build_module(cfg: DictConfig, data: Any, imagenet_state: dict | None) -> SteeringRegressor:
    """The network for the prepared input shape, wrapped with the configured loss, optimiser and schedule."""
    net_kwargs = {"imagenet_state": imagenet_state} if imagenet_state is not None else {}
    net = instantiate(cfg.model.net, _partial_=True)(input_shape=tuple(data.input_shape), **net_kwargs)
    return SteeringRegressor(
        net,
        loss=instantiate(cfg.loss),
        optimizer=instantiate(cfg.optimizer),
        denormalize=data.denormalize,
        scheduler=instantiate(cfg.scheduler),
        scheduler_interval=cfg.scheduler_interval,
    )


def log_inputs(logger: MLFlowLogger, cfg: DictConfig, data: Any, output_dir: Path) -> None:
    """Params (the flattened resolved config and the split sizes), the resolved config file and the record of
    how the samples were prepared."""
    sizes = {f"prepared.n_{split}": len(data.split(split)) for split in ("train", "val", "test")}
    logger.log_hyperparams({**tracking.flat_params(cfg), **sizes})
    resolved = output_dir / "config.yaml"
    OmegaConf.save(cfg, resolved, resolve=True)
    prepared = output_dir / "prepared_data.json"
    prepared.write_text(json.dumps(data.info, indent=2, default=str))
    for path in (resolved, prepared):
        logger.experiment.log_artifact(logger.run_id, str(path))


@dataclass(frozen=True)
class InitWeights:
    """What ``init`` gives the network: ImageNet weights, or random init, and whether random init stands in for
    ImageNet weights that could not be had (``init.fallback=random``), or why a table cell cannot run."""

    imagenet_state: dict | None = None
    fell_back: bool = False
    unavailable: str | None = None


def init_weights(cfg: DictConfig) -> InitWeights:
    """The weights ``cfg.init`` asks for. Without ImageNet weights a run stops with the message that says how to
    provide them, unless ``init.fallback=random`` lets it train from random init (and it warns once, in one line,
    with the way out); a table cell records why."""
    if not cfg.init.pretrained:
        return InitWeights()
    try:
        return InitWeights(load_imagenet_state_dict(cfg.model.net.arch, cfg.init.weights_path, cfg.init.weights))
    except ImageNetWeightsError as exc:
        if cfg.init.get("fallback") == "random":
            log.warning(exc.fallback_warning())
            return InitWeights(fell_back=True)
        if OmegaConf.select(cfg, "table") is None:
            raise
        return InitWeights(unavailable=f"ImageNet weights unavailable: {exc.problem}. {exc.remedy}")


def evaluation_after_fit(
    cfg: DictConfig, trainer: pl.Trainer, datamodule: SteeringDataModule, trainer_kwargs: dict[str, Any]
) -> tuple[pl.Trainer, str]:
    """The trainer and the checkpoint that test the best model after the fit. One process: the fit's own trainer
    and Lightning's ``best``. Several: a trainer on one device of this process (the first of ``trainer.devices``),
    exact over the whole splits (DDP would evaluate each process's part; ``ddp_spawn`` would keep its workers'
    predictions), as Lightning advises; its evaluation batches are those of all training processes together, so
    that ``limit_test_batches`` and ``limit_predict_batches`` count the samples they count on one device, and it
    continues the fit's loop counters, so that its metrics are logged at the step and epoch where one process
    logs them."""
    if trainer.world_size == 1:
        return trainer, "best"
    if trainer.checkpoint_callback is None:
        raise ConfigError(
            "a run on several processes tests its best checkpoint, which needs callbacks.model_checkpoint: keep it"
        )
    listed = listed_devices(cfg.trainer.devices)
    one = listed[:1] if listed is not None else 1
    datamodule.eval_batch_size *= trainer.world_size
    evaluator = instantiate(
        cfg.trainer, devices=one, num_nodes=1, strategy="auto", sync_batchnorm=False, **trainer_kwargs
    )
    evaluator.fit_loop.load_state_dict(trainer.fit_loop.state_dict())  # it logs at the fit's last step and epoch
    return evaluator, trainer.checkpoint_callback.best_model_path


def training_split_metrics(
    trainer: pl.Trainer, module: SteeringRegressor, datamodule: SteeringDataModule, ckpt_path: str
) -> dict[str, float]:
    """The checkpoint on the training split, without augmentation (on a spread sample of it where the preset sets
    ``limit_predict_batches``): ``train/rmse_deg``, ``train/eva``."""
    batches = trainer.predict(module, dataloaders=datamodule.train_eval_dataloader(), ckpt_path=ckpt_path)
    truth, prediction = (np.concatenate([b[key] for b in batches]) for key in ("truth_deg", "prediction_deg"))
    return {f"train/{name}": value for name, value in steering_metrics(truth, prediction).items()}


def open_experiment(cfg: DictConfig) -> tuple[MlflowClient, str]:
    """The client and the experiment id for a new run, once the runs that dead processes of this host left
    RUNNING are marked KILLED."""
    logger = cfg.logger
    experiment_id = tracking.ensure_experiment(logger.tracking_uri, logger.experiment_name, logger.artifact_location)
    client = MlflowClient(tracking_uri=logger.tracking_uri)
    tracking.mark_dead_runs_killed(client, experiment_id)
    return client, experiment_id


def check_finite(name: str, metrics: dict[str, float]) -> None:
    """Refuse NaN or infinite final metrics, naming them, so that the run ends FAILED and no sweep adopts it."""
    bad = tracking.non_finite(metrics)
    if bad:
        values = ", ".join(f"{key}={metrics[key]}" for key in bad)
        raise NonFiniteMetricsError(
            f"{name}: non-finite metrics {values}: the samples hold NaN or infinite inputs or labels, or training "
            f"diverged (try a lower optimizer.lr); the run is marked FAILED"
        )


def leave_process_group() -> None:
    """After a DDP fit rank zero evaluates alone (the other processes end with their fit): without the fit's
    process group, so that nothing can wait on them."""
    if torch.distributed.is_initialized():
        torch.distributed.destroy_process_group()


def fit_only(
    trainer: pl.Trainer,
    module: SteeringRegressor,
    datamodule: SteeringDataModule,
    ckpt_path: str | None,
    stop: StopOnSignals,
) -> dict[str, float]:
    """What a DDP process other than global rank zero does: its part of the fit and nothing else (rank zero logs,
    checkpoints and evaluates); no metrics of its own."""
    trainer.fit(module, datamodule=datamodule, ckpt_path=ckpt_path)
    stop.check()
    return {}


def fit_trial(
    trainer: pl.Trainer,
    module: SteeringRegressor,
    datamodule: SteeringDataModule,
    ckpt_path: str | None,
    stop: StopOnSignals,
    logger: MLFlowLogger,
    metric: str,
) -> dict[str, float]:
    """A hyperparameter search's trial: the fit and its validation only (no probe, no test split: the search must
    not see it); returns the best validation value of ``metric`` over the epochs (``best/<metric>``), logged too."""
    trainer.fit(module, datamodule=datamodule, ckpt_path=ckpt_path)
    leave_process_group()
    stop.check()
    logger.experiment.update_run(logger.run_id, status="RUNNING")  # fit's teardown marked it finished: not yet
    best = {search.best_key(metric): search.best_of_epochs(logger.experiment, logger.run_id, metric)}
    logger.log_metrics(best)
    return best


def fit_and_test(
    cfg: DictConfig,
    trainer: pl.Trainer,
    module: SteeringRegressor,
    datamodule: SteeringDataModule,
    data: Any,
    output_dir: Path,
    trainer_kwargs: dict[str, Any],
    stop: StopOnSignals,
) -> dict[str, float]:
    """A run's work once its inputs are logged: the linear probe, the fit, then the best checkpoint on the test and
    the training split, with the test predictions as an artifact; returns the final metrics."""
    logger = trainer_kwargs["logger"]
    client, run_id = logger.experiment, logger.run_id
    probe = linear_probe(data, cfg.probe.grid, cfg.probe.alphas)
    logger.log_metrics(probe.metrics())
    log.info("\n".join(probe.report()))
    trainer.fit(module, datamodule=datamodule, ckpt_path=cfg.ckpt_path)
    leave_process_group()
    stop.check()
    if trainer.checkpoint_callback is not None and trainer.checkpoint_callback.best_model_path:
        client.set_tag(run_id, "best_checkpoint", trainer.checkpoint_callback.best_model_path)  # evsteer-predict
    client.update_run(run_id, status="RUNNING")  # fit's teardown marked the run finished; the test is to come
    evaluator, best = evaluation_after_fit(cfg, trainer, datamodule, trainer_kwargs)
    evaluator.test(module, datamodule=datamodule, ckpt_path=best)
    stop.check()
    test = {k: float(v) for k, v in evaluator.callback_metrics.items() if k.startswith("test/")}
    train_split = training_split_metrics(evaluator, module, datamodule, best)
    stop.check()
    logger.log_metrics(train_split)
    predictions = tracking.write_predictions(
        output_dir / "test_predictions.csv",
        data.split("test"),
        module.test_predictions,
        recordings=data.info.get("recordings"),
    )
    client.log_artifact(run_id, str(predictions))
    return {**test, **train_split, **probe.metrics()}


def train(cfg: DictConfig) -> dict[str, float]:
    """One run of the composed config; returns its final metrics (``tracking.final_metrics``): the best
    checkpoint's on the test and the training split, and the linear probe's; a search trial's (``hparams_search``)
    are its best validation value alone (``fit_trial``).

    In a table sweep a cell that already has a finished run of the same config is not trained again (the run is
    counted in this sweep too), and a cell that cannot run (ImageNet weights unavailable) is recorded as such.
    SIGTERM or SIGINT ends the run KILLED and raises ``Killed`` (exit code 128 + signal number); NaN or infinite
    metrics end it FAILED (``NonFiniteMetricsError``)."""
    check_config(cfg)
    # A table cell: no other sweep trains its config meanwhile; the other DDP processes start inside rank zero's claim.
    claim = claim_cell(cfg) if launched_as_global_zero() else nullcontext()
    with StopOnSignals() as stop, claim:
        return _train(cfg, stop)


def _train(cfg: DictConfig, stop: StopOnSignals) -> dict[str, float]:
    """``train`` with its signal handlers in place."""
    tags = tracking.run_tags(cfg)
    metric = search.objective(cfg)
    if metric is not None and launched_as_global_zero():
        tags.update(search.trial_tags())
    weights = init_weights(cfg)
    if weights.fell_back:
        tags["init_effective"] = "random (ImageNet weights unavailable)"
    unavailable = weights.unavailable
    in_table = OmegaConf.select(cfg, "table") is not None
    zero = launched_as_global_zero()  # the other DDP processes start once rank zero has decided to train
    if in_table and zero:
        client, experiment_id = open_experiment(cfg)
        if unavailable:
            tracking.record_unavailable(client, experiment_id, tags, unavailable.split(":")[0])
            log.warning("%s: %s", tracking.run_name(tags), unavailable)
            return {}
        done = tracking.finished_run(client, experiment_id, tags)
        if done is not None:
            tracking.adopt_run(client, done, tags.get("sweep_id"))
            log.info(
                "%s: finished run %s has this config, not training again", tracking.run_name(tags), done.info.run_id
            )
            return tracking.final_metrics(done.data.metrics)
    output_dir = Path(cfg.paths.output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    if cfg.ckpt_path is not None:  # keep the checkpoints together, so the best one so far stays known
        OmegaConf.update(cfg, "callbacks.model_checkpoint.dirpath", str(Path(cfg.ckpt_path).resolve().parent))
    pl.seed_everything(cfg.seed, workers=True)
    warnings.filterwarnings("ignore", ".*does not have many workers.*")

    data = prepare(cfg.dataset, cfg.subset.name, cfg.modality, cfg.preparation)
    datamodule = SteeringDataModule(data, **cfg.data, sequence_length=cfg.model.sequence_length, seed=cfg.seed)
    module = build_module(cfg, data, weights.imagenet_state)
    if not in_table and zero:
        open_experiment(cfg)
    logger = instantiate(cfg.logger, run_name=tracking.run_name(tags), tags={**tags, **tracking.process_tags()})
    callbacks = [instantiate(c) for c in cfg.callbacks.values()]
    progress = cfg.trainer.enable_progress_bar and sys.stdout.isatty()  # in a log file, bars are escape codes
    trainer_kwargs = {
        "logger": logger,
        "callbacks": callbacks,
        "default_root_dir": str(output_dir),
        "enable_progress_bar": progress,
        "use_distributed_sampler": False,  # the datamodule shards each batch itself: data.batch_size is per device
    }
    trainer = instantiate(cfg.trainer, **trainer_kwargs)
    if not trainer.is_global_zero:
        return fit_only(trainer, module, datamodule, cfg.ckpt_path, stop)
    client, run_id = logger.experiment, logger.run_id
    module.run_record = run_record(cfg, data.info, run_id)
    try:
        log_inputs(logger, cfg, data, output_dir)
        if metric is not None:
            final = fit_trial(trainer, module, datamodule, cfg.ckpt_path, stop, logger, metric)
        else:
            final = fit_and_test(cfg, trainer, module, datamodule, data, output_dir, trainer_kwargs, stop)
        check_finite(tracking.run_name(tags), final)
    except BaseException as exc:
        killed = exc if isinstance(exc, Killed) else stop.killed()
        client.set_terminated(run_id, "KILLED" if killed else "FAILED")
        if killed is not None:
            log.warning("%s: %s, run %s marked KILLED", tracking.run_name(tags), killed, run_id)
        if killed is not None and killed is not exc:
            raise killed from exc  # Lightning's SIGTERMException exits 0
        raise
    client.set_terminated(run_id, "FINISHED")
    log.info(
        "%s: finished, MLflow run %s (evsteer-predict %s RECORDING replays it)", tracking.run_name(tags), run_id, run_id
    )
    return final


def sweeper_value(cfg: DictConfig) -> float:
    """The run's value for a Hydra sweeper that optimises: in a search (``hparams_search``) the trial's best
    validation value, infinite for a trial whose training diverged (its run ends FAILED; the sampler takes it for the
    worst and the search goes on, where an error would stop it), else the test RMSE (for Hydra's basic sweeper,
    which ignores it: an optimising sweeper outside a search is refused by ``search.check_search``)."""
    metric = search.objective(cfg)
    if metric is None:
        return train(cfg).get("test/rmse_deg", float("nan"))
    try:
        return train(cfg).get(search.best_key(metric), float("nan"))
    except NonFiniteMetricsError as exc:
        log.warning("%s; the search takes this trial for the worst (inf) and goes on", exc)
        return math.inf


tracking.code_version()  # the commit of the code this process loaded


@reports_user_errors
@hydra.main(version_base="1.3", config_path=CONF_SOURCE, config_name="train")
def main(cfg: DictConfig) -> float:
    """Console entry point; returns the run's value for a Hydra sweeper that optimises (``sweeper_value``)."""
    with user_errors_in_one_line():
        check_ranges(cfg)
        return sweeper_value(cfg)


if __name__ == "__main__":
    die_with_launcher()  # started by evsteer-reproduce: die with it, even if it is killed
    main()
