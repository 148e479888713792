"""Write a table as Markdown (for reading) and CSV (for tools), our numbers beside the paper's."""

from __future__ import annotations

import csv
import datetime as dt
from pathlib import Path

from evsteer.tables.aggregate import Cell, TableResult

MISSING = "missing"
OK = "ok"
NOT_LOGGED = "–"  # a metric the cell's runs do not have (runs made before it was logged)
BELOW_PROBE = "†"  # after a test EVA below the linear probe's


def cell_status(cell: Cell) -> str:
    """A cell's status in the CSV: ``ok`` (a number), ``missing`` (no finished run) or why it is unavailable."""
    return "unavailable: " + cell.unavailable if cell.unavailable else (OK if cell.runs else MISSING)


def _metric(cell: Cell, metric: str, digits: int, evaluation: str = "test") -> str:
    if cell.unavailable:
        return f"n/a ({cell.unavailable})"
    mean = cell.mean(metric, evaluation)
    if mean is None:
        return MISSING
    std = cell.std(metric, evaluation)
    unit = "°" if metric == "rmse_deg" else ""
    return f"{mean:.{digits}f}{unit}" + (f" ± {std:.{digits}f}" if std is not None else "")


def _test_eva(cell: Cell) -> str:
    """The table's number: the test EVA, marked where it is below the linear probe's."""
    return _metric(cell, "eva", 3) + (f" {BELOW_PROBE}" if cell.below_probe else "")


def _train_and_probe_eva(cell: Cell) -> str:
    """``train / probe``: the model's EVA on its training split (mean ± std) and the probe's test EVA (its mean: the
    probe does not depend on the seed); empty where the cell has no number."""
    if cell.unavailable or not cell.runs:
        return ""
    train = _metric(cell, "eva", 3, "train") if cell.values("eva", "train") else NOT_LOGGED
    probe = cell.mean("eva", "probe")
    return f"{train} / {NOT_LOGGED if probe is None else f'{probe:.3f}'}"


def probe_note(result: TableResult) -> str:
    """What the train / probe column shows, and how many cells fall below the probe."""
    measured = [c for c in result.cells.values() if c.mean("eva") is not None and c.mean("eva", "probe") is not None]
    below = sum(c.below_probe for c in measured)
    return (
        "EVA train / probe: the model's EVA on its training split (best checkpoint, no augmentation) and the test "
        "EVA of a linear probe on the same samples (ridge regression on the inputs average-pooled to a small grid, "
        f"`evsteer-probe`); {BELOW_PROBE} marks a test EVA below the probe's ({below} of {len(measured)} cells)."
    )


def header_lines(result: TableResult, command: str) -> list[str]:
    """What produced the numbers: data, preset, seeds, init, commit, date and the commands."""
    kinds = result.tag_values("dataset_kind")
    data = ", ".join(result.tag_values("dataset")) or "unknown"
    if kinds:
        data += f" ({' / '.join('synthetic recordings' if k == 'synthetic' else 'real recordings' for k in kinds)}"
        sizes = result.tag_values("dataset_size")
        data += f", size {', '.join(sizes)})" if sizes else ")"
    inits = result.tag_values("init_effective") or result.tag_values("init")
    lines = [
        f"- Dataset: {data}",
        f"- Training preset: {', '.join(result.tag_values('preset')) or 'unknown'}",
        f"- Preparation: {', '.join(result.tag_values('preparation')) or 'unknown'}",
        f"- Seeds: {', '.join(result.tag_values('seed')) or 'none'}",
        f"- Initialisation: {'; '.join(inits) or 'unknown'}",
        f"- Commit: {', '.join(result.tag_values('git_commit')) or 'unknown'}",
        f"- Sweep: {result.sweep_id or 'none'} ({len(result.runs)} finished runs)",
        f"- Produced by: {', '.join(f'`{c}`' for c in result.tag_values('command')) or 'unknown'}",
        f"- Table written {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC by `{command}`",
    ]
    if "synthetic" in kinds and not result.spec.is_study:
        lines.append(
            "- These are numbers on synthetic recordings: they are not, and do not estimate, the paper's "
            "numbers on DDD17 (shown beside them for the ranking only)."
        )
    if result.spec.is_study:
        lines.append("- A study of ours: the paper has no such table.")
    return lines


