"""MLflow tracking: the store and experiment, run name and tags, the config hash, and what a run logs.

The store is ``logger.tracking_uri`` (``sqlite:///<project root>/mlflow.db`` by default, or a server URI); each
dataset has its own experiment whose artifact location is pinned when it is created (``logger.artifact_location``).
Each run names the process that trains it (host, pid and its start time), so that a later start can mark KILLED the
runs that a dead process left RUNNING.
"""

from __future__ import annotations

import csv
import functools
import logging
import math
import os
import shlex
import socket
import subprocess
import sys
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from hydra.experimental.callback import Callback
from hydra.utils import get_class
from mlflow.entities import RunTag
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient
from omegaconf import DictConfig, OmegaConf

from evsteer.common import START_TIME_SLACK_S, process_start_time, set_environ, stable_hash
from evsteer.paths import CHECKOUT
from evsteer.training.store import create_store

log = logging.getLogger(__name__)

COMMAND_ENV = "EVSTEER_COMMAND"  # the command a run records as the one that launched it (evsteer-reproduce sets it)
TRAIN_ENTRY_POINTS = ("evsteer-train", "train.py")  # sys.argv[0] of evsteer-train and python -m evsteer.training.train

# Keys that say where things go or how fast they run, not what is computed: left out of ``config_hash``.
BOOKKEEPING_KEYS = (
    "hydra",
    "paths",
    "logger",
    "ckpt_path",
    "table.sweep_id",
    "data.num_workers",
    "data.eval_batch_size",
    "trainer.enable_progress_bar",
    "trainer.strategy",  # ddp and ddp_spawn compute the same
    "trainer.log_every_n_steps",
    "callbacks.model_checkpoint.dirpath",
    "callbacks.model_checkpoint.verbose",
    "callbacks.channels_last_evaluation",
    "callbacks.slim_checkpoints",
    "preparation.cache_dir",
    "preparation.n_jobs",
    "preparation.read_span_s",
    "preparation.chunk_windows",
    "preparation.compression",
    "preparation.compression_level",
    "dataset.n_jobs",
)

# Keys added after runs were made, hashed only away from the value those runs had, so that their hashes stay.
HASHED_AWAY_FROM = {
    "trainer.num_nodes": 1,
    "trainer.sync_batchnorm": False,
    "modality.window_events": None,
    "preparation.split.mode": "alternating",
    "preparation.split.train_fraction": 0.7,
    "optimizer.weight_decay": 0.0,
}


def ensure_experiment(tracking_uri: str, name: str, artifact_location: str | None) -> str:
    """Id of experiment ``name``, created on first use with a pinned artifact location; the store itself is created
    first, once, under a file lock (``store.create_store``)."""
    create_store(tracking_uri)
    client = MlflowClient(tracking_uri=tracking_uri)
    experiment = client.get_experiment_by_name(name)
    if experiment is not None:
        return experiment.experiment_id
    try:
        return client.create_experiment(name, artifact_location=artifact_location)
    except MlflowException:  # created meanwhile by a parallel job
        experiment = client.get_experiment_by_name(name)
        if experiment is None:
            raise
        return experiment.experiment_id


class CreateExperiment(Callback):
    """Hydra callback: create the store and the experiment once in the launching process of a multirun, before its
    jobs start (jobs launched apart, by hand or by a scheduler, are serialised by the store's lock instead). It also
    puts the sweep's command in ``EVSTEER_COMMAND`` for the sweep's jobs, and takes it out when the sweep ends."""

    def __init__(self) -> None:
        self._restore_command: Callable[[], None] = lambda: None

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        self._restore_command = set_environ(COMMAND_ENV, launch_command())  # a launcher's job names the command
        ensure_experiment(config.logger.tracking_uri, config.logger.experiment_name, config.logger.artifact_location)

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        self._restore_command()


def config_hash(cfg: DictConfig, exclude: Sequence[str] = BOOKKEEPING_KEYS) -> str:
    """Hash of the resolved config without its bookkeeping keys: equal for runs that compute the same thing (the
    seed included), so that a sweep can skip cells that already have a finished run. Values built from ``paths``
    enter by name (``<data_dir>/...``), so the hash does not depend on where the project lives."""
    cfg = OmegaConf.create(OmegaConf.to_container(cfg, resolve=False))
    for key in cfg.get("paths", {}):
        cfg.paths[key] = f"<{key}>"
    container = OmegaConf.to_container(cfg, resolve=True)
    unset = object()
    for dotted in (*exclude, *HASHED_AWAY_FROM):
        *parents, leaf = dotted.split(".")
        node = container
        for key in parents:
            node = node.get(key) if isinstance(node, dict) else None
        if isinstance(node, dict) and (dotted in exclude or node.get(leaf, unset) == HASHED_AWAY_FROM[dotted]):
            node.pop(leaf, None)
    return stable_hash(container)


