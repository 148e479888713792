"""The difference of the two latest distinct APS frames before the end of each window, mapped onto [0, 1]."""

from __future__ import annotations

from dataclasses import dataclass

import h5py
import numpy as np

from evsteer.data.frames import DIFF_SCALINGS, difference_image
from evsteer.data.representations.grayscale import Grayscale
from evsteer.data.settings import one_of


@dataclass(frozen=True)
class GrayscaleDiff(Grayscale):
    """One channel: ``difference_image`` of the latest and the previous distinct frame, each divided by
    ``full_scale``, with the paper's ``linear`` or the released code's ``log`` scaling. Reads the same cache as
    ``Grayscale``."""

    scaling: str = "linear"

    def __post_init__(self) -> None:
        super().__post_init__()
        one_of(self.scaling, DIFF_SCALINGS, "preparation.diff_scaling")

    def input_rows(self, f: h5py.File) -> np.ndarray:
        return f["frame_index"][:, :2].astype(np.intp)

    def scale(self, stored: np.ndarray) -> np.ndarray:
        latest, previous = stored.astype(np.float32) / float(self.full_scale)
        return difference_image(latest, previous, self.scaling)[:, None]
