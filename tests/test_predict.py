"""evsteer-predict on a smoke-trained run: the run's own test windows and predictions come back from the recording
alone, the video has frames that show something, and every way to get it wrong ends in one line, exit 2."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import torch
from hydra.utils import instantiate
from mlflow.tracking import MlflowClient
from PIL import Image, ImageDraw

from evsteer.cli.predict import main
from evsteer.data.representations.base import representation_node
from evsteer.predict.render import FRAME_SIZE, input_rgb, wheel
from evsteer.predict.video import GIF_NOTE
from evsteer.tables.spec import compose_job
from evsteer.training.record import RECORD_KEY
from evsteer.training.train import train


@dataclass(frozen=True)
class Trained:
    root: Path
    tracking_uri: str
    run_id: str
    checkpoint: Path
    recording: Path
    test_rows: list[dict]  # the run's test_predictions.csv rows of ``recording``
    n_val: int  # the run's validation samples (all of them from ``recording``, the smoke dataset's only one)


def read_csv(path: Path) -> list[dict]:
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Trained:
    """One smoke PilotNet run on events (the synthetic smoke dataset: one 6 s recording), its checkpoint logged."""
    root = tmp_path_factory.mktemp("predict")
    overrides = ["preset=smoke", "model=pilotnet", f"paths.root_dir={root}", f"paths.output_dir={root}/run"]
    train(compose_job([*overrides, "logger.log_model=true"]))
    uri = f"sqlite:///{root}/mlflow.db"
    client = MlflowClient(tracking_uri=uri)
    (run,) = client.search_runs([client.get_experiment_by_name("synthetic").experiment_id])
    predictions = read_csv(Path(client.download_artifacts(run.info.run_id, "test_predictions.csv", str(root))))
    (recording,) = sorted((root / "data" / "synthetic" / "smoke").glob("*.hdf5"))
    rows = [r for r in predictions if r["recording"] == recording.name]
    n_val = int(run.data.params["prepared.n_val"])
    return Trained(root, uri, run.info.run_id, Path(run.data.tags["best_checkpoint"]), recording, rows, n_val)


def predict(trained: Trained, out: Path, *extra: str, source: str | None = None) -> int:
    source = trained.run_id if source is None else source
    return main([source, str(trained.recording), "--tracking-uri", trained.tracking_uri, "--out", str(out), *extra])


def test_the_test_split_replays_the_runs_test_windows_and_predictions(trained, tmp_path, capsys):
    assert predict(trained, tmp_path, "--split", "test") == 0
    rows = read_csv(tmp_path / "predictions.csv")
    assert trained.test_rows and len(rows) == len(trained.test_rows)
    by_time = {int(r["t_us"]): r for r in trained.test_rows}
    assert {int(r["t_us"]) for r in rows} == set(by_time)
    for row in rows:
        theirs = by_time[int(row["t_us"])]
        assert abs(float(row["prediction_deg"]) - float(theirs["prediction_deg"])) < 1e-4
        assert float(row["truth_deg"]) == pytest.approx(float(theirs["truth_deg"]), abs=1e-4)
        assert float(row["speed_kmh"]) == pytest.approx(float(theirs["speed_kmh"]), abs=1e-4)
        assert row["split"] == "test"
    times = [float(r["time_s"]) for r in rows]
    assert times == sorted(times) and times[0] >= 0

    frames = iio.imread(tmp_path / "video.mp4", index=None)
    assert frames.shape[0] == len(rows) and frames.shape[-1] == 3
    assert frames.std() > 0 and not np.array_equal(frames[0], frames[-1])
    with Image.open(tmp_path / "summary.png") as png:
        assert png.format == "PNG" and min(png.size) > 100
    assert "frames/s" in capsys.readouterr().out


def test_every_window_gets_its_split_and_the_checkpoint_alone_replays_it(trained, tmp_path):
    assert predict(trained, tmp_path, "--no-video", "--still", "3", source=str(trained.checkpoint)) == 0
    rows = read_csv(tmp_path / "predictions.csv")
    splits = [r["split"] for r in rows]
    assert {"train", "val", "test"} <= set(splits) and splits.count("test") == len(trained.test_rows)
    assert splits.count("val") == trained.n_val
    assert not (tmp_path / "video.mp4").exists() and (tmp_path / "summary.png").is_file()
    still = np.asarray(Image.open(tmp_path / "still.png"))
    assert still.shape == (FRAME_SIZE[1], FRAME_SIZE[0], 3) and still.std() > 0


def test_without_the_ffmpeg_plugin_the_video_is_a_gif(trained, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import imageio_ffmpeg raises ImportError
    assert predict(trained, tmp_path, "--split", "test", "--frame-step", "3") == 0
    assert GIF_NOTE in capsys.readouterr().out and not (tmp_path / "video.mp4").exists()
    frames = iio.imread(tmp_path / "video.gif", index=None)
    assert frames.shape[0] == math.ceil(len(trained.test_rows) / 3) and frames.std() > 0


def test_log_artifacts_puts_the_outputs_under_the_run(trained, tmp_path):
    assert predict(trained, tmp_path, "--split", "test", "--no-video", "--log-artifacts") == 0
    client = MlflowClient(tracking_uri=trained.tracking_uri)
    folder = f"predict/{trained.recording.stem}"
    logged = {Path(a.path).name for a in client.list_artifacts(trained.run_id, folder)}
    assert logged == {"predictions.csv", "summary.png"}


def rewritten(trained: Trained, path: Path, change) -> Path:
    """A copy of the run's checkpoint with ``change`` applied to its dict."""
    checkpoint = torch.load(trained.checkpoint, map_location="cpu", weights_only=False)
    change(checkpoint)
    torch.save(checkpoint, path)
    return path


