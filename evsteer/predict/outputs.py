"""What ``evsteer-predict`` writes for a replay: the CSV of every window, the video, a still of it and the summary
figure."""

from __future__ import annotations

import csv
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from PIL import Image
from tqdm import tqdm

from evsteer.data.ddd17 import Recording
from evsteer.data.frames import latest_frames
from evsteer.predict.infer import Replay
from evsteer.predict.render import FrameRenderer, summary_figure
from evsteer.predict.video import VideoWriter

APS_SPAN_US = 5_000_000  # APS frames are read this much recording time at a time (bounds memory)
INPUT_BATCH = 64  # model inputs read from the cache at a time


def write_csv(replay: Replay, path: Path) -> Path:
    """One row per window: ``time_s`` (since the recording's first window), ``t_us`` (host µs, the window's end, as in
    a run's ``test_predictions.csv``), ``truth_deg``, ``prediction_deg``, ``speed_kmh``, ``split``."""
    samples = replay.samples
    columns = {
        "time_s": np.round(replay.time_s, 6),
        "t_us": samples.t_us,
        "truth_deg": samples.labels_deg,
        "prediction_deg": replay.prediction_deg,
        "speed_kmh": samples.speed_kmh,
        "split": replay.split,
    }
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(columns)
        writer.writerows(zip(*(c.tolist() for c in columns.values())))
    return path


def aps_frames(recording: Path, rotate180: bool, t_query: np.ndarray) -> Iterator[np.ndarray | None]:
    """The latest APS frame ended before each of the increasing host times ``t_query`` (None where the recording
    has none in the ``APS_SPAN_US`` before the first), read ``APS_SPAN_US`` of recording time at a time."""
    latest_image = None
    with Recording(recording, rotate180=rotate180) as rec:
        begin, read_from = 0, int(t_query[0]) - APS_SPAN_US if len(t_query) else 0
        while begin < len(t_query):
            end = int(np.searchsorted(t_query, t_query[begin] + APS_SPAN_US))
            span = t_query[begin:end]
            frame_t, images = rec.frames(read_from, int(span[-1]))  # every frame ended before the span's last time
            for k in latest_frames(frame_t, span):
                if k >= 0:
                    latest_image = images[k]
                yield latest_image
            begin, read_from = end, int(span[-1])


def renderer(replay: Replay) -> FrameRenderer:
    """The frame renderer of the replay's windows."""
    samples = replay.samples
    return FrameRenderer(replay.time_s, samples.labels_deg, replay.prediction_deg, replay.representation.name)


def write_still(replay: Replay, path: Path, seconds: float) -> Path:
    """The video frame of the window nearest ``seconds`` (``time_s``) as a PNG."""
    i = int(np.argmin(np.abs(replay.time_s - seconds)))
    samples = replay.samples
    aps = next(aps_frames(replay.recording, replay.rotate180, samples.t_us[i : i + 1]))
    frame = renderer(replay).frame(i, aps, samples.inputs([i])[0], float(samples.speed_kmh[i]))
    Image.fromarray(frame).save(path)
    return path


def write_video(replay: Replay, stem: Path, frame_step: int = 1) -> tuple[Path, int, float]:
    """The video of every ``frame_step``-th window at real time; returns its path, its frame count and the frames
    drawn and encoded per second."""
    samples = replay.samples
    shown = np.arange(0, len(samples), frame_step)
    window_s = replay.representation.window_us / 1e6
    draw = renderer(replay)
    aps = aps_frames(replay.recording, replay.rotate180, samples.t_us[shown])
    started = time.perf_counter()
    with (
        VideoWriter(stem, fps=1.0 / (window_s * frame_step)) as video,
        tqdm(total=len(shown), desc="video", unit="frame") as bar,
    ):
        for batch in range(0, len(shown), INPUT_BATCH):
            rows = shown[batch : batch + INPUT_BATCH]
            for i, x in zip(rows, samples.inputs(rows)):
                video.append(draw.frame(int(i), next(aps), x, float(samples.speed_kmh[i])))
            bar.update(len(rows))
    elapsed = time.perf_counter() - started
    return video.path, video.frames, video.frames / max(elapsed, 1e-9)


def write_summary(replay: Replay, path: Path, title: str) -> Path:
    """The summary figure (``render.summary_figure``) of the replay."""
    return summary_figure(
        replay.time_s, replay.samples.labels_deg.astype(np.float64), replay.prediction_deg, replay.split, title, path
    )
