"""The package's imports run one way: each module imports only its own layer or the layers below it.

recording -> events/frames/signals -> samples (cache) -> datamodule -> model -> metrics -> MLflow -> tables. In
particular preparation never imports the synthetic generator (the dataset component is built by ``_target_``).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "evsteer"
LAYERS = (  # lowest first
    ("evsteer.common", "evsteer.errors", "evsteer.schema", "evsteer.paths"),
    (
        "evsteer.metrics",
        "evsteer.data.events",
        "evsteer.data.frames",
        "evsteer.data.labels",
        "evsteer.data.split",
        "evsteer.data.augment",
        "evsteer.data.ddd17",
        "evsteer.data.manifest",
        "evsteer.data.aedat4",
    ),
    ("evsteer.data.settings", "evsteer.data.representations"),
    ("evsteer.data.cache", "evsteer.data.samples"),
    ("evsteer.data.protocol",),
    ("evsteer.data.prepare",),
    ("evsteer.data.synthetic", "evsteer.models", "evsteer.probe"),
    ("evsteer.training",),
    ("evsteer.tables", "evsteer.predict"),
    ("evsteer.cli",),
)


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def layer_of(module: str) -> int | None:
    for level, prefixes in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return level
    return None


def runtime_imports(path: Path) -> set[str]:
    """Package modules imported at run time (imports under ``if TYPE_CHECKING:`` are for annotations only)."""
    tree = ast.parse(path.read_text())
    typing_only = {
        id(n)
        for block in ast.walk(tree)
        if isinstance(block, ast.If) and getattr(block.test, "id", None) == "TYPE_CHECKING"
        for n in ast.walk(block)
    }
    names = set()
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
    return {n for n in names if n == "evsteer" or n.startswith("evsteer.")}


MODULES = sorted(PACKAGE.rglob("*.py"))


@pytest.mark.parametrize("path", MODULES, ids=lambda p: module_name(p))
def test_module_imports_only_its_layer_and_below(path):
    module = module_name(path)
    if module in ("evsteer", "evsteer.data"):  # namespace docstrings only
        assert not runtime_imports(path)
        return
    level = layer_of(module)
    assert level is not None, f"{module} belongs to no layer: add it to LAYERS"
    upward = {m for m in runtime_imports(path) if (layer_of(m) or 0) > level}
    assert not upward, f"{module} (layer {level}) imports from higher layers: {sorted(upward)}"


def test_every_module_starts_with_a_docstring_that_states_its_job():
    for path in MODULES:
        doc = ast.get_docstring(ast.parse(path.read_text()))
        assert doc and len(doc.splitlines()[0]) > 10, f"{module_name(path)} has no first docstring line"
