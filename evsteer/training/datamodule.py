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
    each batch comes as (indices, mirrored flags), each flag set with that probability, drawn from the same key.

    Under DDP each of ``world_size`` processes gets its own part of every global batch of ``batch_size *
    world_size`` samples (process ``rank`` the ``rank``-th of its ``np.array_split`` parts): a run on W processes
    with ``batch_size = B / W`` sees in each step the samples that one process with ``batch_size = B`` sees, the
    same for any W. A part left empty (the last global batch holds fewer samples than processes) is skipped, or,
    with ``equal_steps``, the whole last batch is, so that every process makes the same number of steps, as
    DDP's gradient all-reduce needs."""

    def __init__(
        self,
        n: int,
        batch_size: int,
        shuffle: bool,
        seed: int = 0,
        drop_last: bool = False,
        per_epoch: bool = True,
        mirror: float = 0.0,
        rank: int = 0,
        world_size: int = 1,
        equal_steps: bool = False,
    ) -> None:
        self.n, self.batch_size, self.shuffle, self.seed, self.drop_last = n, batch_size, shuffle, seed, drop_last
        self.per_epoch, self.mirror = per_epoch, mirror
        self.rank, self.world_size, self.equal_steps = rank, world_size, equal_steps
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def _global_batches(self) -> list[tuple[int, int]]:
        """(start, stop) of the global batches of an epoch, those this process's part of would be empty left out."""
        size = self.batch_size * self.world_size
        batches = [(start, min(start + size, self.n)) for start in range(0, self.n, size)]
        last = batches[-1][1] - batches[-1][0] if batches else size
        if (self.drop_last and last < size) or (self.equal_steps and last < self.world_size):
            batches.pop()
        return [(start, stop) for start, stop in batches if stop - start > self.rank]

    def __len__(self) -> int:
        return len(self._global_batches())

    def __iter__(self) -> Iterator[list[int] | tuple[list[int], list[bool]]]:
        key = [self.seed, self.epoch] if self.per_epoch else [self.seed]
        rng = np.random.default_rng(key)
        order = rng.permutation(self.n) if self.shuffle else np.arange(self.n)
        mirrored = rng.random(self.n) < self.mirror
        for start, stop in self._global_batches():
            part = np.array_split(np.arange(start, stop), self.world_size)[self.rank]
            batch = order[part].tolist()
            yield (batch, mirrored[part].tolist()) if self.mirror > 0 else batch


class SteeringDataModule(pl.LightningDataModule):
    """Train / val / test loaders over a ``PreparedData``; ``sequence_length`` set for recurrent models. A split
    without samples is refused when the module is made, so before a run is started, not in the middle of it. Under
    DDP ``batch_size`` and ``eval_batch_size`` are per process: each process gets its part of every batch of all
    processes together (``EpochBatches``)."""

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

    def _shard(self) -> tuple[int, int]:
        """(rank, world size) of this process in the trainer that asks for a loader; (0, 1) without one."""
        return (self.trainer.global_rank, self.trainer.world_size) if self.trainer is not None else (0, 1)

    def _loader(
        self,
        split: str,
        batch_size: int,
        shuffle: bool,
        per_epoch: bool = True,
        augment: bool = True,
        equal_steps: bool = False,
    ) -> DataLoader:
        samples = self.data.split(split)
        rank, world_size = self._shard()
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
                rank=rank,
                world_size=world_size,
                equal_steps=equal_steps,
            ),
            num_workers=self.num_workers,
            persistent_workers=self.num_workers > 0,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", self.batch_size, shuffle=True, equal_steps=True)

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
