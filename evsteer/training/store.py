"""The MLflow store behind a tracking URI: created once, under a file lock, by the commands that make runs, and never
created by the commands that only read it (a mistyped SQLite URI would otherwise give a new, empty store).

MLflow builds a fresh SQLite store's schema on first use without a lock across processes, so two first runs at once
both migrate it and one dies (``duplicate column name``); ``create_store`` serialises that first use.
"""

from __future__ import annotations

from pathlib import Path

from filelock import FileLock
from mlflow.tracking import MlflowClient
from sqlalchemy.engine import make_url


class MissingStoreError(ValueError):
    """A read-only command was given a SQLite store whose file does not exist."""


def sqlite_file(tracking_uri: str) -> Path | None:
    """The database file of a ``sqlite:`` tracking URI; None for a server, another database or an in-memory one."""
    if not tracking_uri.startswith("sqlite:"):
        return None
    database = make_url(tracking_uri).database
    return Path(database) if database and database != ":memory:" else None


def lock_file(database: Path) -> Path:
    """The lock beside a SQLite store that its creation is serialised on."""
    return database.with_name(database.name + ".lock")


def require_store(tracking_uri: str) -> None:
    """For a command that only reads: a SQLite store whose file does not exist is a mistake (a typo in the URI, or
    no run made yet), never a reason to create an empty one."""
    database = sqlite_file(tracking_uri)
    if database is not None and not database.is_file():
        raise MissingStoreError(
            f"{tracking_uri}: no MLflow store there ({database.absolute()} does not exist): check the URI for a "
            f"typo, or make runs first (evsteer-train, evsteer-reproduce), which create the store"
        )


def create_store(tracking_uri: str) -> None:
    """For a command that makes runs: create (or open) the store's schema once, under a file lock beside a SQLite
    file, before anything else in this process uses it; server stores create their own."""
    database = sqlite_file(tracking_uri)
    if database is None:
        return
    database.parent.mkdir(parents=True, exist_ok=True)
    with FileLock(lock_file(database)):
        MlflowClient(tracking_uri=tracking_uri).search_experiments(max_results=1)
