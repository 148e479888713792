"""Checkpoints that cost only what they are still good for.

While a run trains, ``ModelCheckpoint`` keeps the best checkpoint and ``last.ckpt`` with the optimiser state, so
that a killed run resumes (``ckpt_path=<run dir>/checkpoints/last.ckpt``). Once its training has ended normally
nothing is left to resume: the best checkpoint is rewritten weights-only (what ``save_weights_only=True`` writes)
and ``last.ckpt`` removed, unless ``keep_last`` keeps it for training on. That is a third of the bytes of the best
checkpoint and none of the last: 271.6 MB -> 45.3 MB for a smoke ResNet18 run.
"""

from __future__ import annotations

import logging
from pathlib import Path

import pytorch_lightning as pl
import torch
from pytorch_lightning.callbacks import ModelCheckpoint

from evsteer.common import atomic_path

log = logging.getLogger(__name__)

# What a checkpoint holds beyond Lightning's weights-only one (connectors/checkpoint_connector.dump_checkpoint).
RESUME_STATE_KEYS = ("callbacks", "optimizer_states", "lr_schedulers")


def slim_checkpoint(path: str | Path, extra_keys: tuple[str, ...] = ()) -> int:
    """Rewrite the checkpoint at ``path`` without its resume state (the optimiser's, the schedulers', the callbacks'
    and ``extra_keys``), atomically; the bytes saved (0 where it had none)."""
    path = Path(path)
    checkpoint = torch.load(path, map_location="cpu", weights_only=False)
    drop = [key for key in (*RESUME_STATE_KEYS, *extra_keys) if key in checkpoint]
    if not drop:
        return 0
    before = path.stat().st_size
    for key in drop:
        del checkpoint[key]
    with atomic_path(path) as tmp:
        torch.save(checkpoint, tmp)
    return before - path.stat().st_size


class SlimCheckpoints(pl.Callback):
    """When the fit ends normally (not on an error, Ctrl-C or SIGTERM), slim the best checkpoint of the trainer's
    ``ModelCheckpoint`` and remove its last one unless ``keep_last``.

    It does so in ``on_fit_end``, before the logger's ``finalize`` logs the checkpoints (``logger.log_model=true``),
    so the artifact store too gets the slim best checkpoint only; the test and the training-split evaluation that
    follow load it (``ckpt_path="best"``, or its path after a fit on several processes: the weights only)."""

    def __init__(self, keep_last: bool = False) -> None:
        self.keep_last = keep_last

    def on_fit_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        checkpoint = trainer.checkpoint_callback
        if not trainer.is_global_zero or not isinstance(checkpoint, ModelCheckpoint):
            return
        best, last = checkpoint.best_model_path, checkpoint.last_model_path
        if best and Path(best).is_file():
            saved = slim_checkpoint(best, (type(trainer.precision_plugin).__qualname__,))
            log.info("best checkpoint %s kept weights-only (%.0f MB less)", best, saved / 1e6)
        if last and last != best and not self.keep_last and Path(last).is_file():
            Path(last).unlink()
            checkpoint.last_model_path = ""
            log.info("removed %s: the run has finished (callbacks.slim_checkpoints.keep_last=true keeps it)", last)
