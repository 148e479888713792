"""Bounded disk: finished runs keep one weights-only best checkpoint, generation and sweeps refuse to start without
the space they need, and evsteer-clean removes what can be regenerated."""

from __future__ import annotations

from pathlib import Path

import pytest
import pytorch_lightning as pl
import torch

from evsteer.tables.spec import compose_job as compose_train
from evsteer.training.train import train


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory) -> Path:
    """Synthetic smoke recordings and their prepared samples, shared by the runs of this module."""
    return tmp_path_factory.mktemp("data")


class FailInSecondEpoch(pl.Callback):
    """A fault after the first epoch's checkpoints: the run is to be resumed, not slimmed."""

    def on_train_epoch_start(self, trainer, pl_module):
        if trainer.current_epoch == 1:
            raise RuntimeError("fault in the second epoch")


def smoke_run(root: Path, data_dir: Path, *extra: str) -> dict[str, float]:
    overrides = ["preset=smoke", "model=pilotnet", "modality=grayscale", f"paths.root_dir={root}"]
    return train(compose_train([*overrides, f"paths.data_dir={data_dir}", f"paths.output_dir={root}/run", *extra]))


def checkpoints(root: Path) -> dict[str, dict]:
    return {p.name: torch.load(p, weights_only=False) for p in sorted((root / "run" / "checkpoints").glob("*.ckpt"))}


def test_a_finished_run_keeps_one_weights_only_best_checkpoint(tmp_path, data_dir):
    metrics = smoke_run(tmp_path, data_dir)
    (name, best), *others = checkpoints(tmp_path).items()
    assert name.startswith("best-epoch") and not others  # last.ckpt removed
    assert "state_dict" in best and not {"optimizer_states", "lr_schedulers", "callbacks"} & set(best)
    assert metrics["test/rmse_deg"] > 0 and metrics["train/rmse_deg"] > 0  # both loaded the slim best checkpoint


def test_keep_last_keeps_the_last_checkpoint_with_its_optimiser_state(tmp_path, data_dir):
    smoke_run(tmp_path, data_dir, "callbacks.slim_checkpoints.keep_last=true")
    found = checkpoints(tmp_path)
    assert sorted(found)[1] == "last.ckpt" and "optimizer_states" in found["last.ckpt"]
    assert "optimizer_states" not in found[sorted(found)[0]]


def test_a_run_that_fails_in_training_keeps_what_it_resumes_from(tmp_path, data_dir):
    with pytest.raises(RuntimeError, match="fault in the second epoch"):
        smoke_run(tmp_path, data_dir, "trainer.max_epochs=2", f"+callbacks.fault._target_={__name__}.FailInSecondEpoch")
    found = checkpoints(tmp_path)
    assert "last.ckpt" in found and all("optimizer_states" in c for c in found.values())
