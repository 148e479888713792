"""Training-time augmentation as pure functions on plain arrays."""

from __future__ import annotations

import numpy as np


def mirror_drive(inputs: np.ndarray, steering_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The left-right mirror image of a drive: inputs (..., H, W) flipped along the width, steering negated.

    A left bend seen in a mirror is a right bend, so the pair is as plausible as the original; it doubles the
    variety of bends a small dataset shows (the scene's handedness, e.g. driving on the right, is mirrored too).
    """
    return np.ascontiguousarray(inputs[..., ::-1]), -np.asarray(steering_deg)