def as_grayscale(checkpoint: dict) -> None:
    """The record says grayscale (one channel), the weights take events (two)."""
    record = checkpoint[RECORD_KEY]
    record["config"]["modality"] = {**record["config"]["modality"], "name": "grayscale"}
    record["prepared"]["fitted_representation"] = {
        "_target_": "evsteer.data.representations.grayscale.Grayscale",
        "name": "grayscale",
        "window_ms": 50.0,
    }


@pytest.mark.parametrize(
    "case, message",
    [
        ("run", "run 0123456789abcdef0123456789abcdef: no such run in sqlite:///"),
        ("recording", "nowhere.hdf5: no such recording"),
        ("path", "no.ckpt: neither a checkpoint file nor an MLflow run id"),
        ("modality", "do not fit model=pilotnet on the grayscale input of shape [1, 64, 86]"),
        ("old", f"holds no '{RECORD_KEY}' record"),
        ("store", "mlfow_typo.db: no MLflow store there"),
    ],
)
def test_mistakes_end_in_one_line_exit_2(trained, tmp_path, capsys, case, message):
    source, recording, uri = trained.run_id, str(trained.recording), trained.tracking_uri
    if case == "run":
        source = "0123456789abcdef0123456789abcdef"
    elif case == "recording":
        recording = str(tmp_path / "nowhere.hdf5")
    elif case == "path":
        source = str(tmp_path / "no.ckpt")
    elif case == "modality":
        source = str(rewritten(trained, tmp_path / "gray.ckpt", as_grayscale))
    elif case == "old":
        source = str(rewritten(trained, tmp_path / "old.ckpt", lambda c: c.pop(RECORD_KEY)))
    else:
        uri = f"sqlite:///{tmp_path}/mlfow_typo.db"
    assert main([source, recording, "--tracking-uri", uri, "--out", str(tmp_path / "out"), "--no-video"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("evsteer-predict: ") and message in err[0], err


def test_a_positive_angle_turns_the_wheel_counter_clockwise():
    def mark_column(angle: float) -> float:
        image = Image.new("RGB", (200, 200))
        wheel(ImageDraw.Draw(image), (100, 100), 60, angle, (0, 255, 0))
        white = np.argwhere(np.asarray(image).min(axis=2) == 255)  # the mark at the top of the rim is white
        return float(white[:, 1].mean())

    assert mark_column(0) == pytest.approx(100, abs=2)
    assert mark_column(90) < 60 < 140 < mark_column(-90)  # +90: the top of the wheel turns to the left


def test_event_inputs_show_on_red_and_off_blue():
    x = np.zeros((2, 4, 4), np.float32)
    x[0, 0, 0], x[1, 1, 1] = 1.0, 1.0
    rgb = input_rgb(x)
    assert rgb.shape == (4, 4, 3) and rgb.dtype == np.uint8
    assert rgb[0, 0, 0] > rgb[0, 0, 2] and rgb[1, 1, 2] > rgb[1, 1, 0] and not rgb[2, 2].any()
    assert input_rgb(np.full((1, 3, 3), 0.5, np.float32))[..., 0].tolist() == [[127] * 3] * 3


def test_a_fitted_fusion_is_recorded_so_that_it_is_built_again_with_its_parts_and_clip():
    """The prepared data's ``fitted_representation`` (JSON, as a run logs it) builds the fitted composite again:
    its event part with the clip fitted on the run's training windows, its frame part, their shared window."""
    cfg = compose_job(["modality=fusion", "modality@modality.events=voxel", "paths.root_dir=/tmp/h"])
    built = instantiate(cfg.modality)
    fitted = dataclasses.replace(built, events=dataclasses.replace(built.events, clip=(2.5,)))
    again = instantiate(json.loads(json.dumps(representation_node(fitted))), _convert_="all")
    assert again.events.clip == [2.5] and again.frames == fitted.frames and again.channels == fitted.channels == 6
    stored = [np.full((1, 2, 5, 4, 4), 5.0, np.float16), np.full((1, 2, 4, 4), 65535, np.uint16)]
    np.testing.assert_array_equal(again.scale(stored), fitted.scale(stored))
