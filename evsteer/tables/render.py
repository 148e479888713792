"""Write a table as Markdown (for reading) and CSV (for tools), our numbers beside the paper's."""

from __future__ import annotations

import csv
import datetime as dt
from pathlib import Path

from evsteer.tables.aggregate import Cell, TableResult

MISSING = "missing"
OK = "ok"


def cell_status(cell: Cell) -> str:
    """A cell's status in the CSV: ``ok`` (a number), ``missing`` (no finished run) or why it is unavailable."""
    return "unavailable: " + cell.unavailable if cell.unavailable else (OK if cell.runs else MISSING)


def _metric(cell: Cell, metric: str, digits: int) -> str:
    if cell.unavailable:
        return f"n/a ({cell.unavailable})"
    mean = cell.mean(metric)
    if mean is None:
        return MISSING
    std = cell.std(metric)
    unit = "°" if metric == "rmse_deg" else ""
    return f"{mean:.{digits}f}{unit}" + (f" ± {std:.{digits}f}" if std is not None else "")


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
    if "synthetic" in kinds:
        lines.append(
            "- These are numbers on synthetic recordings: they are not, and do not estimate, the paper's "
            "numbers on DDD17 (shown beside them for the ranking only)."
        )
    return lines


def table_lines(result: TableResult) -> list[str]:
    """The table as in the paper (rows and columns), each metric as ours beside the paper's, and its missing cells."""
    spec = result.spec
    with_input = any(r.input for r in spec.rows)
    head = [spec.row_header] + (["Input"] if with_input else [])
    for col in spec.columns:
        prefix = f"{col.label} " if len(spec.columns) > 1 else ""
        head += [f"{prefix}EVA (ours)", f"{prefix}EVA (paper)", f"{prefix}RMSE (ours)", f"{prefix}RMSE (paper)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in spec.rows:
        cells = [row.label] + ([row.input or ""] if with_input else [])
        for col in spec.columns:
            ours = result.cells[(row.key, col.key)]
            eva, rmse = spec.paper[(row.key, col.key)]
            cells += [_metric(ours, "eva", 3), f"{eva:.3f}", _metric(ours, "rmse_deg", 2), f"{rmse:.2f}°"]
        lines.append("| " + " | ".join(cells) + " |")
    missing = [f"{r} / {c}" for (r, c), cell in result.cells.items() if cell_status(cell) == MISSING]
    if missing:
        lines += ["", f"Missing cells (no finished run): {', '.join(missing)}."]
    return lines


def title(result: TableResult) -> str:
    """``Table N: <the paper's title>``."""
    return f"Table {result.spec.name.removeprefix('table')}: {result.spec.title}"


def render_markdown(result: TableResult, command: str) -> str:
    """The table under its title and the header that says what produced it."""
    lines = [f"# {title(result)}", "", *header_lines(result, command), "", *table_lines(result)]
    return "\n".join(lines) + "\n"


def write_table(result: TableResult, results_dir: Path, command: str) -> tuple[Path, Path]:
    """``<results>/<table>.md`` and ``<results>/<table>.csv``."""
    results_dir.mkdir(parents=True, exist_ok=True)
    md = results_dir / f"{result.spec.name}.md"
    md.write_text(render_markdown(result, command))
    path = results_dir / f"{result.spec.name}.csv"
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(
            ["table", "row", "column", "metric", "ours_mean", "ours_std", "n_seeds", "paper", "status", "run_ids"]
        )
        for (row, col), cell in result.cells.items():
            status = cell_status(cell)
            for metric, paper in zip(("eva", "rmse_deg"), result.spec.paper[(row, col)]):
                mean, std = cell.mean(metric), cell.std(metric)
                writer.writerow(
                    [
                        result.spec.name,
                        row,
                        col,
                        metric,
                        "" if mean is None else f"{mean:.6g}",
                        "" if std is None else f"{std:.6g}",
                        len(cell.values(metric)),
                        paper,
                        status,
                        " ".join(r.info.run_id for r in cell.runs),
                    ]
                )
    return md, path
