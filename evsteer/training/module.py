"""The steering regressor as a LightningModule: loss on normalised labels, metrics in degrees."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytorch_lightning as pl
import torch
import torch.nn.functional as F
from torch import nn

from evsteer.metrics import steering_metrics
from evsteer.training.record import RECORD_KEY


class NonFiniteMetricsError(FloatingPointError):
    """A run's loss or metrics are NaN or infinite: the run fails rather than leave a result that looks done."""


class InverseTimeDecay:
    """Keras' ``decay`` argument as an ``LambdaLR`` factor: lr = lr_0 / (1 + decay * step) (the released code),
    optionally ramped up linearly over the first ``warmup_steps`` steps, so that the first Adam steps of a
    randomly initialised network do not throw its outputs far off the label range."""

    def __init__(self, decay: float, warmup_steps: int = 0) -> None:
        if warmup_steps < 0:
            raise ValueError(f"scheduler.lr_lambda.warmup_steps must be >= 0, got {warmup_steps}")
        self.decay = decay
        self.warmup_steps = warmup_steps

    def __call__(self, step: int) -> float:
        ramp = min(1.0, (step + 1) / self.warmup_steps) if self.warmup_steps else 1.0
        return ramp / (1.0 + self.decay * step)


class MSELoss(nn.Module):
    """Mean squared error of the batch (the paper's loss)."""

    def forward(self, pred: torch.Tensor, target: torch.Tensor, epoch: int) -> torch.Tensor:
        return F.mse_loss(pred, target)


class HardMiningMSELoss(nn.Module):
    """The released code's loss: mean of the ``k`` largest squared errors of the batch, with ``k`` = ``k_max``
    until ``start_epoch`` and then decaying towards ``k_min``: round(k_max - (k_max - k_min)(1 - exp(-(e - start) /
    tau))), never above ``k_max`` (the batch size by default)."""

    def __init__(self, k_max: int = 32, k_min: int = 10, start_epoch: int = 30, tau: float = 30.0) -> None:
        super().__init__()
        self.k_max, self.k_min, self.start_epoch, self.tau = k_max, k_min, start_epoch, tau

    def k(self, epoch: int) -> int:
        if epoch < self.start_epoch:
            return self.k_max
        decay = 1.0 - math.exp(-(epoch - self.start_epoch) / self.tau)
        return min(self.k_max, round(self.k_max - (self.k_max - self.k_min) * decay))

    def forward(self, pred: torch.Tensor, target: torch.Tensor, epoch: int) -> torch.Tensor:
        squared = (pred - target).pow(2)
        return squared.topk(min(self.k(epoch), squared.numel())).values.mean()


class ChannelsLastEvaluation(pl.Callback):
    """Evaluate (validation, test, predict) in channels-last memory, train in the default layout.

    On the 2-core CPU the convolutions run 20-40% faster on channels-last weights (``benchmarks/bench_train.py``),
    and the predictions move by float rounding only; training keeps the default layout, so that its results stay
    bit-identical to runs made before this callback."""

    def _channels_last(self, trainer: pl.Trainer, module: pl.LightningModule) -> None:
        module.to(memory_format=torch.channels_last)

    def _default_layout(self, trainer: pl.Trainer, module: pl.LightningModule) -> None:
        module.to(memory_format=torch.contiguous_format)

    on_validation_start = on_test_start = on_predict_start = _channels_last
    on_validation_end = on_test_end = on_predict_end = _default_layout


