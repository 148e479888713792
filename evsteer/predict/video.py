"""Video files from frames: MP4 (H.264) through imageio's ffmpeg plugin, the ``video`` extra, or, where that is not
installed, an animated GIF through Pillow (which matplotlib already needs)."""

from __future__ import annotations

import importlib
import logging
from pathlib import Path
from types import TracebackType

import numpy as np
from PIL import Image

log = logging.getLogger(__name__)

GIF_NOTE = "imageio-ffmpeg is not installed (pip install 'evsteer[video]'): writing an animated GIF instead of an MP4"


def mp4_available() -> bool:
    """Whether imageio and its ffmpeg plugin (with the ffmpeg binary it ships) can be imported."""
    try:
        importlib.import_module("imageio")
        importlib.import_module("imageio_ffmpeg")
    except ImportError:
        return False
    return True


class VideoWriter:
    """``with VideoWriter(stem, fps) as video: video.append(frame)``: writes ``stem.mp4``, or ``stem.gif`` (with one
    line saying so) without the ffmpeg plugin; ``path`` is the file written. Frames are uint8 (H, W, 3)."""

    def __init__(self, stem: Path, fps: float) -> None:
        self.fps = fps
        self.frames = 0
        self._gif: list[Image.Image] = []
        if mp4_available():
            import imageio.v2 as imageio

            self.path = stem.with_suffix(".mp4")
            self._mp4 = imageio.get_writer(
                self.path,
                fps=fps,
                codec="libx264",
                quality=7,
                macro_block_size=16,
                ffmpeg_log_level="error",
                output_params=["-preset", "veryfast"],  # 1.7x the frames per second of the default preset
            )
        else:
            print(GIF_NOTE)
            self.path, self._mp4 = stem.with_suffix(".gif"), None

    def append(self, frame: np.ndarray) -> None:
        if self._mp4 is not None:
            self._mp4.append_data(frame)
        else:  # GIF frames are palette images: a third of the bytes, kept until the file is written
            self._gif.append(Image.fromarray(frame).quantize(colors=128, method=Image.Quantize.MEDIANCUT))
        self.frames += 1

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, kind: type | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        if self._mp4 is not None:
            self._mp4.close()
        elif self._gif:
            first, *rest = self._gif
            first.save(self.path, save_all=True, append_images=rest, duration=round(1000 / self.fps), loop=0)
