"""A hyperparameter search (``hparams_search=optuna``: Hydra's Optuna sweeper) in MLflow: one parent run per sweep,
each trial a child run of it (MLflow's nested runs: the child's tag ``mlflow.parentRunId``).

A trial fits and validates only, so that the test split cannot steer the search: it returns the best value of
``search.objective`` (a validation metric, minimised) over its epochs, and logs it as ``best/<objective>``. Without
test metrics a trial is never a result for tables, estimates or table sweeps (``tracking.tested_run``), and its
config (with its ``search`` node) hashes apart from every run outside a search. The parent run holds the search
space, then the best trial's params and value; it ends FINISHED with the sweep, FAILED if the sweep stops on an
error, and KILLED by a later start if its process dies (``tracking.mark_dead_runs_killed``).
"""

from __future__ import annotations

import atexit
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.experimental.callback import Callback
from mlflow.entities import Metric, Param, Run, RunTag
from mlflow.tracking import MlflowClient
from omegaconf import DictConfig, OmegaConf

from evsteer.common import set_environ
from evsteer.errors import UserError
from evsteer.training import tracking

PARENT_ENV = "EVSTEER_SEARCH_PARENT"  # the parent run's id, for the trials (launchers pass the environment on)
PARENT_TAG = "mlflow.parentRunId"  # MLflow's nested-run tag: the UI shows the trials under their parent
OBJECTIVES = ("val/rmse_deg", "val/loss")  # validation metrics, minimised


class SearchError(UserError, ValueError):
    """A hyperparameter search that cannot run as configured; raised before any work starts."""


def objective(cfg: DictConfig) -> str | None:
    """The metric a search trial minimises (``search.objective``), or None outside a search."""
    return OmegaConf.select(cfg, "search.objective")


def best_key(metric: str) -> str:
    """The key of a metric's best value over the epochs: what a trial returns and its parent compares."""
    return f"best/{metric}"


def check_search(cfg: DictConfig, multirun: bool) -> None:
    """Refuse a search config that would not search, or whose objective could see the test split."""
    metric = objective(cfg)
    if metric is None:
        sweeper = (
            OmegaConf.select(HydraConfig.get(), "sweeper._target_", default="") if HydraConfig.initialized() else ""
        )
        if multirun and "Optuna" in str(sweeper):
            raise SearchError(
                "hydra/sweeper=optuna without hparams_search=optuna: its trials would be judged on the test split; "
                "search with evsteer-train -m hparams_search=optuna ..."
            )
        return
    if not multirun:
        raise SearchError(
            "hparams_search=optuna is a sweep of trials: run it with -m (evsteer-train -m hparams_search=optuna ...)"
        )
    if OmegaConf.select(cfg, "table") is not None:
        raise SearchError(
            f"hparams_search=optuna with table={cfg.table.name}: a search's trials are no table cells; search the "
            f"cell with model=..., modality=..., subset=... instead"
        )
    if metric not in OBJECTIVES:
        raise SearchError(f"search.objective={metric}: choose a validation metric, one of {', '.join(OBJECTIVES)}")
    if cfg.trainer.limit_val_batches == 0:
        raise SearchError("trainer.limit_val_batches=0: a search trial is judged on its validation, keep it above 0")


def search_space(config: DictConfig) -> dict[str, str]:
    """The searched keys and their distributions: ``hydra.sweeper.params`` and the command line's sweep overrides
    (the sweeper searches both, the command line's last)."""
    space = {str(key): str(value) for key, value in (config.hydra.sweeper.get("params") or {}).items()}
    for override in OverridesParser.create().parse_overrides(list(config.hydra.overrides.task)):
        if override.is_sweep_override():
            space[override.key_or_group] = override.get_value_string()
    return space


def trial_tags() -> dict[str, str]:
    """A trial's tags: its parent run (set by ``SearchParentRun`` for the sweep's jobs) and its number."""
    parent = os.environ.get(PARENT_ENV)
    if not parent:
        raise SearchError(
            f"a trial of hparams_search=optuna without its parent run ({PARENT_ENV} is unset): run the search as "
            f"`evsteer-train -m hparams_search=optuna ...`, on a launcher whose jobs inherit its environment (the "
            f"default one or joblib)"
        )
    return {PARENT_TAG: parent, "search_trial": str(HydraConfig.get().job.num)}


def best_of_epochs(client: MlflowClient, run_id: str, metric: str) -> float:
    """The least value of ``metric`` the run logged over its epochs."""
    history = client.get_metric_history(run_id, metric)
    if not history:
        raise SearchError(f"run {run_id} logged no {metric}: a search trial must validate (trainer.limit_val_batches)")
    return min(m.value for m in history)


