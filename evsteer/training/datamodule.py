"""Serves prepared samples (``evsteer.data.prepare.PreparedData``) to Lightning, one whole batch per dataset item
so that the sample cache is read batch-wise, in an order fixed by (seed, epoch) so that resuming is exact."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytorch_lightning as pl
import torch
from torch.utils.data import DataLoader, Dataset, Sampler


class SampleBatches(Dataset):
    """A ``SampleSet`` whose items are batches: ``dataset[[i, j, ...]]`` -> dict of tensors ``x`` (inputs, or
    sequences of ``sequence_length`` windows ending at each sample), ``y`` (normalised label), ``y_deg``, ``index``."""

    def __init__(self, samples: Any, sequence_length: int | None = None) -> None:
        self.samples, self.sequence_length = samples, sequence_length
        self.labels_norm = np.asarray(samples.labels_norm, dtype=np.float32)
        self.labels_deg = np.asarray(samples.labels_deg, dtype=np.float32)

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, indices: list[int]) -> dict[str, torch.Tensor]:
        index = np.sort(np.asarray(indices, dtype=np.int64))
        if self.sequence_length:
            x = self.samples.context(index, self.sequence_length)
        else:
            x = self.samples.inputs(index)
        return {
            "x": torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32)),
            "y": torch.from_numpy(self.labels_norm[index]),
            "y_deg": torch.from_numpy(self.labels_deg[index]),
            "index": torch.from_numpy(index),
        }


class EpochBatches(Sampler[list[int]]):
    """Index batches of ``n`` samples: a permutation drawn from (seed, epoch) when ``shuffle``, else in order.
    Lightning calls ``set_epoch``, so an epoch's order does not depend on what ran before it."""

    def __init__(self, n: int, batch_size: int, shuffle: bool, seed: int = 0, drop_last: bool = False,
                 per_epoch: bool = True) -> None:
        self.n, self.batch_size, self.shuffle, self.seed, self.drop_last = n, batch_size, shuffle, seed, drop_last
        self.per_epoch = per_epoch
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.n // self.batch_size if self.drop_last else -(-self.n // self.batch_size)

    def __iter__(self) -> Iterator[list[int]]:
        key = [self.seed, self.epoch] if self.per_epoch else [self.seed]
        order = np.random.default_rng(key).permutation(self.n) if self.shuffle else np.arange(self.n)
        for start in range(0, len(self) * self.batch_size, self.batch_size):
            yield order[start:start + self.batch_size].tolist()


class SteeringDataModule(pl.LightningDataModule):
    """Train / val / test loaders over a ``PreparedData``; ``sequence_length`` set for recurrent models."""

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

    def _loader(self, split: str, batch_size: int, shuffle: bool, per_epoch: bool = True) -> DataLoader:
        samples = self.data.split(split)
        if len(samples) == 0:
            raise ValueError(f"the {split} split has no samples (see the preparation config and the dataset)")
        return DataLoader(
            SampleBatches(samples, self.sequence_length),
            batch_size=None,
            sampler=EpochBatches(len(samples), batch_size, shuffle, self.seed, per_epoch=per_epoch),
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
