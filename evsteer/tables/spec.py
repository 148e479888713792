"""A paper table as declared in ``experiments/<name>.yaml``: its layout and the paper's published numbers.

The same file is the Hydra config that sweeps the table (``table=<name>``); this module reads only its ``table``
node, whose ``row`` and ``column`` interpolations are what each run resolves to tag itself.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from omegaconf import OmegaConf

from evsteer.paths import EXPERIMENTS_DIR

TABLES = ("table1", "table2", "table3", "table4", "table5", "table6")


@dataclass(frozen=True)
class Row:
    key: str
    label: str
    input: str | None = None


@dataclass(frozen=True)
class TableSpec:
    name: str
    title: str
    row_header: str
    rows: tuple[Row, ...]
    columns: tuple[Row, ...]
    paper: dict[tuple[str, str], tuple[float, float]]  # (row, column) -> (EVA, RMSE deg)

    @property
    def cells(self) -> list[tuple[str, str]]:
        """Every (row, column) the table shows, in reading order."""
        return [(r.key, c.key) for r in self.rows for c in self.columns]


def load_table_spec(name: str, experiments_dir: Path = EXPERIMENTS_DIR) -> TableSpec:
    """The layout and paper numbers of ``experiments/<name>.yaml``."""
    path = experiments_dir / f"{name}.yaml"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in experiments_dir.glob("table*.yaml")))
        raise ValueError(f"{path}: no such table (tables: {known})")
    node = OmegaConf.load(path).table
    paper = {
        (str(row), str(col)): (float(eva), float(rmse))
        for row, cols in node.paper.items()
        for col, (eva, rmse) in cols.items()
    }
    rows = tuple(Row(str(r.key), str(r.label), r.get("input")) for r in node.rows)
    columns = tuple(Row(str(c.key), str(c.label)) for c in node.columns)
    missing = {(r.key, c.key) for r in rows for c in columns} - set(paper)
    if missing:
        raise ValueError(f"{path}: paper numbers missing for cells {sorted(missing)}")
    return TableSpec(str(node.name), str(node.title), str(node.row_header), rows, columns, paper)