def table_lines(result: TableResult) -> list[str]:
    """The table as in the paper (rows and columns), each metric as ours beside the paper's, and its missing cells."""
    spec = result.spec
    with_input = any(r.input for r in spec.rows)
    head = [spec.row_header] + (["Input"] if with_input else [])
    paper = not spec.is_study
    for col in spec.columns:
        prefix = f"{col.label} " if len(spec.columns) > 1 else ""
        head += [f"{prefix}EVA (ours)", f"{prefix}EVA train / probe"]
        head += (
            [f"{prefix}EVA (paper)", f"{prefix}RMSE (ours)", f"{prefix}RMSE (paper)"] if paper else [f"{prefix}RMSE"]
        )
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in spec.rows:
        cells = [row.label] + ([row.input or ""] if with_input else [])
        for col in spec.columns:
            ours = result.cells[(row.key, col.key)]
            cells += [_test_eva(ours), _train_and_probe_eva(ours)]
            if paper:
                eva, rmse = spec.paper[(row.key, col.key)]
                cells += [f"{eva:.3f}", _metric(ours, "rmse_deg", 2), f"{rmse:.2f}°"]
            else:
                cells.append(_metric(ours, "rmse_deg", 2))
        lines.append("| " + " | ".join(cells) + " |")
    if result.runs:
        lines += ["", probe_note(result)]
    missing = [f"{r} / {c}" for (r, c), cell in result.cells.items() if cell_status(cell) == MISSING]
    if missing:
        lines += ["", f"Missing cells (no finished run): {', '.join(missing)}."]
    return lines


def title(result: TableResult) -> str:
    """``Table N: <the paper's title>``, or ``Study <name>: <title>`` for one of ours."""
    if result.spec.is_study:
        return f"Study {result.spec.name}: {result.spec.title}"
    return f"Table {result.spec.name.removeprefix('table')}: {result.spec.title}"


def render_markdown(result: TableResult, command: str) -> str:
    """The table under its title and the header that says what produced it."""
    lines = [f"# {title(result)}", "", *header_lines(result, command), "", *table_lines(result)]
    return "\n".join(lines) + "\n"


def _number(value: float | None) -> str:
    return "" if value is None else f"{value:.6g}"


def write_table(result: TableResult, results_dir: Path, command: str) -> tuple[Path, Path]:
    """``<results>/<table>.md`` and ``<results>/<table>.csv``: per cell and metric the test mean and std over seeds
    (``ours_*``), the same on the training split (``train_*``) and the linear probe's on the test split
    (``probe_*``)."""
    results_dir.mkdir(parents=True, exist_ok=True)
    md = results_dir / f"{result.spec.name}.md"
    md.write_text(render_markdown(result, command))
    path = results_dir / f"{result.spec.name}.csv"
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(
            [
                *("table", "row", "column", "metric", "ours_mean", "ours_std", "n_seeds", "paper", "status", "run_ids"),
                *("train_mean", "train_std", "probe_mean", "probe_std"),
            ]
        )
        for (row, col), cell in result.cells.items():
            status = cell_status(cell)
            for metric, paper in zip(("eva", "rmse_deg"), result.spec.paper.get((row, col), ("", ""))):
                writer.writerow(
                    [
                        result.spec.name,
                        row,
                        col,
                        metric,
                        _number(cell.mean(metric)),
                        _number(cell.std(metric)),
                        len(cell.values(metric)),
                        paper,
                        status,
                        " ".join(r.info.run_id for r in cell.runs),
                        *(
                            _number(statistic(metric, evaluation))
                            for evaluation in ("train", "probe")
                            for statistic in (cell.mean, cell.std)
                        ),
                    ]
                )
    return md, path
