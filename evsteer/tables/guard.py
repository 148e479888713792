"""Never write a table without a number over one that may have them; keep a committed table that has more seeds or
more finished cells than a new one, and compare the two.

A table's coverage is its most seeds over cells and its number of finished cells (status ``ok`` in its CSV). A new
table with less of either goes beside the committed one, into ``<results>/local/``, unless it is forced; the
comparison then says where each new number falls against the committed mean ± std.
"""

from __future__ import annotations

import csv
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from evsteer.tables.aggregate import TableResult
from evsteer.tables.render import OK, cell_status

LOCAL = "local"  # where a table goes that would replace a fuller one (git-ignored)
METRICS = {"eva": ("EVA", 3, ""), "rmse_deg": ("RMSE", 2, "°")}  # label, digits and unit, as in the tables


@dataclass(frozen=True)
class Coverage:
    """How much a table shows: the most seeds of any cell, and how many cells have a number."""

    seeds: int
    finished: int

    def __str__(self) -> str:
        return (
            f"{self.seeds} seed{'s' * (self.seeds != 1)} and {self.finished} finished cell{'s' * (self.finished != 1)}"
        )


@dataclass(frozen=True)
class Committed:
    """A table already written: its CSV path and rows by (row, column, metric)."""

    path: Path
    rows: dict[tuple[str, str, str], dict[str, str]]

    @property
    def coverage(self) -> Coverage:
        seeds = max((int(r["n_seeds"]) for r in self.rows.values()), default=0)
        finished = {(row, col) for (row, col, _), r in self.rows.items() if r["status"] == OK}
        return Coverage(seeds, len(finished))


def read_committed(path: Path) -> Committed | None:
    """The table written at ``path`` (a table CSV), or None where there is none."""
    if not path.is_file():
        return None
    with open(path, newline="") as f:
        return Committed(path, {(r["row"], r["column"], r["metric"]): r for r in csv.DictReader(f)})


def coverage(result: TableResult) -> Coverage:
    """The coverage of a new table, counted as its CSV will count it."""
    seeds = max((len(c.values(m)) for c in result.cells.values() for m in METRICS), default=0)
    return Coverage(seeds, sum(cell_status(c) == OK for c in result.cells.values()))


class NothingToWrite(ValueError):
    """A table whose store has no finished run for any of its cells."""


def require_numbers(result: TableResult, store: str) -> None:
    """Refuse a table in which no cell has a number: written, it would only say 'missing' (or 'n/a'), perhaps over
    a committed table that has them."""
    if coverage(result).finished:
        return
    name = result.spec.name
    if not result.runs:
        raise NothingToWrite(
            f"{name}: the store {store} has no finished run of {name}, nothing written: make them with "
            f"evsteer-reproduce {name}, or give the store that has them with --tracking-uri"
        )
    reasons = sorted({c.unavailable for c in result.cells.values() if c.unavailable})
    raise NothingToWrite(
        f"{name}: sweep {result.sweep_id} in {store} has no cell with a number"
        f"{' (unavailable: ' + '; '.join(reasons) + ')' if reasons else ''}, nothing written: "
        f"choose another sweep with --sweep, or run the table again with evsteer-reproduce {name}"
    )


def keeps(committed: Committed | None, result: TableResult) -> bool:
    """Whether the committed table has more seeds or more finished cells than ``result``, so it must stay."""
    if committed is None:
        return False
    old, new = committed.coverage, coverage(result)
    return old.seeds > new.seeds or old.finished > new.finished


def verdict(value: float, mean: float, std: float | None) -> str:
    """Where ``value`` falls against ``mean`` ± ``std``."""
    if not std:
        return "equal" if value == mean else "no committed std to compare with"
    distance = abs(value - mean) / std
    return "within 1 std" if distance <= 1 else "within 2 std" if distance <= 2 else "outside 2 std"


def comparison(result: TableResult, committed: Committed) -> list[str]:
    """One line per cell and metric that both tables have: the new value, the committed mean ± std, the verdict;
    then how many fell where."""
    spec = result.spec
    labels = {r.key: r.label for r in spec.rows}
    columns = {c.key: c.label for c in spec.columns}
    lines, counts = [], Counter()
    for (row, col), cell in result.cells.items():
        for metric, (label, digits, unit) in METRICS.items():
            new, old = cell.mean(metric), committed.rows.get((row, col, metric))
            if new is None or old is None or old["status"] != OK:
                continue
            mean, std = float(old["ours_mean"]), float(old["ours_std"]) if old["ours_std"] else None
            found = verdict(new, mean, std)
            counts[found] += 1
            where = labels[row] + (f" / {columns[col]}" if len(columns) > 1 else "")
            spread = f" ± {std:.{digits}f}" if std is not None else ""
            lines.append(
                f"  {where}, {label}: new {new:.{digits}f}{unit}, kept {mean:.{digits}f}{unit}{spread} "
                f"({old['n_seeds']} seeds): {found}"
            )
    if counts:
        lines.append("  in all: " + ", ".join(f"{n} {found}" for found, n in counts.most_common()))
    return lines
