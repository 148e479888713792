"""Serves prepared samples (``evsteer.data.prepare.PreparedData``) to Lightning, one whole batch per dataset item
so that the sample cache is read batch-wise, in an order fixed by (seed, epoch) so that resuming is exact."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytorch_lightning as pl
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from evsteer.data.augment import mirror_drive
from evsteer.data.settings import PreparationError

SPLITS = ("train", "val", "test")


class SampleBatches(Dataset):
    """A ``SampleSet`` whose items are batches: ``dataset[[i, j, ...]]`` or ``dataset[(indices, mirrored)]`` -> dict
    of tensors ``x`` (inputs, or sequences of ``sequence_length`` windows ending at each sample), ``y`` (normalised
    label), ``y_deg``, ``index``; the samples flagged in ``mirrored`` are served as ``mirror_drive`` makes them,
    their labels normalised by ``normalize``."""

    def __init__(
        self,
        samples: Any,
        sequence_length: int | None = None,
        normalize: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> None:
        self.samples, self.sequence_length, self.normalize = samples, sequence_length, normalize
        self.labels_norm = np.asarray(samples.labels_norm, dtype=np.float32)
        self.labels_deg = np.asarray(samples.labels_deg, dtype=np.float32)

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, item: list[int] | tuple[list[int], list[bool]]) -> dict[str, torch.Tensor]:
        indices, mirrored = item if isinstance(item, tuple) else (item, None)
        order = np.argsort(np.asarray(indices, dtype=np.int64), kind="stable")
        index = np.asarray(indices, dtype=np.int64)[order]
        if self.sequence_length:
            x = self.samples.context(index, self.sequence_length)
        else:
            x = self.samples.inputs(index)
        y, y_deg = self.labels_norm[index], self.labels_deg[index]
        if mirrored is not None:
            flip = np.asarray(mirrored, dtype=bool)[order]
            if flip.any():
                if self.normalize is None:
                    raise ValueError("mirrored samples need the label normalisation (normalize=...)")
                x[flip], y_deg[flip] = mirror_drive(x[flip], y_deg[flip])  # y_deg: a copy (fancy indexing)
                y = np.asarray(self.normalize(y_deg), dtype=np.float32)
        return {
            "x": torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32)),
            "y": torch.from_numpy(np.asarray(y, dtype=np.float32)),
            "y_deg": torch.from_numpy(np.asarray(y_deg, dtype=np.float32)),
            "index": torch.from_numpy(index),
        }


class EpochBatches(Sampler[list[int]]):
    """Index batches of ``n`` samples: a permutation drawn from (seed, epoch) when ``shuffle``, else in order.
    Lightning calls ``set_epoch``, so an epoch's order does not depend on what ran before it. With ``mirror`` > 0
    each batch comes as (indices, mirrored flags), each flag set with that probability, drawn from the same key."""

    def __init__(
        self,
        n: int,
        batch_size: int,
        shuffle: bool,
        seed: int = 0,
        drop_last: bool = False,
        per_epoch: bool = True,
        mirror: float = 0.0,
    ) -> None:
        self.n, self.batch_size, self.shuffle, self.seed, self.drop_last = n, batch_size, shuffle, seed, drop_last
        self.per_epoch, self.mirror = per_epoch, mirror
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.n // self.batch_size if self.drop_last else -(-self.n // self.batch_size)

    def __iter__(self) -> Iterator[list[int] | tuple[list[int], list[bool]]]:
        key = [self.seed, self.epoch] if self.per_epoch else [self.seed]
        rng = np.random.default_rng(key)
        order = rng.permutation(self.n) if self.shuffle else np.arange(self.n)
        mirrored = rng.random(self.n) < self.mirror
        for start in range(0, len(self) * self.batch_size, self.batch_size):
            batch = order[start : start + self.batch_size].tolist()
            yield (batch, mirrored[start : start + self.batch_size].tolist()) if self.mirror > 0 else batch


class SteeringDataModule(pl.LightningDataModule):
    """Train / val / test loaders over a ``PreparedData``; ``sequence_length`` set for recurrent models. A split
    without samples is refused when the module is made, so before a run is started, not in the middle of it."""

    def __init__(
        self,
        data: Any,
        batch_size: int = 32,
        eval_batch_size: int | None = None,
        num_workers: int = 0,
        sequence_length: int | None = None,
        seed: int = 0,
    ) -> None:
        super().__init__()
        self.data, self.batch_size = data, batch_size
        self.eval_batch_size = eval_batch_size or batch_size
        self.num_workers, self.sequence_length, self.seed = num_workers, sequence_length, seed
        for split in SPLITS:
            if len(data.split(split)) == 0:
                raise PreparationError(
                    f"the {split} split has no samples: see the preparation config (split, filters) and the dataset"
                )

    def _loader(
        self, split: str, batch_size: int, shuffle: bool, per_epoch: bool = True, augment: bool = True
    ) -> DataLoader:
        samples = self.data.split(split)
        return DataLoader(
            SampleBatches(samples, self.sequence_length, normalize=self.data.normalizer.normalize),
            batch_size=None,
            sampler=EpochBatches(
                len(samples),
                batch_size,
                shuffle,
                self.seed,
                per_epoch=per_epoch,
                mirror=samples.mirror if augment else 0.0,
            ),
            num_workers=self.num_workers,
            persistent_workers=self.num_workers > 0,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", self.batch_size, shuffle=True)

    # Evaluation batches in one fixed random order: a preset that limits them (limit_val_batches) then evaluates
    # a sample spread over the whole split, the same every epoch, instead of its first minutes.
    def val_dataloader(self) -> DataLoader:
        return self._loader("val", self.eval_batch_size, shuffle=True, per_epoch=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", self.eval_batch_size, shuffle=True, per_epoch=False)

    def train_eval_dataloader(self) -> DataLoader:
        """The training split without augmentation, in evaluation batches in one fixed random order: the trained
        model's training-split metrics (``Trainer.predict``; ``limit_predict_batches`` makes them a sample spread
        over the whole split)."""
        return self._loader("train", self.eval_batch_size, shuffle=True, per_epoch=False, augment=False)