def trials(client: MlflowClient, experiment_id: str, parent_id: str) -> list[Run]:
    """The child runs of a search, oldest first."""
    return list(
        client.search_runs(
            [experiment_id],
            filter_string=f"tags.`{PARENT_TAG}` = '{parent_id}'",
            order_by=["attributes.start_time ASC"],
            max_results=50_000,
        )
    )


def best_trial(runs: Sequence[Run], metric: str) -> Run | None:
    """The finished trial of least ``best/<metric>`` (finite), if any."""
    key = best_key(metric)
    scored = [r for r in runs if r.info.status == "FINISHED" and math.isfinite(r.data.metrics.get(key, math.nan))]
    return min(scored, key=lambda r: r.data.metrics[key], default=None)


def parent_tags(config: DictConfig) -> dict[str, str]:
    """The cell's tags without its config hash (a parent computes nothing), the search's name and this process.
    ``config`` is the sweep's, with its ``hydra`` node, in the launching process, where Hydra's own resolver has
    nothing to resolve yet: the cell is that config without the node, its preset named from the node's choices."""
    cell = OmegaConf.masked_copy(config, [key for key in config if key != "hydra"])
    cell.preset = config.hydra.runtime.choices.preset
    tags = {key: value for key, value in tracking.run_tags(cell).items() if key != "config_hash"}
    return {**tags, "search": config.search.name, "search_role": "parent", **tracking.process_tags()}


def sweep_params(config: DictConfig, space: Mapping[str, str]) -> list[Param]:
    """What the parent records before the first trial: the search space, the objective and the sweeper's settings."""
    sweeper = config.hydra.sweeper
    sampler = OmegaConf.to_container(sweeper.sampler, resolve=True)
    settings = {
        "objective": config.search.objective,
        "direction": str(sweeper.direction),
        "n_trials": sweeper.n_trials,
        "sampler": sampler.get("_target_", "").rpartition(".")[2],
        "sampler.seed": sampler.get("seed"),
    }
    params = {**{f"search_space.{key}": value for key, value in space.items()}, **settings}
    return [Param(key, str(value)) for key, value in params.items()]


class SearchParentRun(Callback):
    """Hydra callback of ``hparams_search=optuna``: the parent run, created before the first trial and ended with
    the sweep (FAILED when the sweep process exits on an error before the sweep's end)."""

    def __init__(self) -> None:
        self.client: MlflowClient | None = None
        self.run_id: str | None = None
        self._restore_parent: Callable[[], None] = lambda: None

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        logger = config.logger
        experiment_id = tracking.ensure_experiment(
            logger.tracking_uri, logger.experiment_name, logger.artifact_location
        )
        self.client = MlflowClient(tracking_uri=logger.tracking_uri)
        tags = parent_tags(config)
        run = self.client.create_run(
            experiment_id, run_name=f"{config.search.name}-{tracking.run_name(tags)}", tags=tags
        )
        self.run_id = run.info.run_id
        self.client.log_batch(self.run_id, params=sweep_params(config, search_space(config)))
        self._restore_parent = set_environ(PARENT_ENV, self.run_id)
        atexit.register(self._fail)

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        self._restore_parent()
        client, run_id = self.client, self.run_id
        metric = config.search.objective
        experiment_id = client.get_run(run_id).info.experiment_id
        runs = trials(client, experiment_id, run_id)
        best = best_trial(runs, metric)
        finished = sum(r.info.status == "FINISHED" for r in runs)
        now = int(time.time() * 1000)
        metrics = [Metric("n_trials_finished", finished, now, 0)]
        params, tags = [], []
        if best is not None:
            params = [Param(f"best.{key}", best.data.params.get(key, "")) for key in search_space(config)]
            metrics.append(Metric(best_key(metric), best.data.metrics[best_key(metric)], now, 0))
            tags = [RunTag("best_trial_run_id", best.info.run_id), RunTag("best_trial", best.data.tags["search_trial"])]
        client.log_batch(run_id, metrics=metrics, params=params, tags=tags)
        client.set_terminated(run_id, "FINISHED")
        atexit.unregister(self._fail)
        self.run_id = None

    def _fail(self) -> None:
        """At exit of a sweep process that never reached the sweep's end: the parent run FAILED."""
        if self.run_id is not None:
            self.client.set_terminated(self.run_id, "FAILED")
