"""A small in-memory stand-in for ``evsteer.data.prepare.PreparedData`` (same interface), for unit tests of the
training code that should not depend on sample preparation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class FakeSampleSet:
    images: np.ndarray  # (n, C, H, W) float32 in [0, 1]
    labels_norm: np.ndarray
    scale_deg: float
    mirror: float = 0.0

    def __post_init__(self) -> None:
        n = len(self.images)
        self.labels_deg = self.labels_norm * self.scale_deg
        self.speed_kmh = np.full(n, 50.0)
        self.t_us = np.arange(n, dtype=np.int64) * 50_000
        self.recording = np.array(["rec0"] * n)
        self.sequence = np.arange(n) // 10
        self.window = np.arange(n)

    def __len__(self) -> int:
        return len(self.images)

    def inputs(self, indices) -> np.ndarray:
        return self.images[np.asarray(indices)]

    def context(self, indices, length: int) -> np.ndarray:
        index = np.asarray(indices)[:, None] - np.arange(length - 1, -1, -1)[None, :]
        return self.images[np.clip(index, 0, None)]


@dataclass
class ScaleNormalizer:
    """Degrees <-> [-1, 1] by one scale, as ``LabelNormalizer`` does with a zero mean."""

    scale_deg: float

    def normalize(self, deg: np.ndarray) -> np.ndarray:
        return np.clip(np.asarray(deg) / self.scale_deg, -1, 1).astype(np.float32)

    def denormalize(self, norm: np.ndarray) -> np.ndarray:
        return np.asarray(norm) * self.scale_deg


class FakePreparedData:
    """Images whose label is a smooth function of their content, so a model can learn it."""

    def __init__(
        self,
        channels: int = 2,
        size: tuple[int, int] = (64, 64),
        n: dict | None = None,
        seed: int = 0,
        scale_deg: float = 30.0,
    ) -> None:
        rng = np.random.default_rng(seed)
        self.scale_deg = scale_deg
        self.input_shape = (channels, *size)
        self.splits = {}
        for name, count in (n or {"train": 64, "val": 24, "test": 40}).items():
            images = rng.random((count, channels, *size), dtype=np.float32)
            half = size[1] // 2
            label = images[..., :half].mean(axis=(1, 2, 3)) - images[..., half:].mean(axis=(1, 2, 3))
            self.splits[name] = FakeSampleSet(images, np.clip(label * 20, -1, 1).astype(np.float32), scale_deg)
        self.normalizer = ScaleNormalizer(scale_deg)
        self.info = {"fake": True, "n_train": len(self.splits["train"])}
        self.label_stats = {"scale_deg": scale_deg}

    def split(self, name: str) -> FakeSampleSet:
        return self.splits[name]

    def denormalize(self, labels_norm: np.ndarray) -> np.ndarray:
        return np.asarray(labels_norm) * self.scale_deg
