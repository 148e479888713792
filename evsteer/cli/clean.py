"""evsteer-clean [--dry-run] [--data] [--mlflow] [--force] [OVERRIDE ...]: remove what evsteer can make again.

    evsteer-clean --dry-run             # what would go, and how many bytes, without removing anything
    evsteer-clean                       # sample caches, damaged caches set aside, run folders, stale temporaries
    evsteer-clean --data                # also the synthetic datasets (evsteer-synth makes them again)
    evsteer-clean paths.root_dir=/ws    # another workspace (the overrides compose the train config's paths)

A run folder (outputs/, multirun/) holds the run's best weights: they go with it, unless the run logged its model
into the MLflow store (logger.log_model=true). Run folders holding a last.ckpt (a run that can resume, or one kept on
purpose with callbacks.slim_checkpoints.keep_last=true), and run folders and sample caches changed in the last 10
minutes (a job may be using them) stay, unless --force. results/ always stays. The MLflow store of
logger.tracking_uri (the SQLite file, its lock and the artifact folder of logger.artifact_location) goes only with
--mlflow; a server's store (http://...) is never touched. Datasets go only with --data, and then only the synthetic
ones evsteer's manifest vouches for (real DDD17 recordings cannot be made again). The lock files that parallel jobs
take (.locks/ beside the caches and recordings) go with what they guard, unless a running job holds one.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from omegaconf import DictConfig
from omegaconf.errors import OmegaConfBaseException

from evsteer.common import (
    LOCKS_DIR,
    format_bytes,
    leftover_temporaries,
    lock_is_free,
    remove_lock_if_free,
    writer_gone,
)
from evsteer.data.manifest import ManifestError, read_manifest
from evsteer.data.synthetic.recording import recording_name
from evsteer.errors import COMPOSITION_ERRORS, USAGE_ERROR, one_line, traceback_wanted
from evsteer.tables.spec import compose_train

ACTIVE_S = 600.0  # a run folder or cache changed this recently may belong to a running job
SQLITE_SIDE_FILES = ("-journal", "-wal", "-shm")  # SQLite's own files beside a database: a new one would take them
FORCE_HINT = "--force removes it"


@dataclass(frozen=True)
class Item:
    """One file or folder to remove, what it is, and its bytes."""

    path: Path
    kind: str
    size: int


@dataclass(frozen=True)
class Kept:
    """One thing of a kind that goes which stays (a path, or a store's URI), and why."""

    where: str
    kind: str
    why: str


@dataclass(frozen=True)
class Workspace:
    """The folders and the MLflow store that the train config composes to."""

    root: Path
    data: Path
    cache: Path
    logger: DictConfig


def tree_bytes(path: Path) -> int:
    """The bytes of a file, or of every file under a folder (links counted as themselves, never followed)."""
    if path.is_file() or path.is_symlink():
        return path.lstat().st_size
    return sum(p.lstat().st_size for p in path.rglob("*") if p.is_file() or p.is_symlink())


def stale_temporaries(folder: Path) -> list[Path]:
    """The writers' temporary files under ``folder`` whose writing process is gone (``common.writer_gone``: when in
    doubt, kept)."""
    return [path for path in leftover_temporaries(folder, recursive=True) if writer_gone(path)]


def run_folders(top: Path) -> list[Path]:
    """Hydra job folders (those with ``.hydra/``) under ``top``."""
    return sorted(p.parent for p in top.rglob(".hydra") if p.is_dir()) if top.is_dir() else []


def changed_since(path: Path, since: float) -> bool:
    """Whether ``path``, or a file under it, was written after ``since`` or vanished while looked at (its job is
    at work)."""
    for file in [path, *path.rglob("*")] if path.is_dir() else [path]:
        try:
            if file.is_file() and file.stat().st_mtime > since:
                return True
        except FileNotFoundError:
            return True
    return False


def kept_reason(path: Path, now: float) -> str | None:
    """Why a run folder or cache stays: a ``last.ckpt`` (the run can resume, or it was kept on purpose), or a recent
    change (a job may be using it); None if it can go."""
    if path.is_dir() and any(path.rglob("last.ckpt")):
        return "holds last.ckpt: it can resume, or keep_last kept it"
    if changed_since(path, now - ACTIVE_S):
        return "changed in the last 10 minutes"
    return None


def split_guarded(paths: Iterable[Path], kind: str, now: float, force: bool) -> tuple[list[Path], list[Kept]]:
    """The paths that go, and those that stay with the reason (none stays with ``force``)."""
    going, kept = [], []
    for path in paths:
        reason = None if force else kept_reason(path, now)
        if reason:
            kept.append(Kept(str(path), kind, f"{reason}; {FORCE_HINT}"))
        else:
            going.append(path)
    return going, kept


def runs_to_remove(root: Path, now: float, force: bool) -> tuple[list[Item], list[Kept]]:
    """The run folders under outputs/ and multirun/ that go, and those that stay; a sweep's folder (``multirun.yaml``
    beside its runs) whose runs all go, goes as a whole."""
    runs = [run for top in (root / "outputs", root / "multirun") for run in run_folders(top)]
    removed, kept = split_guarded(runs, "run folder", now, force)
    staying = {parent for k in kept for parent in Path(k.where).parents}
    sweeps = {run.parent for run in removed if (run.parent / "multirun.yaml").is_file() and run.parent not in staying}
    folders = sorted(sweeps) + [run for run in removed if run.parent not in sweeps]
    return [Item(folder, "run folder", tree_bytes(folder)) for folder in folders], kept


def sample_caches(cache_dir: Path, now: float, force: bool) -> tuple[list[Item], list[Kept]]:
    """The sample cache files (``*.h5``) in the preparation's cache folder that go, and those that stay."""
    caches = [p for p in sorted(cache_dir.glob("*.h5")) if not p.name.startswith(".")]  # not a writer's temporary
    going, kept = split_guarded(caches, "sample cache", now, force)
    return [Item(p, "sample cache", p.stat().st_size) for p in going], kept


def damaged_caches(cache_dir: Path) -> list[Item]:
    """The caches that a preparation found damaged and set aside (``cache.set_aside``: ``<name>.corrupt-...``)."""
    aside = [p for p in sorted(cache_dir.glob("*.h5.corrupt-*")) if p.is_file()]
    return [Item(p, "damaged cache set aside", p.stat().st_size) for p in aside]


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


def product_of(lock: Path) -> Path:
    """The file that a lock of ``common.lock_path`` guards: ``<folder>/.locks/<name>.lock`` -> ``<folder>/<name>``."""
    return lock.parent.parent / lock.name.removesuffix(".lock")


def free_locks(folders: Iterable[Path], going: Iterable[Item]) -> tuple[list[Item], list[Kept]]:
    """The lock files in the ``.locks`` of ``folders`` whose product goes or is gone, and that no job holds now; a
    held one stays (its job is making the product)."""
    gone = {item.path for item in going}
    locks = [lock for folder in folders for lock in sorted((folder / LOCKS_DIR).glob("*.lock"))]
    items, kept = [], []
    for lock in locks:
        product = product_of(lock)
        if product in gone or not product.exists():
            if lock_is_free(lock):
                items.append(Item(lock, "lock file", 0))
            else:
                kept.append(Kept(str(lock), "lock file", f"held by a running job making {product.name}"))
    return items, kept


def artifact_folder(logger: DictConfig) -> Path | None:
    """Where the store's artifacts are: ``logger.artifact_location``, or the folder above it where the config
    gives one folder per experiment (``.../${logger.experiment_name}``, as by default); None where it is not set
    (the store's own default place) or a URI (``s3://``, ``file://``: not a folder of this workspace's). Judged by
    the resolved folder's name, never by the config's text, which a resolver may wrap around another folder."""
    location = logger.artifact_location
    if location is None or "://" in str(location):
        return None
    per_experiment = Path(location).name == str(logger.experiment_name)  # as resolved: the text may hide it
    return Path(location).parent if per_experiment else Path(location)


def free_claims(folder: Path) -> tuple[list[Item], list[Kept]]:
    """The table cells' claims in ``folder`` (``evsteer.training.claims``) that no sweep holds now; a held one stays
    (its sweep is training that cell), as the data's held locks do (``free_locks``)."""
    items, kept = [], []
    for lock in sorted(folder.glob("*.lock")):
        if lock_is_free(lock):
            items.append(Item(lock, "lock file", 0))
        else:
            kept.append(Kept(str(lock), "lock file", "a table cell's claim, held by a sweep training that cell now"))
    return items, kept


def mlflow_store(ws: Workspace) -> tuple[list[Item], list[Kept]]:
    """The MLflow store of ``logger.tracking_uri`` where it is a SQLite file: the file, its lock, SQLite's side
    files, the table cells' free claims (``free_claims``) and the artifact folder; a store that is no SQLite
    file (a server's) stays, never touched here, and so does an artifact folder that holds the workspace itself."""
    from evsteer.training.claims import claims_dir  # mlflow (seconds to import) only with --mlflow
    from evsteer.training.store import lock_file, sqlite_file

    uri, kind = str(ws.logger.tracking_uri), "MLflow store"
    database = sqlite_file(uri)
    if database is None:
        return [], [Kept(uri, kind, "a server's store, not a SQLite file: evsteer-clean never touches it")]
    paths = [database, lock_file(database), *(database.with_name(database.name + s) for s in SQLITE_SIDE_FILES)]
    claims, kept = free_claims(claims_dir(uri, ws.root))
    artifacts = artifact_folder(ws.logger)
    if artifacts is not None and ws.root.resolve().is_relative_to(artifacts.resolve()):
        kept.append(Kept(str(artifacts), kind, "the artifact folder holds the workspace: remove its artifacts by hand"))
    elif artifacts is not None:
        paths.append(artifacts)
    return [Item(p, kind, tree_bytes(p)) for p in paths if p.exists() or p.is_symlink()] + claims, kept


def plan(ws: Workspace, data: bool, mlflow: bool, force: bool) -> tuple[list[Item], list[Kept]]:
    """What goes, and what of those kinds stays (with why)."""
    now = time.time()
    caches, kept = sample_caches(ws.cache, now, force)
    runs, kept_runs = runs_to_remove(ws.root, now, force)
    items, kept = caches + damaged_caches(ws.cache) + runs, kept + kept_runs
    temporaries = {p for folder in (ws.data, ws.cache) for p in stale_temporaries(folder)}
    items += [Item(p, "stale temporary", p.stat().st_size) for p in sorted(temporaries)]
    if data:
        items += synthetic_datasets(ws.data, ws.cache)
    datasets = {i.path.parent for i in items if i.kind == "synthetic dataset"}
    locks, kept_locks = free_locks([ws.cache, *sorted(datasets)], items)
    items, kept = items + locks, kept + kept_locks
    if mlflow:
        store, kept_store = mlflow_store(ws)
        items, kept = items + store, kept + kept_store
    return items, kept


def remove(items: Iterable[Item]) -> None:
    """Remove each item's file or folder (a link as itself, never what it points to)."""
    for item in items:
        if item.kind == "lock file":
            remove_lock_if_free(item.path)  # a job that took it since the plan keeps it
        elif item.path.is_dir() and not item.path.is_symlink():
            shutil.rmtree(item.path)
        else:
            item.path.unlink(missing_ok=True)


def remove_empty_folders(tops: Iterable[Path], datasets: Iterable[Path]) -> None:
    """The folders the removal left empty: under ``tops`` (a sweep's, a day's), and ``datasets`` themselves."""
    folders = [p for top in tops if top.is_dir() for p in top.rglob("*") if p.is_dir()]
    for folder in sorted({*folders, *datasets}, key=lambda p: len(p.parts), reverse=True):
        if folder.is_dir() and not any(folder.iterdir()):
            folder.rmdir()


def workspace(overrides: list[str]) -> Workspace:
    """The workspace, data and sample-cache folders and the logger the train config composes to with these
    overrides."""
    cfg = compose_train(overrides)
    return Workspace(
        root=Path(cfg.paths.root_dir),
        data=Path(cfg.paths.data_dir),
        cache=Path(cfg.preparation.cache_dir),
        logger=cfg.logger,
    )


def report(items: list[Item], kept: list[Kept], dry_run: bool) -> list[str]:
    """A line per item and per thing kept, a total per kind, and the grand total; a dry run that would remove run
    folders says that their best weights go with them."""
    verb = "would remove" if dry_run else "removed"
    width = max([len(i.kind) for i in items] + [len(k.kind) for k in kept] + [12])
    lines = [f"{format_bytes(i.size):>9}  {i.kind:<{width}}  {i.path}" for i in items]
    lines += [f"{'kept':>9}  {k.kind:<{width}}  {k.where} ({k.why})" for k in kept]
    for kind in dict.fromkeys(i.kind for i in items):
        of_kind = [i for i in items if i.kind == kind]
        lines.append(f"{format_bytes(sum(i.size for i in of_kind)):>9}  {kind:<{width}}  {len(of_kind)} in all")
    if dry_run and any(i.kind == "run folder" for i in items):
        lines.append("the best weights go with the run folder unless the run logged its model (logger.log_model=true)")
    total = format_bytes(sum(i.size for i in items))
    lines.append(f"evsteer-clean: {verb} {len(items)} item(s), {total}" + (" (dry run)" if dry_run else ""))
    return lines


def main(argv: list[str] | None = None) -> int:
    summary, _, details = __doc__.partition("\n\n")
    parser = argparse.ArgumentParser(
        prog="evsteer-clean", description=summary, epilog=details, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument(
        "--dry-run",
        action="store_true",
        help="list what would go and its bytes; remove nothing (the best weights go with the run folder unless the "
        "run logged its model)",
    )
    parser.add_argument("--data", action="store_true", help="also remove the synthetic datasets")
    parser.add_argument(
        "--mlflow", action="store_true", help="also remove the MLflow store if a SQLite file (never a server's)"
    )
    parser.add_argument(
        "--force",
        action="store_true",
        help="also what a job may be using or can resume from: run folders holding last.ckpt, and run folders and "
        "caches changed in the last 10 minutes",
    )
    parser.add_argument("overrides", nargs="*", help="train-config overrides for the paths, e.g. paths.root_dir=DIR")
    args = parser.parse_args(argv)
    try:
        ws = workspace(args.overrides)
    except (*COMPOSITION_ERRORS, OmegaConfBaseException) as exc:  # preset=huge, a malformed override
        if traceback_wanted():
            raise
        print(f"evsteer-clean: {one_line(exc)}", file=sys.stderr)
        return USAGE_ERROR
    items, kept = plan(ws, args.data, args.mlflow, args.force)
    if not args.dry_run:
        remove(items)
        datasets = {i.path.parent for i in items if i.kind == "synthetic dataset"}
        locks = {folder / LOCKS_DIR for folder in (*datasets, ws.cache)}
        locks |= {i.path.parent for i in items if i.kind == "lock file"}  # a store's claims folder too
        remove_empty_folders([ws.root / "outputs", ws.root / "multirun"], datasets | locks)
    print("\n".join(report(items, kept, args.dry_run)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
