"""Select the runs of one table sweep from the MLflow store and reduce them to one value per cell.

A run belongs to every sweep listed in its ``sweeps`` tag (a resumed sweep adopts the finished runs it skipped).
Per cell and seed only the latest finished run counts, so a cell re-run never shows up twice; failed or unfinished
runs are ignored, and so are finished runs without finite test metrics (``tracking.tested_run``); a finished run
tagged ``unavailable`` (for example ImageNet weights that could not be had) makes the cell say why instead of showing
a number.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np
from mlflow.entities import Run
from mlflow.tracking import MlflowClient

from evsteer.tables.spec import TableSpec
from evsteer.training.tracking import tested_run

METRICS = ("eva", "rmse_deg")
# Whose metric a cell reports: the model's on the test split (the table's number), the model's on its training
# split, and the linear probe's on the test split; each is the prefix of the MLflow metric keys.
EVALUATIONS = {"test": "test/", "train": "train/", "probe": "probe/test/"}


@dataclass
class Cell:
    """Our result for one (row, column): mean and std over seeds of each metric of each evaluation (the test split
    by default, see ``EVALUATIONS``), or why there is none."""

    runs: list[Run] = field(default_factory=list)
    unavailable: str | None = None

    def mean(self, metric: str, evaluation: str = "test") -> float | None:
        values = self.values(metric, evaluation)
        return float(np.mean(values)) if values else None

    def std(self, metric: str, evaluation: str = "test") -> float | None:
        values = self.values(metric, evaluation)
        return float(np.std(values, ddof=1)) if len(values) > 1 else None

    def values(self, metric: str, evaluation: str = "test") -> list[float]:
        if metric not in METRICS:
            raise KeyError(f"no metric '{metric}' (metrics: {', '.join(METRICS)})")
        key = EVALUATIONS[evaluation] + metric
        return [r.data.metrics[key] for r in self.runs if key in r.data.metrics]

    @property
    def below_probe(self) -> bool:
        """Whether the model's mean test EVA falls below the linear probe's on the same samples."""
        ours, probe = self.mean("eva"), self.mean("eva", "probe")
        return ours is not None and probe is not None and ours < probe

    @property
    def seeds(self) -> list[str]:
        return sorted(r.data.tags.get("seed", "?") for r in self.runs)


@dataclass
class TableResult:
    """One sweep of a table reduced to its cells, with the runs it was reduced from (for the header)."""

    spec: TableSpec
    sweep_id: str | None
    cells: dict[tuple[str, str], Cell]
    runs: list[Run]

    @property
    def complete(self) -> bool:
        return all(c.runs or c.unavailable for c in self.cells.values())

    def tag_values(self, tag: str) -> list[str]:
        """The distinct values of a tag over the selected runs."""
        return sorted({r.data.tags[tag] for r in self.runs if tag in r.data.tags})


def sweeps_of(run: Run) -> set[str]:
    """The sweeps a run counts in: the one that made it and those that adopted it."""
    tags = run.data.tags
    found = {s for s in tags.get("sweeps", "").split(",") if s}
    if tags.get("sweep_id"):
        found.add(tags["sweep_id"])
    return found


def table_runs(client: MlflowClient, table: str) -> list[Run]:
    """All finished runs tagged with this table, in every experiment of the store."""
    experiments = [e.experiment_id for e in client.search_experiments()]
    if not experiments:
        return []
    return list(
        client.search_runs(
            experiments, filter_string=f"tags.table = '{table}' and attributes.status = 'FINISHED'", max_results=50_000
        )
    )


def reduce_cells(spec: TableSpec, runs: list[Run]) -> dict[tuple[str, str], Cell]:
    """One Cell per table cell: the latest finished run with a result (or an unavailable record) of each
    (cell, seed)."""
    latest: dict[tuple[str, str, str], Run] = {}
    results = (r for r in runs if r.data.tags.get("unavailable") or tested_run(r))
    for run in sorted(results, key=lambda r: r.info.start_time or 0):
        tags = run.data.tags
        latest[(tags.get("row", ""), tags.get("column", ""), tags.get("seed", ""))] = run
    cells = {key: Cell() for key in spec.cells}
    for (row, column, _seed), run in latest.items():
        cell = cells.get((row, column))
        if cell is None:
            continue
        if run.data.tags.get("unavailable"):
            cell.unavailable = run.data.tags["unavailable"]
        else:
            cell.runs.append(run)
    return cells


def collect(client: MlflowClient, spec: TableSpec, sweep_id: str | None = None) -> TableResult:
    """The table of one sweep: the one given, else the latest complete sweep, else the latest sweep at all."""
    runs = table_runs(client, spec.name)
    by_sweep: dict[str, list[Run]] = defaultdict(list)
    for run in runs:
        for sweep in sweeps_of(run):
            by_sweep[sweep].append(run)
    if sweep_id is not None:
        if sweep_id not in by_sweep:
            raise ValueError(
                f"no finished runs of {spec.name} in sweep '{sweep_id}' "
                f"(sweeps: {', '.join(sorted(by_sweep)) or 'none'})"
            )
        chosen = sweep_id
    elif not by_sweep:
        return TableResult(spec, None, {key: Cell() for key in spec.cells}, [])
    else:

        def started(sweep: str) -> int:
            return max(r.info.start_time or 0 for r in by_sweep[sweep])

        ordered = sorted(by_sweep, key=started, reverse=True)
        complete = [s for s in ordered if TableResult(spec, s, reduce_cells(spec, by_sweep[s]), by_sweep[s]).complete]
        chosen = complete[0] if complete else ordered[0]
    selected = by_sweep[chosen]
    return TableResult(spec, chosen, reduce_cells(spec, selected), selected)
