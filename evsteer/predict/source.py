"""Which checkpoint ``evsteer-predict`` replays: a checkpoint file as given, or an MLflow run's best checkpoint (the
file its ``best_checkpoint`` tag names, else the checkpoint it logged with ``logger.log_model=true``)."""

from __future__ import annotations

import re
from pathlib import Path

from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

from evsteer.errors import UserError
from evsteer.training.store import require_store

RUN_ID = re.compile(r"[0-9a-f]{32}")
BEST_TAG = "best_checkpoint"  # set by evsteer-train after the fit


class SourceError(UserError, ValueError):
    """The run or the checkpoint to replay cannot be had; the message names it and why."""


def is_run_id(source: str) -> bool:
    """Whether ``source`` reads as an MLflow run id (32 hex digits) rather than a path."""
    return RUN_ID.fullmatch(source) is not None and not Path(source).exists()


def logged_checkpoints(client: MlflowClient, run_id: str, folder: str = "") -> list[str]:
    """Artifact paths of the ``.ckpt`` files a run logged, at any depth."""
    found = []
    for item in client.list_artifacts(run_id, folder or None):
        if item.is_dir:
            found += logged_checkpoints(client, run_id, item.path)
        elif item.path.endswith(".ckpt"):
            found.append(item.path)
    return found


def run_checkpoint(tracking_uri: str, run_id: str, download_dir: Path) -> Path:
    """The best checkpoint of run ``run_id``: the local file of its ``best_checkpoint`` tag if it is still there,
    else its logged checkpoint, downloaded into ``download_dir``."""
    require_store(tracking_uri)
    client = MlflowClient(tracking_uri=tracking_uri)
    try:
        run = client.get_run(run_id)
    except MlflowException:
        raise SourceError(
            f"run {run_id}: no such run in {tracking_uri} (check the id, or give --tracking-uri)"
        ) from None
    local = run.data.tags.get(BEST_TAG)
    if local and Path(local).is_file():
        return Path(local)
    logged = [path for path in logged_checkpoints(client, run_id) if Path(path).name.startswith("best")]
    if not logged:
        where = f"its best checkpoint {local} is gone" if local else f"it has no '{BEST_TAG}' tag"
        raise SourceError(
            f"run {run_id}: no checkpoint to replay: {where} and it logged none (logger.log_model=true logs it; "
            f"evsteer-clean removes run folders): give a checkpoint file instead"
        )
    return Path(client.download_artifacts(run_id, logged[-1], str(download_dir)))


def checkpoint_file(source: str) -> Path:
    """``source`` as an existing checkpoint file."""
    path = Path(source)
    if not path.is_file():
        raise SourceError(f"{source}: neither a checkpoint file nor an MLflow run id (32 hex digits)")
    return path
