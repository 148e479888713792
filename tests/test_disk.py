"""Bounded disk: finished runs keep one weights-only best checkpoint, generation and sweeps refuse to start without
the space they need, and evsteer-clean removes what can be regenerated."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import pytorch_lightning as pl
import torch
from hydra.utils import instantiate

import evsteer.cli.reproduce as reproduce
from evsteer.common import NO_SPACE_CHECK, DiskSpaceError
from evsteer.data.synthetic import compose_config
from evsteer.tables.spec import compose_job as compose_train
from evsteer.training.train import train

FREE = 2_000_000  # bytes a patched disk_usage reports free


def tiny_dataset(root: Path, seconds: float = 0.5):
    size = f"+dataset.sizes.tiny={{seed: 4, seconds: {seconds}, recordings_per_subset: 1, conditions: [day,night]}}"
    overrides = [f"dataset.root={root}", "dataset.size=tiny", "dataset.n_jobs=1", size]
    return instantiate(compose_config("synth", overrides).dataset)


@pytest.fixture
def little_space(monkeypatch):
    """A disk with FREE bytes free, whatever the real one has; the override unset."""
    real = shutil.disk_usage
    monkeypatch.setattr(shutil, "disk_usage", lambda path: real(path)._replace(free=FREE))
    monkeypatch.setenv(NO_SPACE_CHECK, "0")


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


def test_generation_refuses_to_start_without_the_space_then_the_override_lets_it(tmp_path, little_space, monkeypatch):
    root = tmp_path / "data"
    dataset = tiny_dataset(root)
    needed = dataset.estimated_bytes(dataset.plan())
    with pytest.raises(DiskSpaceError) as refused:
        dataset.generate()
    line = str(refused.value)
    assert f"needs about {needed / 1e6:.0f} MB in {root}, which has 2 MB free" in line
    assert "EVSTEER_NO_SPACE_CHECK=1" in line and "\n" not in line
    assert not root.exists()  # nothing started
    monkeypatch.setenv(NO_SPACE_CHECK, "1")
    assert dataset.generate().is_file()


def test_the_recording_estimate_is_an_upper_one(tmp_path):
    dataset = tiny_dataset(tmp_path / "data", seconds=1.0)
    estimate = dataset.estimated_bytes(dataset.plan())
    made = sum(p.stat().st_size for p in (tmp_path / "data").glob("rec*.hdf5")) if dataset.generate() else 0
    assert 0.3 * estimate < made <= estimate


def test_evsteer_synth_says_so_in_one_line(tmp_path):
    """A recording longer than any disk holds (8.7 PB): refused whatever the machine's free space."""
    huge = "+dataset.sizes.huge={seed: 1, seconds: 1.0e9, recordings_per_subset: 1, conditions: [day]}"
    args = [f"paths.root_dir={tmp_path}", f"dataset.root={tmp_path}/data", "dataset.size=huge", huge]
    out = subprocess.run(
        [sys.executable, "-m", "evsteer.data.synthetic.cli", *args], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 1 and "Traceback" not in out.stderr
    (line,) = out.stderr.splitlines()
    assert line.startswith("evsteer-synth: generating 1 recording(s) of synthetic/huge needs about 8700000.0 GB in ")
    assert line.endswith(
        "free: free some space (evsteer-clean --dry-run lists what can be regenerated), write "
        "elsewhere, or use EVSTEER_NO_SPACE_CHECK=1 to start anyway"
    )
    assert not (tmp_path / "data").exists()


def test_a_sweep_refuses_to_start_without_the_space(tmp_path, little_space, monkeypatch, capsys):
    started = []
    monkeypatch.setattr(reproduce, "run_child", lambda command, env: started.append(env) or 1)
    argv = ["table1", "preset=smoke", f"paths.root_dir={tmp_path}"]
    assert reproduce.main(argv) == 1 and not started
    (line,) = [x for x in capsys.readouterr().err.splitlines() if "needs about" in x]
    assert line.startswith("evsteer-reproduce: the sweep of table1 needs about ")
    assert f"in {tmp_path}/multirun and {tmp_path}/data/synthetic/smoke and " in line
    assert line.endswith("or use --no-space-check to start anyway")
    reproduce.main([*argv, "--no-space-check"])
    assert len(started) == 1 and started[0][NO_SPACE_CHECK] == "1"  # the child's generation is not refused either
