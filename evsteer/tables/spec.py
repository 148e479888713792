"""A paper table as the train config composes it with ``table=<name>``: its layout and the paper's published numbers
(none for a study of ours, such as the learning curve).

The tables are the Hydra ``table`` group, which the train config's search path finds in ``experiments/table/``
(shipped as the package ``evsteer.experiments``; a name with a leading underscore is a base the tables share, not a
table). The composed ``table`` node is also what
each run of the table's sweep resolves to tag itself, so its ``row`` and ``column`` interpolations are left alone.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

from hydra import compose, initialize_config_module
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, open_dict

from evsteer.paths import CONF_PACKAGE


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
    paper: dict[tuple[str, str], tuple[float, float]]  # (row, column) -> (EVA, RMSE deg); empty for a study

    @property
    def is_study(self) -> bool:
        """A study of ours (``paper: null``), not one of the paper's tables: nothing published to compare with."""
        return not self.paper

    @property
    def cells(self) -> list[tuple[str, str]]:
        """Every (row, column) the table shows, in reading order."""
        return [(r.key, c.key) for r in self.rows for c in self.columns]


def compose_train(overrides: Sequence[str] = (), with_hydra: bool = False) -> DictConfig:
    """The train config as Hydra composes it from the package's ``conf/`` with these overrides; Hydra's own node
    only if asked."""
    with initialize_config_module(config_module=CONF_PACKAGE, version_base="1.3"):
        return compose("train", overrides=list(overrides), return_hydra_config=with_hydra)


def compose_job(overrides: Sequence[str] = ()) -> DictConfig:
    """The train config as one job of these overrides receives it: Hydra's node set aside in HydraConfig, where
    ``${hydra:...}`` (the preset's name) resolves from, and dropped from the config."""
    cfg = compose_train(overrides, with_hydra=True)
    HydraConfig.instance().set_config(cfg)
    with open_dict(cfg):
        del cfg["hydra"]
    return cfg


@functools.cache
def table_names() -> tuple[str, ...]:
    """The tables of the ``table`` group on the train config's search path, without the bases."""
    with initialize_config_module(config_module=CONF_PACKAGE, version_base="1.3"):
        options = GlobalHydra.instance().config_loader().get_group_options("table", config_name="train")
    return tuple(name for name in options if not name.startswith("_"))


def load_table_spec(name: str) -> TableSpec:
    """The layout and paper numbers of table ``name`` (``experiments/table/<name>.yaml`` and the bases it uses)."""
    if name not in table_names():
        raise ValueError(f"{name}: no such table (tables: {', '.join(table_names())})")
    node = compose_train([f"table={name}"]).table
    paper = {
        (str(row), str(col)): (float(eva), float(rmse))
        for row, cols in (node.paper or {}).items()
        for col, (eva, rmse) in cols.items()
    }
    rows = tuple(Row(str(r.key), str(r.label), r.get("input")) for r in node.rows)
    columns = tuple(Row(str(c.key), str(c.label)) for c in node.columns)
    missing = {(r.key, c.key) for r in rows for c in columns} - set(paper)
    if missing and node.paper is not None:
        raise ValueError(f"{name}: paper numbers missing for cells {sorted(missing)}")
    return TableSpec(str(node.name), str(node.title), str(node.row_header), rows, columns, paper)
