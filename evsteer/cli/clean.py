"""evsteer-clean [--dry-run] [--data] [--mlflow] [--all-runs] [OVERRIDE ...]: remove what evsteer can make again.

    evsteer-clean --dry-run             # what would go, and how many bytes, without removing anything
    evsteer-clean                       # sample caches, run folders (outputs/, multirun/), stale temporaries
    evsteer-clean --data                # also the synthetic datasets (evsteer-synth makes them again)
    evsteer-clean paths.root_dir=/ws    # another workspace (the overrides compose the train config's paths)

Run folders that can still resume (a last checkpoint, not finished) or that changed in the last 10 minutes (a job
may be running) stay, unless ``--all-runs``. ``results/`` always stays; the MLflow store (``mlflow.db``,
``mlartifacts/``) only goes with ``--mlflow``, and datasets only with ``--data``, and then only the synthetic ones
evsteer's manifest vouches for (real DDD17 recordings cannot be made again).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from evsteer.common import format_bytes, writer_gone
from evsteer.data.manifest import ManifestError, read_manifest
from evsteer.data.synthetic.recording import recording_name
from evsteer.tables.spec import compose_train

ACTIVE_S = 600.0  # a run folder changed this recently may belong to a running job


@dataclass(frozen=True)
class Item:
    """One file or folder to remove, what it is, and its bytes."""

    path: Path
    kind: str
    size: int


def tree_bytes(path: Path) -> int:
    if path.is_file() or path.is_symlink():
        return path.lstat().st_size
    return sum(p.lstat().st_size for p in path.rglob("*") if p.is_file() or p.is_symlink())


def stale_temporaries(folder: Path) -> Iterator[Path]:
    """Temporary files under ``folder`` (``atomic_path``'s, and the ``<name>.tmp<pid>`` of earlier cache writers)
    whose writing process is gone (``common.writer_gone``: when in doubt, kept)."""
    if folder.is_dir():
        for pattern in (".*.tmp*", "*.tmp[0-9]*"):
            yield from (path for path in folder.rglob(pattern) if path.is_file() and writer_gone(path))


def run_folders(top: Path) -> Iterator[Path]:
    """Hydra job folders (those with ``.hydra/``) under ``top``."""
    if top.is_dir():
        yield from sorted(p.parent for p in top.rglob(".hydra") if p.is_dir())


def kept_reason(run: Path, now: float) -> str | None:
    """Why a run folder stays: it can still resume, or a job may be writing it; None if it can go."""
    if (run / "test_predictions.csv").is_file():
        return None  # finished and tested: its metrics and artifacts are in the MLflow store
    if any(run.rglob("last.ckpt")):
        return "can resume"
    if any(p.stat().st_mtime > now - ACTIVE_S for p in run.rglob("*") if p.is_file()):
        return "changed in the last 10 minutes"
    return None


def runs_to_remove(root: Path, all_runs: bool) -> tuple[list[Item], list[tuple[Path, str]]]:
    """The run folders under outputs/ and multirun/ that go, and those that stay with the reason; a sweep's folder
    (``multirun.yaml`` beside its runs) whose runs all go, goes as a whole."""
    now, removed, kept = time.time(), [], []
    for top in (root / "outputs", root / "multirun"):
        for run in run_folders(top):
            reason = None if all_runs else kept_reason(run, now)
            if reason:
                kept.append((run, reason))
            else:
                removed.append(run)
    staying = {parent for run, _ in kept for parent in run.parents}
    sweeps = {run.parent for run in removed if (run.parent / "multirun.yaml").is_file() and run.parent not in staying}
    folders = sorted(sweeps) + [run for run in removed if run.parent not in sweeps]
    return [Item(folder, "run folder", tree_bytes(folder)) for folder in folders], kept


def sample_caches(cache_dir: Path) -> list[Item]:
    """The sample cache files (``*.h5``) in the preparation's cache folder."""
    if not cache_dir.is_dir():
        return []
    caches = [p for p in sorted(cache_dir.glob("*.h5")) if not p.name.startswith(".")]  # not a writer's temporary
    return [Item(p, "sample cache", p.stat().st_size) for p in caches]


def synthetic_files(manifest: Path) -> list[Path] | None:
    """The files of the synthetic dataset whose manifest this is (its recordings, their previews, the manifest),
    or None where it is not one evsteer made: every entry of a generated manifest has a config hash and the file
    name of its seed, in the manifest's folder."""
    try:
        entries = read_manifest(manifest)
    except ManifestError:
        return None
    folder = manifest.parent.resolve()
    made = all(
        e.config_hash
        and e.seed is not None
        and e.file.name == recording_name(int(e.seed))
        and e.file.parent.resolve() == folder
        for e in entries
    )
    if not entries or not made:
        return None
    files = [e.file for e in entries] + [e.file.with_suffix(".png") for e in entries] + [manifest]
    return [f for f in files if f.is_file()]


def synthetic_datasets(data_dir: Path, skip: Path) -> list[Item]:
    """The files of every synthetic dataset under ``data_dir`` (``skip``: the caches, listed apart)."""
    items = []
    if data_dir.is_dir():
        for manifest in sorted(data_dir.rglob("manifest.csv")):
            if skip in manifest.parents:
                continue
            for path in synthetic_files(manifest) or []:
                items.append(Item(path, "synthetic dataset", path.stat().st_size))
    return items


def mlflow_store(root: Path) -> list[Item]:
    paths = [root / "mlflow.db", root / "mlartifacts"]
    return [Item(p, "MLflow store", tree_bytes(p)) for p in paths if p.exists()]


def plan(cfg_paths: dict[str, Path], data: bool, mlflow: bool, all_runs: bool) -> tuple[list[Item], list]:
    """What goes, and the run folders that stay (with why)."""
    root, data_dir, cache_dir = cfg_paths["root"], cfg_paths["data"], cfg_paths["cache"]
    runs, kept = runs_to_remove(root, all_runs)
    items = sample_caches(cache_dir) + runs
    temporaries = {p for folder in (data_dir, cache_dir) for p in stale_temporaries(folder)}
    items += [Item(p, "stale temporary", p.stat().st_size) for p in sorted(temporaries)]
    if data:
        items += synthetic_datasets(data_dir, cache_dir)
    if mlflow:
        items += mlflow_store(root)
    return items, kept


def remove(items: Iterable[Item]) -> None:
    for item in items:
        if item.path.is_dir() and not item.path.is_symlink():
            shutil.rmtree(item.path)
        else:
            item.path.unlink(missing_ok=True)


def remove_empty_folders(tops: Iterable[Path], datasets: Iterable[Path]) -> None:
    """The folders the removal left empty: under ``tops`` (a sweep's, a day's), and ``datasets`` themselves."""
    folders = [p for top in tops if top.is_dir() for p in top.rglob("*") if p.is_dir()]
    for folder in sorted({*folders, *datasets}, key=lambda p: len(p.parts), reverse=True):
        if folder.is_dir() and not any(folder.iterdir()):
            folder.rmdir()


def workspace(overrides: list[str]) -> dict[str, Path]:
    """The workspace, data and sample-cache folders the train config composes to with these overrides."""
    cfg = compose_train(overrides)
    return {
        "root": Path(cfg.paths.root_dir),
        "data": Path(cfg.paths.data_dir),
        "cache": Path(cfg.preparation.cache_dir),
    }


def report(items: list[Item], kept: list, dry_run: bool) -> list[str]:
    """A line per item and per run folder kept, a total per kind, and the grand total."""
    verb = "would remove" if dry_run else "removed"
    lines = [f"{format_bytes(i.size):>9}  {i.kind:<17}  {i.path}" for i in items]
    lines += [f"{'kept':>9}  {'run folder':<17}  {run} ({why}; --all-runs removes it)" for run, why in kept]
    for kind in dict.fromkeys(i.kind for i in items):
        of_kind = [i for i in items if i.kind == kind]
        lines.append(f"{format_bytes(sum(i.size for i in of_kind)):>9}  {kind:<17}  {len(of_kind)} in all")
    total = format_bytes(sum(i.size for i in items))
    lines.append(f"evsteer-clean: {verb} {len(items)} item(s), {total}" + (" (dry run)" if dry_run else ""))
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="evsteer-clean", description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--dry-run", action="store_true", help="list what would go and its bytes; remove nothing")
    parser.add_argument("--data", action="store_true", help="also remove the synthetic datasets")
    parser.add_argument("--mlflow", action="store_true", help="also remove the MLflow store (mlflow.db, mlartifacts/)")
    parser.add_argument("--all-runs", action="store_true", help="also run folders that can resume or are recent")
    parser.add_argument("overrides", nargs="*", help="train-config overrides for the paths, e.g. paths.root_dir=DIR")
    args = parser.parse_args(argv)
    folders = workspace(args.overrides)
    items, kept = plan(folders, args.data, args.mlflow, args.all_runs)
    if not args.dry_run:
        remove(items)
        datasets = {i.path.parent for i in items if i.kind == "synthetic dataset"}
        remove_empty_folders([folders["root"] / "outputs", folders["root"] / "multirun"], datasets)
    print("\n".join(report(items, kept, args.dry_run)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