class SteeringRegressor(pl.LightningModule):
    """Trains ``net`` on normalised labels; validation and test report ``rmse_deg`` and ``eva`` on the
    de-normalised predictions against the labels in degrees, and keep the test predictions (``test_predictions``).

    ``optimizer`` and ``scheduler`` are factories (Hydra ``_partial_``) taking the parameters / the optimiser;
    ``denormalize`` maps normalised labels back to degrees (``PreparedData.denormalize``).
    """

    def __init__(
        self,
        net: nn.Module,
        loss: nn.Module,
        optimizer: Callable[..., torch.optim.Optimizer],
        denormalize: Callable[[np.ndarray], np.ndarray],
        scheduler: Callable[[torch.optim.Optimizer], torch.optim.lr_scheduler.LRScheduler] | None = None,
        scheduler_interval: str = "step",
    ) -> None:
        super().__init__()
        self.net, self.loss = net, loss
        self.optimizer_factory, self.scheduler_factory = optimizer, scheduler
        self.scheduler_interval = scheduler_interval
        self.denormalize = denormalize
        self._outputs: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []
        self.test_predictions: dict[str, np.ndarray] = {}
        self.run_record: dict | None = None  # ``record.run_record``: written into every checkpoint, for replaying

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        if self.run_record is not None:
            checkpoint[RECORD_KEY] = self.run_record

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        loss = self.loss(self(batch["x"]), batch["y"], self.current_epoch)
        self.log("train/loss", loss, on_step=False, on_epoch=True, batch_size=len(batch["y"]), sync_dist=True)
        return loss

    def on_train_epoch_end(self) -> None:
        """Fail the run at the first epoch whose training loss is NaN or infinite: nothing after it can be valid."""
        loss = self.trainer.callback_metrics.get("train/loss")
        if loss is not None and not torch.isfinite(loss):
            raise NonFiniteMetricsError(
                f"train/loss is {loss.item()} in epoch {self.current_epoch}: the training samples hold NaN or "
                f"infinite inputs or labels, or training diverged (try a lower optimizer.lr)"
            )

    def _eval_step(self, batch: dict[str, torch.Tensor], stage: str) -> None:
        pred = self(batch["x"])
        loss = F.mse_loss(pred, batch["y"])
        self.log(f"{stage}/loss", loss, on_epoch=True, batch_size=len(batch["y"]), sync_dist=True)
        self._outputs.append((batch["index"].cpu(), pred.detach().float().cpu(), batch["y_deg"].cpu()))

    def _degrees(self, pred: np.ndarray) -> np.ndarray:
        return np.asarray(self.denormalize(pred), dtype=np.float64)

    def _whole_split(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(index, prediction, truth) of the epoch's samples on every process, each sample once: under DDP each
        process evaluates its own part of the split, and the metrics must be those of the whole split, the same on
        every process (``ModelCheckpoint`` and ``EarlyStopping`` monitor them on each); gathered in index order,
        one process's in the order it evaluated them."""
        local = tuple(torch.cat(t).numpy() for t in zip(*self._outputs)) if self._outputs else None
        self._outputs.clear()
        if self.trainer.world_size == 1:
            return local
        parts: list = [None] * self.trainer.world_size  # of unequal sizes: all_gather_object, not self.all_gather
        torch.distributed.all_gather_object(parts, local)
        arrays = tuple(np.concatenate(column) for column in zip(*(part for part in parts if part is not None)))
        _, first = np.unique(arrays[0], return_index=True)  # a distributed sampler would pad parts with repeats
        index, pred, truth = (column[first] for column in arrays)
        return index, pred, truth

    def _eval_epoch_end(self, stage: str) -> dict[str, np.ndarray]:
        index, pred, truth = self._whole_split()
        pred_deg = self._degrees(pred)
        for name, value in steering_metrics(truth, pred_deg).items():
            # The same value on every process: syncing it with max keeps it exact (and tells Lightning it is global).
            self.log(f"{stage}/{name}", value, sync_dist=True, reduce_fx="max")
        return {"index": index, "truth_deg": truth, "prediction_deg": pred_deg}

    def on_validation_epoch_start(self) -> None:
        self._outputs.clear()

    def validation_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        self._eval_step(batch, "val")

    def on_validation_epoch_end(self) -> None:
        if not self.trainer.sanity_checking:
            self._eval_epoch_end("val")
        self._outputs.clear()

    def on_test_epoch_start(self) -> None:
        self._outputs.clear()

    def test_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        self._eval_step(batch, "test")

    def on_test_epoch_end(self) -> None:
        self.test_predictions = self._eval_epoch_end("test")

    def predict_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> dict[str, np.ndarray]:
        """The batch's labels and predictions in degrees (``Trainer.predict``, e.g. the training split's EVA)."""
        pred = self(batch["x"]).detach().float().cpu().numpy()
        return {"truth_deg": batch["y_deg"].cpu().numpy(), "prediction_deg": self._degrees(pred)}

    def configure_optimizers(self):
        optimizer = self.optimizer_factory(self.parameters())
        if self.scheduler_factory is None:
            return optimizer
        scheduler = self.scheduler_factory(optimizer)
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": self.scheduler_interval}}
