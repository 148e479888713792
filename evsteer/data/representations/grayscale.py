"""The latest APS frame before the end of each window, area-averaged to the output size."""

from __future__ import annotations

import time
from collections.abc import MutableMapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import h5py
import numpy as np

from evsteer.data.ddd17 import RecordingError
from evsteer.data.frames import area_resize, crop, latest_distinct_pairs, to_uint16
from evsteer.data.representations.base import Representation
from evsteer.data.settings import positive

if TYPE_CHECKING:
    from evsteer.data.cache import WindowGrid
    from evsteer.data.ddd17 import Recording
    from evsteer.data.settings import RecordingSpec


@dataclass(frozen=True)
class Grayscale(Representation):
    """One channel: the frame whose exposure ended last before the window's end, divided by ``full_scale``.

    The cache holds each frame once (resized) and, per window, the indices of the latest and the previous distinct
    frame, which is all that the frame-based representations read.
    """

    full_scale: float = 65535.0

    channels: ClassVar[int] = 1
    cache_kind: ClassVar[str] = "frames"
    stored: ClassVar[str] = "frames"

    def __post_init__(self) -> None:
        super().__post_init__()
        positive(self.full_scale, "preparation.frame_full_scale")

    def write_cache(
        self, rec: Recording, f: h5py.File, grid: WindowGrid, spec: RecordingSpec, timing: MutableMapping[str, float]
    ) -> None:
        out_h, out_w = spec.output_size
        frames_ds = spec.create_dataset(f, "frames", (0, out_h, out_w), np.uint16, maxshape=(None, out_h, out_w))
        t_end = grid.t_end
        times = []
        for start, stop in spec.spans(grid):
            t0 = time.perf_counter()
            frame_t, images = rec.frames(None if start == 0 else int(t_end[start - 1]), int(t_end[stop - 1]))
            t1 = time.perf_counter()
            resized = to_uint16(area_resize(crop(images, spec.crop), spec.output_size))
            t2 = time.perf_counter()
            frames_ds.resize(frames_ds.shape[0] + len(resized), axis=0)
            frames_ds[frames_ds.shape[0] - len(resized) :] = resized
            t3 = time.perf_counter()
            times.append(frame_t)
            timing["decode"] += t1 - t0
            timing["resize"] += t2 - t1
            timing["write"] += t3 - t2
            timing["frames"] += len(frame_t)
        frame_t = np.concatenate(times)
        if len(frame_t) == 0:
            raise RecordingError(f"{rec.path}: no APS frames in the recording (needed by frame-based modalities)")
        f["frame_t_us"] = frame_t
        f["frame_index"] = latest_distinct_pairs(frame_t, t_end).astype(np.int32)

    def input_rows(self, f: h5py.File) -> np.ndarray:
        return f["frame_index"][:, :1].astype(np.intp)

    def scale(self, stored: np.ndarray) -> np.ndarray:
        return (stored[0].astype(np.float32) / float(self.full_scale))[:, None]
