"""What a checkpoint carries beside its weights, so that the run can be replayed on a new recording from the file
alone (``evsteer-predict``): the resolved config, the record of the prepared data (the fitted input scaling, the
label normalisation, the split) and the MLflow run it belongs to.

It lives under ``RECORD_KEY`` in the checkpoint's dict, outside the config, so no config hash changes; checkpoints
written before it existed hold none and are refused with a message naming what is missing.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from evsteer.errors import UserError

RECORD_KEY = "evsteer_run"
RECORD_VERSION = 1
# What replaying needs from the prepared data's record (``protocol.assemble`` writes them since evsteer-predict).
REQUIRED_PREPARED = ("fitted_representation", "label_stats", "sequence_base", "val_sequences", "recordings")


class RecordError(UserError, ValueError):
    """A checkpoint that cannot be replayed: not a checkpoint, or made before runs recorded what replaying needs."""


@dataclass(frozen=True)
class RunRecord:
    """A trained run as its checkpoint records it: ``config`` (resolved), ``prepared`` (``PreparedData.info``)."""

    run_id: str | None
    tracking_uri: str | None
    config: dict
    prepared: dict

    @property
    def name(self) -> str:
        """The run id, or where none was recorded, the model and modality."""
        return self.run_id or f"{self.config['model']['name']}-{self.config['modality']['name']}"


def run_record(cfg: DictConfig, info: dict, run_id: str | None) -> dict:
    """The record a run's checkpoints carry (plain JSON types, so ``torch.save`` stores it as it is)."""
    return {
        "version": RECORD_VERSION,
        "run_id": run_id,
        "tracking_uri": str(cfg.logger.tracking_uri),
        "config": OmegaConf.to_container(cfg, resolve=True),
        "prepared": json.loads(json.dumps(info, default=str)),
    }


def load_checkpoint(path: Path) -> tuple[dict[str, torch.Tensor], RunRecord]:
    """The weights (``state_dict``) and the record of the checkpoint at ``path``; a ``RecordError`` naming the file
    and what it lacks where it cannot be replayed."""
    try:
        checkpoint: Any = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # torch raises pickle, zip and runtime errors alike for a file that is no checkpoint
        raise RecordError(f"{path}: not a checkpoint ({type(exc).__name__}: {' '.join(str(exc).split())})") from None
    if not isinstance(checkpoint, dict) or "state_dict" not in checkpoint:
        raise RecordError(f"{path}: not a Lightning checkpoint (no 'state_dict')")
    record = checkpoint.get(RECORD_KEY)
    if record is None:
        raise RecordError(
            f"{path}: the checkpoint holds no '{RECORD_KEY}' record (the run's config, fitted input scaling and label "
            f"normalisation), which runs write since evsteer-predict exists: train the run again to replay it"
        )
    missing = [key for key in REQUIRED_PREPARED if key not in record["prepared"]]
    if missing:
        raise RecordError(f"{path}: its record of the prepared data lacks {', '.join(missing)}: train the run again")
    return checkpoint["state_dict"], RunRecord(
        record.get("run_id"), record.get("tracking_uri"), record["config"], record["prepared"]
    )
