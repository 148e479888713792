"""A new user's first runs: one clear warning line when ImageNet weights fall back to random init, and logs that
read well when the output goes to a file."""

import logging
import subprocess
import sys
import urllib.error
from pathlib import Path

import pytest
import torchvision

from evsteer.models.resnet import ImageNetWeightsError
from evsteer.tables.spec import compose_job as compose_train
from evsteer.training.train import init_weights


def imagenet(*extra: str):
    return compose_train(["init=imagenet", *extra])


def fallback_line(caplog, cfg) -> str:
    """The one warning ``init_weights`` logs for ``cfg``, after checking that it fell back to random init."""
    with caplog.at_level(logging.WARNING):
        weights = init_weights(cfg)
    assert weights.fell_back and weights.imagenet_state is None
    (record,) = caplog.records
    assert record.levelno == logging.WARNING
    return record.getMessage()


def test_a_missing_weights_file_falls_back_with_one_line_that_says_how_to_provide_them(tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    line = fallback_line(
        caplog, imagenet("model=resnet50", f"init.weights_path={tmp_path}/absent.pth", "init.fallback=random")
    )
    assert "\n" not in line
    assert line.startswith(f"no ImageNet weights for resnet50 ({tmp_path}/absent.pth: init.weights_path names no file)")
    assert "RANDOM init instead (init.fallback=random)" in line
    assert "init.weights_path=/path/resnet50-0676ba61.pth" in line
    url = "https://download.pytorch.org/models/resnet50-0676ba61.pth"
    assert f"put resnet50-0676ba61.pth (from {url}) in {tmp_path}/torch/hub/checkpoints" in line


def test_weights_that_cannot_be_downloaded_fall_back_naming_the_url(monkeypatch, caplog):
    def offline(self, *args, **kwargs):
        raise urllib.error.URLError("Temporary failure in name resolution")

    monkeypatch.setattr(torchvision.models.WeightsEnum, "get_state_dict", offline)
    line = fallback_line(caplog, imagenet("model=resnet18", "init.fallback=random"))
    assert "\n" not in line
    assert "https://download.pytorch.org/models/resnet18-f37072fd.pth could not be had: URLError:" in line
    assert "Temporary failure in name resolution" in line
    assert "init.weights_path=/path/resnet18-f37072fd.pth" in line


def test_without_the_fallback_a_run_stops_with_the_way_out(tmp_path, caplog):
    with pytest.raises(ImageNetWeightsError) as err, caplog.at_level(logging.WARNING):
        init_weights(imagenet("model=resnet50", f"init.weights_path={tmp_path}/absent.pth"))
    message = str(err.value)
    assert message.startswith(f"no ImageNet weights for resnet50 ({tmp_path}/absent.pth: init.weights_path names no")
    assert "init.weights_path=/path/resnet50-0676ba61.pth" in message and message.endswith("or train with init=random")
    assert not caplog.records  # nothing fell back, so nothing to warn about


def logged(log: Path, module: str, *overrides: str) -> list[str]:
    """The lines ``python -m module overrides`` writes with stdout and stderr to a file (no terminal)."""
    with open(log, "w") as out:
        code = subprocess.run(
            [sys.executable, "-m", module, *overrides], stdout=out, stderr=subprocess.STDOUT, timeout=600
        ).returncode
    text = log.read_text()
    assert code == 0, text[-3000:]
    assert "\x1b[A" not in text  # no cursor-up codes of nested progress bars
    return text.splitlines()


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("first_run")


@pytest.fixture(scope="module")
def synth_log(root) -> list[str]:
    """The log of making the synthetic smoke dataset under ``root`` (the training run below reads it)."""
    return logged(root / "synth.log", "evsteer.data.synthetic.cli", "dataset.size=smoke", f"paths.root_dir={root}")


def test_a_synthetic_generation_log_has_no_per_update_lines(root, synth_log):
    assert len(synth_log) < 200
    assert synth_log[-1] == str(root / "data" / "synthetic" / "smoke" / "manifest.csv")
    recording = [line for line in synth_log if "rec1490000000.hdf5" in line]
    assert len(recording) == 1 and "generating" in recording[0]  # one line it is made in, no nested per-recording bar


def test_a_training_log_is_short_and_warns_once_at_the_start_of_a_fallback_run(root, synth_log):
    lines = logged(
        root / "train.log",
        "evsteer.training.train",
        "preset=smoke",
        "model=resnet18",
        "modality=grayscale",
        "init=imagenet",
        "init.fallback=random",
        f"init.weights_path={root}/absent.pth",
        "trainer.enable_progress_bar=true",  # asked for, but the output is no terminal
        f"paths.root_dir={root}",
    )
    assert len(lines) < 200
    warnings = [i for i, line in enumerate(lines) if "no ImageNet weights for resnet18" in line]
    epochs = [i for i, line in enumerate(lines) if line.startswith("Epoch 0, global step")]  # ModelCheckpoint's
    assert len(warnings) == 1 and len(epochs) == 1 and warnings[0] < epochs[0]
    assert "RANDOM init" in lines[warnings[0]] and "init.weights_path=/path/resnet18-f37072fd.pth" in lines[warnings[0]]
    assert not any("Epoch 0:" in line for line in lines)  # Lightning's bar is off in a log file
