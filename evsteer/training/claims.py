"""A table cell claims its work before it trains, so that two sweeps of one table run at once never train the same
cell twice: the claim is a file lock per config hash, held from the check for a finished run of that config through
the end of training. A second sweep that reaches the cell waits for the claim (at most ``EVSTEER_LOCK_TIMEOUT_S``,
as for the shared data's locks), then finds the finished run and adopts it, or trains the cell itself if the first
run failed or was killed.

The locks lie beside a SQLite store (``<store>.claims/``), so that sweeps sharing a store share its claims, or for a
server store under ``<paths.root_dir>/.claims/``: exact for the sweeps of one machine, and for sweeps on several
machines where that folder is on a shared file system whose locks span them (NFSv4, Lustre, GPFS). Sweeps that share
only a server, and no file system, are not kept apart: they may both train a cell, and a table takes the latest
finished run of it. A lock dies with its holder (the kernel drops it), so a killed sweep never leaves a cell
claimed; a file system without such locks is an error (``common.file_lock``), never a soft lock file that a killed
sweep would leave behind.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import AbstractContextManager, contextmanager, nullcontext
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from evsteer.common import file_lock, take_if_free, wait_for
from evsteer.training.store import sqlite_file
from evsteer.training.tracking import config_hash

log = logging.getLogger(__name__)
CLAIM_FOLDERS = "the SQLite store of logger.tracking_uri, or paths.root_dir for a server store"  # claims_dir


def claims_dir(tracking_uri: str, root_dir: str | Path) -> Path:
    """Where the claims of the cells logged to ``tracking_uri`` lie: beside a SQLite store, else under the project
    root (a server store)."""
    database = sqlite_file(tracking_uri)
    if database is not None:
        return database.absolute().with_name(database.name + ".claims")
    return Path(root_dir).absolute() / ".claims"


@contextmanager
def claim(folder: Path, cell: str, name: str) -> Iterator[None]:
    """Hold the claim on ``cell`` (a config hash) in ``folder`` while the block runs, waiting for another holder to
    let go first (with one log line saying so; the errors of ``common.wait_for``)."""
    lock = file_lock(folder / f"{cell}.lock")
    if not take_if_free(lock, CLAIM_FOLDERS):
        log.info("%s: another sweep is training this config (%s), waiting for it", name, lock.lock_file)
        wait_for(lock, f"the claim of {name}", CLAIM_FOLDERS)
    try:
        yield
    finally:
        lock.release()


def claim_cell(cfg: DictConfig) -> AbstractContextManager[None]:
    """The claim of a table cell's config (see the module's docstring); nothing to claim outside a table."""
    if OmegaConf.select(cfg, "table") is None:
        return nullcontext()
    folder = claims_dir(cfg.logger.tracking_uri, cfg.paths.root_dir)
    return claim(folder, config_hash(cfg), f"{cfg.table.name} {cfg.table.row}/{cfg.table.column} seed {cfg.seed}")
