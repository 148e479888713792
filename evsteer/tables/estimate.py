"""Estimate a table sweep before it starts: which jobs of its grid still have to train, and for how long.

The jobs are those Hydra's basic sweeper makes of the table's ``hydra.sweeper.params`` and the command line. A job
needs no training where the store has a finished, tested run with its config hash (the sweep then adopts that run,
see ``evsteer.training.tracking.finished_run``; here the effective init is not compared, so a cell that fell back
to random init counts as done even if ImageNet weights have turned up since, and a cell that will be recorded as
unavailable counts as a run). A run's time is the mean duration of the finished, tested runs of the same model and
preset in the store, else the measured cpu-preset time below.
"""

from __future__ import annotations

import itertools
import statistics
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

from hydra.core.override_parser.overrides_parser import OverridesParser
from mlflow.tracking import MlflowClient
from omegaconf import DictConfig

from evsteer.tables.spec import compose_job, compose_train
from evsteer.training.store import create_store
from evsteer.training.tracking import run_tags, tested_run

# Seconds per run with the cpu preset on 2 idle cores, on the default of generator version 4 (results/README.md):
# ResNet50 ~222 s (the mean of Table 1's 15 runs at 3c7015f: 354 s at 10 ms down to 154 s at 200 ms, the test split
# growing with 1/T), ResNet18 ~80 s (the learning curve's 16-minute runs), PilotNet ~33 s and CNN-LSTM ~89 s (Table 6
# at a4c7dba, whose test split is the whole dataset's).
MEASURED_CPU_SECONDS = {"resnet50": 222.0, "resnet18": 80.0, "pilotnet": 33.0, "cnn_lstm": 89.0}


def sweep_jobs(args: Sequence[str]) -> list[list[str]]:
    """The task overrides of each job of the multirun ``evsteer-train ARGS`` starts: the config's sweeper params,
    replaced or extended by the command line's non-Hydra overrides, as the basic sweeper combines them."""
    parser = OverridesParser.create()
    parsed = parser.parse_overrides(list(args))
    plain = [o.input_line for o in parsed if not o.is_sweep_override()]
    params = compose_train(plain, with_hydra=True).hydra.sweeper.params
    task = [o.input_line for o in parsed if not o.key_or_group.startswith("hydra")]
    choices: dict[str, list[str]] = {}  # a later override of a key replaces an earlier one
    for o in parser.parse_overrides([f"{k}={v}" for k, v in params.items()] + task):
        key = o.get_key_element()
        values = o.sweep_string_iterator() if o.is_sweep_override() else [o.get_value_element_as_str()]
        choices[key] = [f"{key}={v}" for v in values]
    return [list(job) for job in itertools.product(*choices.values())]


def job_tags(job: Sequence[str]) -> dict[str, str]:
    """The tags (the config hash among them) the run of a job gets, from the config the job composes."""
    return run_tags(compose_job(job))


def format_duration(seconds: float) -> str:
    """``42 s``, ``3.5 min`` or ``1.2 h``."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    return f"{seconds / 60:.1f} min" if seconds < 5400 else f"{seconds / 3600:.1f} h"


@dataclass
class Estimate:
    """The jobs of a sweep, those still to train per (model, preset), and the time per run of each."""

    jobs: int
    to_train: Counter[tuple[str, str]]
    per_run: dict[tuple[str, str], tuple[float | None, str]]  # seconds (None: unknown) and where they come from
    fallback_weights: dict[str, str | None] = field(default_factory=dict)  # arch -> init.weights_path, of the jobs
    # that ask for ImageNet weights with init.fallback=random
    configs: list[DictConfig] = field(default_factory=list, repr=False)  # each job's composed config, in job order

    @property
    def seconds(self) -> float:
        """The time of the runs to train whose time per run is known."""
        return sum(n * (self.per_run[key][0] or 0.0) for key, n in self.to_train.items())

    def duration(self) -> str:
        """About how long the runs to train take: ``about 3.5 min``, ``nothing to train``, ``unknown``."""
        if not self.to_train:
            return "nothing to train"
        if all(self.per_run[key][0] is None for key in self.to_train):
            return "unknown"
        partly = any(self.per_run[key][0] is None for key in self.to_train)
        return f"about {format_duration(self.seconds)}" + (" and more" if partly else "")

    def describe(self) -> str:
        """One line: how many runs, how many to train, and about how long each and all take."""
        n = sum(self.to_train.values())
        line = (
            f"{self.jobs} runs in the grid, {n} to train, {self.jobs - n} already finished (a run of the same config)"
        )
        if n == 0:
            return line + ": nothing to train"
        times = []
        for (model, preset), count in self.to_train.items():
            seconds, why = self.per_run[(model, preset)]
            each = "time unknown" if seconds is None else f"{format_duration(seconds)} each"
            times.append(f"{count} x {model}, {each} ({why})")
        return (
            f"{line}; {self.duration()}, one run after another, not counting data generation or sample caches: "
            + "; ".join(times)
        )


def run_seconds(client: MlflowClient, experiments: list[str], model: str, preset: str) -> tuple[float | None, str]:
    """The time of one run of ``model`` with ``preset``, and where that number comes from."""
    runs = (
        client.search_runs(
            experiments,
            filter_string=f"tags.model = '{model}' and tags.preset = '{preset}' and attributes.status = 'FINISHED'",
            max_results=1000,
        )
        if experiments
        else []
    )
    durations = [(r.info.end_time - r.info.start_time) / 1000 for r in runs if tested_run(r)]
    if durations:
        return statistics.mean(durations), f"mean of {len(durations)} finished {model} {preset} runs in the store"
    if preset == "cpu" and model in MEASURED_CPU_SECONDS:
        return MEASURED_CPU_SECONDS[model], "measured cpu-preset time, results/README.md"
    return None, f"no finished {model} {preset} run in the store"


def trained(client: MlflowClient, experiments: list[str], config_hash: str) -> bool:
    """Whether the store has a finished, tested run with this config hash (which names the dataset, and so the
    experiment)."""
    runs = client.search_runs(
        experiments, filter_string=f"tags.config_hash = '{config_hash}' and attributes.status = 'FINISHED'"
    )
    return any(tested_run(r) for r in runs)


def estimate(tracking_uri: str, args: Sequence[str]) -> Estimate:
    """The estimate of the multirun ``evsteer-train ARGS`` whose runs go to this store (created here if new, once,
    under its lock: the sweep is about to make its runs in it)."""
    create_store(tracking_uri)
    client = MlflowClient(tracking_uri=tracking_uri)
    experiments = [e.experiment_id for e in client.search_experiments()]
    jobs = sweep_jobs(args)
    to_train: Counter[tuple[str, str]] = Counter()
    fallback_weights: dict[str, str | None] = {}
    configs = [compose_job(job) for job in jobs]
    for cfg in configs:
        tags = run_tags(cfg)
        if not experiments or not trained(client, experiments, tags["config_hash"]):
            to_train[(tags["model"], tags["preset"])] += 1
        if cfg.init.pretrained and cfg.init.get("fallback") == "random":
            fallback_weights.setdefault(cfg.model.net.arch, cfg.init.weights_path)
    per_run = {key: run_seconds(client, experiments, *key) for key in to_train}
    return Estimate(len(jobs), to_train, per_run, fallback_weights, configs)