@functools.cache
def code_version(paths: tuple[str, ...] = ("evsteer", "conf", "experiments")) -> str:
    """The commit the code runs from (``-dirty`` when the files under ``paths`` differ from it, new files included),
    or ``unknown`` (an installed wheel: its folder may lie inside some other git checkout); read once per process,
    when the code was loaded, so that every job of a sweep names the code it really ran."""
    root = CHECKOUT
    if root is None:
        return "unknown"
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short=12", "HEAD"], cwd=root, capture_output=True, text=True, check=True, timeout=10
        ).stdout.strip()
        dirty = bool(
            subprocess.run(
                ["git", "status", "--porcelain", "--", *paths],
                cwd=root,
                capture_output=True,
                text=True,
                check=True,
                timeout=10,
            ).stdout.strip()
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return commit + ("-dirty" if dirty else "")


def launch_command() -> str:
    """The command that launched this run: the table command when evsteer-reproduce started it, the multirun
    command in the job of a launcher that passes on the environment (``CreateExperiment`` puts it there), else this
    process's command line, or in a worker of a launcher whose command line is its own (a Ray worker) this job's."""
    command = os.environ.get(COMMAND_ENV)
    if command:
        return command
    if Path(sys.argv[0]).name in TRAIN_ENTRY_POINTS or not HydraConfig.initialized():
        return "evsteer-train " + shlex.join(sys.argv[1:])
    return "evsteer-train " + shlex.join(HydraConfig.get().overrides.task)


def run_tags(cfg: DictConfig) -> dict[str, str]:
    """The tags that tables select runs by; ``table``, ``row``, ``column``, ``sweep_id`` come from ``cfg.table``."""
    tags = {
        "dataset": cfg.dataset.name,
        "dataset_kind": get_class(cfg.dataset._target_).kind,
        "git_commit": code_version(),
        "command": launch_command(),
        "subset": cfg.subset.name,
        "modality": cfg.modality.name,
        "window_ms": f"{cfg.modality.window_ms:g}",
        "model": cfg.model.name,
        "init": cfg.init.name,
        "preparation": cfg.preparation.name,
        "preset": cfg.preset,
        "seed": cfg.seed,
        "config_hash": config_hash(cfg),
    }
    if tags["dataset_kind"] == "synthetic":
        tags["dataset_size"] = cfg.dataset.size
    if cfg.modality.get("window_events") is not None:
        tags["window_events"] = str(cfg.modality.window_events)
    table = OmegaConf.select(cfg, "table")
    if table is not None:
        for key in ("name", "row", "column", "sweep_id"):
            value = table.get(key)
            if value is not None:
                tags["table" if key == "name" else key] = value
        if table.get("sweep_id"):
            tags["sweeps"] = table.sweep_id
    return {key: str(value) for key, value in tags.items()}


def tested_run(run: Any) -> bool:
    """Whether a finished run holds a result: test metrics, all of its final metrics finite, and no ``unavailable``
    tag. Resuming, estimating and tables take only such runs as done (a NaN run is never a result)."""
    metrics = run.data.metrics
    return (
        "test/rmse_deg" in metrics and not non_finite(final_metrics(metrics)) and not run.data.tags.get("unavailable")
    )


def finished_run(client: MlflowClient, experiment_id: str, tags: Mapping[str, str]) -> Any | None:
    """The latest finished run that computed this config (same ``config_hash`` and the same effective init: a
    random-init fallback never stands in for ImageNet weights) and has finite test metrics, if any."""
    runs = client.search_runs(
        [experiment_id],
        filter_string=f"tags.config_hash = '{tags['config_hash']}' and attributes.status = 'FINISHED'",
        order_by=["attributes.start_time DESC"],
    )
    return next(
        (r for r in runs if tested_run(r) and r.data.tags.get("init_effective") == tags.get("init_effective")),
        None,
    )


def non_finite(metrics: Mapping[str, float]) -> list[str]:
    """The keys of the NaN or infinite values (MLflow's SQL store keeps an infinite metric as +-float max)."""
    return sorted(k for k, v in metrics.items() if not math.isfinite(v) or abs(v) >= sys.float_info.max)


def process_tags() -> dict[str, str]:
    """This process as run tags (``host``, ``pid`` and its start time ``pid_started``), so that a later start can
    tell a run whose process died (or whose pid now belongs to another process) from one still running."""
    pid = os.getpid()
    return {"host": socket.gethostname(), "pid": str(pid), "pid_started": repr(process_start_time(pid))}


def process_alive(pid: int, started: float) -> bool:
    """Whether process ``pid`` runs and is the one that started at ``started`` (not a later one given its pid); one
    that cannot be looked at counts as alive, so that its run is left alone."""
    now_started = process_start_time(pid)
    return now_started is not None and (math.isinf(now_started) or abs(now_started - started) < START_TIME_SLACK_S)


def mark_dead_runs_killed(client: MlflowClient, experiment_id: str) -> list[str]:
    """Mark KILLED, with a log line each, the RUNNING runs of this host whose process is gone (killed with SIGKILL,
    or its machine went down); runs of other hosts, or without process tags, are left alone. Returns their ids."""
    host = socket.gethostname()
    runs = client.search_runs(
        [experiment_id], filter_string=f"attributes.status = 'RUNNING' and tags.host = '{host}'", max_results=50_000
    )
    dead = [
        r
        for r in runs
        if {"pid", "pid_started"} <= r.data.tags.keys()
        and not process_alive(int(r.data.tags["pid"]), float(r.data.tags["pid_started"]))
    ]
    for run in dead:
        client.set_terminated(run.info.run_id, "KILLED")
        log.warning(
            "run %s (%s) was left RUNNING by process %s on %s, which is gone: marked KILLED",
            run.info.run_id,
            run.info.run_name,
            run.data.tags["pid"],
            host,
        )
    return [r.info.run_id for r in dead]


def final_metrics(metrics: Mapping[str, float]) -> dict[str, float]:
    """A run's final evaluation among its metrics: the best checkpoint's ``test/...`` and ``train/rmse_deg``,
    ``train/eva`` (not the per-epoch ``train/loss``), and the linear probe's ``probe/...``."""
    final = ("train/rmse_deg", "train/eva")
    return {k: float(v) for k, v in metrics.items() if k.startswith(("test/", "probe/")) or k in final}


def adopt_run(client: MlflowClient, run: Any, sweep_id: str | None) -> None:
    """Count a finished run in another sweep too (a resumed table sweep skips the cells it already has)."""
    if not sweep_id:
        return
    sweeps = [s for s in run.data.tags.get("sweeps", run.data.tags.get("sweep_id", "")).split(",") if s]
    if sweep_id not in sweeps:
        client.set_tag(run.info.run_id, "sweeps", ",".join([*sweeps, sweep_id]))


def record_unavailable(client: MlflowClient, experiment_id: str, tags: Mapping[str, str], reason: str) -> str:
    """A finished run without metrics that says why this cell could not run (tables show the reason). One per
    config: a re-run of the cell updates its record (the reason, the commit, and the sweep it now counts in) instead
    of adding another."""
    record = unavailable_record(client, experiment_id, tags["config_hash"])
    if record is None:
        run = client.create_run(experiment_id, run_name=run_name(tags), tags={**tags, "unavailable": reason})
        client.set_terminated(run.info.run_id, "FINISHED")
        return run.info.run_id
    kept = ("sweep_id", "sweeps")  # the sweeps it counted in stay; adopt_run adds this one
    fresh = {key: value for key, value in {**tags, "unavailable": reason}.items() if key not in kept}
    client.log_batch(record.info.run_id, tags=[RunTag(key, value) for key, value in fresh.items()])
    adopt_run(client, record, tags.get("sweep_id"))
    return record.info.run_id


def unavailable_record(client: MlflowClient, experiment_id: str, config_hash: str) -> Any | None:
    """The latest record that this config could not run, if any."""
    runs = client.search_runs(
        [experiment_id],
        filter_string=f"tags.config_hash = '{config_hash}' and attributes.status = 'FINISHED'",
        order_by=["attributes.start_time DESC"],
    )
    return next((r for r in runs if r.data.tags.get("unavailable")), None)


def run_name(tags: Mapping[str, str]) -> str:
    """Readable run name from the composed choices, e.g. ``resnet50-random-events50ms-day_sun-cpu-seed0`` (windows of
    N events: ``events_fixed_count23000ev``); a run whose ImageNet weights were unavailable and that fell back to
    random init says so (``imagenet-fallback-random``), and a hyperparameter search's trial ends with its number
    (``-trial3``)."""
    init = tags["init"]
    if tags.get("init_effective", "").startswith("random") and init != "random":
        init = f"{init}-fallback-random"
    window = f"{tags['window_events']}ev" if "window_events" in tags else f"{tags['window_ms']}ms"
    trial = f"-trial{tags['search_trial']}" if "search_trial" in tags else ""
    return (
        f"{tags['model']}-{init}-{tags['modality']}{window}-{tags['subset']}-{tags['preset']}-seed{tags['seed']}{trial}"
    )


def flat_params(cfg: DictConfig) -> dict[str, Any]:
    """The resolved config as MLflow params with dotted keys, as on the command line (``model.net.arch``)."""

    def walk(node: Any, prefix: str) -> Iterator[tuple[str, Any]]:
        if isinstance(node, dict) and node:
            for key, value in node.items():
                yield from walk(value, f"{prefix}{key}.")
        else:
            yield prefix[:-1], node

    return dict(walk(OmegaConf.to_container(cfg, resolve=True), ""))


def write_predictions(
    path: Path, samples: Any, predictions: Mapping[str, Any], recordings: Sequence[str] | None = None
) -> Path:
    """The test predictions as CSV (time, truth, prediction, speed, and where each sample comes from) for the
    figures; ``recordings`` names the recording indices of ``samples.recording``."""
    index = predictions["index"]
    recording = samples.recording[index]
    if recordings is not None:
        recording = [Path(recordings[int(r)]).name for r in recording]
    columns = {
        "recording": recording,
        "t_us": samples.t_us[index],
        "truth_deg": predictions["truth_deg"],
        "prediction_deg": predictions["prediction_deg"],
        "speed_kmh": samples.speed_kmh[index],
        "sequence": samples.sequence[index],
    }
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(columns)
        writer.writerows(zip(*columns.values()))
    return path
