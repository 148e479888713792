"""The LightningModule, losses, schedule and datamodule, on a small in-memory stand-in for the prepared data."""

import math

import numpy as np
import pytest
import pytorch_lightning as pl
import torch
from sklearn.metrics import explained_variance_score
from steering_fakes import FakePreparedData

from evsteer.models import CNNLSTM, PilotNet
from evsteer.training.datamodule import EpochBatches, SampleBatches, SteeringDataModule
from evsteer.training.module import (
    ChannelsLastEvaluation,
    HardMiningMSELoss,
    InverseTimeDecay,
    MSELoss,
    SteeringRegressor,
)

torch.set_num_threads(1)


def lr_sequence(make_scheduler, steps, lr=1e-3):
    """The learning rate of each of the first ``steps`` optimiser steps under a scheduler."""
    optimizer = torch.optim.Adam(torch.nn.Linear(1, 1).parameters(), lr=lr)
    scheduler = make_scheduler(optimizer)
    lrs = []
    for _ in range(steps):
        lrs.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        scheduler.step()
    return lrs


def test_inverse_time_decay_is_keras_decay():
    schedule = InverseTimeDecay(1e-4)
    assert schedule(0) == 1.0
    assert schedule(10_000) == pytest.approx(0.5)
    lrs = lr_sequence(lambda o: torch.optim.lr_scheduler.LambdaLR(o, schedule), 101, lr=1e-4)
    assert lrs[100] == pytest.approx(1e-4 / (1 + 1e-4 * 100))


def test_warmup_ramps_as_torch_linear_lr_then_decays():
    warmup = 25
    ours = lr_sequence(lambda o: torch.optim.lr_scheduler.LambdaLR(o, InverseTimeDecay(0.0, warmup)), 60)
    torch_ramp = lr_sequence(lambda o: torch.optim.lr_scheduler.LinearLR(o, 1 / warmup, 1.0, warmup - 1), 60)
    assert ours == pytest.approx(torch_ramp, rel=1e-12)
    assert ours[0] == pytest.approx(1e-3 / warmup) and ours[warmup - 1] == pytest.approx(1e-3)
    decayed = InverseTimeDecay(1e-4, warmup)
    assert decayed(10_000) == pytest.approx(0.5) and decayed(0) == pytest.approx(1 / warmup)
    with pytest.raises(ValueError, match="warmup_steps must be >= 0"):
        InverseTimeDecay(1e-4, -1)


def test_hard_mining_k_schedule_and_loss():
    loss = HardMiningMSELoss(k_max=32, k_min=10, start_epoch=30, tau=30)
    assert loss.k(0) == loss.k(30) == 32
    assert loss.k(60) == round(32 - 22 * (1 - math.exp(-1)))
    assert loss.k(1000) == 10
    assert HardMiningMSELoss(k_max=8, k_min=10).k(100) == 8
    pred, target = torch.arange(40.0), torch.zeros(40)
    assert loss(pred, target, epoch=0) == pytest.approx(float((torch.arange(8.0, 40.0) ** 2).mean()))
    assert loss(pred[:5], target[:5], epoch=0) == pytest.approx(MSELoss()(pred[:5], target[:5], 0).item())


def test_epoch_batches_are_seeded_permutations():
    sampler = EpochBatches(10, 4, shuffle=True, seed=7)
    first = list(sampler)
    assert [len(b) for b in first] == [4, 4, 2]
    assert sorted(i for b in first for i in b) == list(range(10))
    assert list(EpochBatches(10, 4, shuffle=True, seed=7)) == first
    sampler.set_epoch(1)
    assert list(sampler) != first
    assert list(EpochBatches(10, 4, shuffle=False)) == [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9]]
    assert len(EpochBatches(10, 4, shuffle=False, drop_last=True)) == 2


def test_sample_batches_serve_frames_and_sequences():
    data = FakePreparedData(channels=1)
    train = data.split("train")
    batch = SampleBatches(train)[[5, 1, 3]]
    assert batch["x"].shape == (3, 1, 64, 64) and batch["x"].dtype == torch.float32
    assert batch["index"].tolist() == [1, 3, 5]
    np.testing.assert_array_equal(batch["y"].numpy(), train.labels_norm[[1, 3, 5]])
    np.testing.assert_allclose(batch["y_deg"].numpy(), train.labels_deg[[1, 3, 5]], rtol=1e-6)
    sequences = SampleBatches(train, sequence_length=4)[[6, 7]]["x"]
    assert sequences.shape == (2, 4, 1, 64, 64)
    np.testing.assert_array_equal(sequences[0, -1].numpy(), train.images[6])
    np.testing.assert_array_equal(sequences[0, 0].numpy(), train.images[3])


def test_mirrored_samples_are_flipped_with_negated_normalised_labels():
    data = FakePreparedData(channels=2)
    train = data.split("train")
    batches = SampleBatches(train, normalize=data.normalizer.normalize)
    plain = batches[[4, 2, 9]]
    mixed = batches[([4, 2, 9], [True, False, True])]  # flags follow their indices through the sort
    assert mixed["index"].tolist() == [2, 4, 9]
    np.testing.assert_array_equal(mixed["x"][0].numpy(), plain["x"][0].numpy())
    np.testing.assert_array_equal(mixed["x"][1].numpy(), plain["x"][1].numpy()[..., ::-1])
    np.testing.assert_array_equal(mixed["x"][2].numpy(), plain["x"][2].numpy()[..., ::-1])
    np.testing.assert_allclose(mixed["y_deg"].numpy(), plain["y_deg"].numpy() * [1, -1, -1])
    np.testing.assert_allclose(mixed["y"].numpy(), data.normalizer.normalize(mixed["y_deg"].numpy()))
    sequences = SampleBatches(train, sequence_length=3, normalize=data.normalizer.normalize)[([6], [True])]["x"]
    np.testing.assert_array_equal(sequences[0, -1].numpy(), train.images[6][..., ::-1])
    with pytest.raises(ValueError, match="normalize"):
        SampleBatches(train)[([1], [True])]


def test_epoch_batches_draw_mirror_flags_from_the_epoch_key():
    sampler = EpochBatches(1000, 100, shuffle=True, seed=3, mirror=0.5)
    first = list(sampler)
    assert all(isinstance(b, tuple) and len(b[0]) == len(b[1]) for b in first)
    share = np.mean([f for _, flags in first for f in flags])
    assert 0.4 < share < 0.6
    assert list(EpochBatches(1000, 100, shuffle=True, seed=3, mirror=0.5)) == first
    sampler.set_epoch(1)
    assert [b[1] for b in sampler] != [b[1] for b in first]
    assert not any(f for _, flags in EpochBatches(50, 10, shuffle=True, mirror=1e-9) for f in flags)
    assert all(isinstance(b, list) for b in EpochBatches(10, 4, shuffle=True, mirror=0.0))


def test_datamodule_mirrors_training_batches_only():
    data = FakePreparedData(channels=1)
    data.split("train").mirror = 1.0
    datamodule = SteeringDataModule(data, batch_size=8, seed=0)
    batch = next(iter(datamodule.train_dataloader()))
    train = data.split("train")
    np.testing.assert_array_equal(batch["x"].numpy(), train.images[batch["index"].numpy()][..., ::-1])
    np.testing.assert_allclose(batch["y_deg"].numpy(), -train.labels_deg[batch["index"].numpy()], rtol=1e-6)
    val = next(iter(datamodule.val_dataloader()))
    np.testing.assert_array_equal(val["x"].numpy(), data.split("val").images[val["index"].numpy()])
    # the training split's metrics: unmirrored, every sample once, in one fixed order (a limit takes a spread sample)
    evaluated = list(datamodule.train_eval_dataloader())
    order = np.concatenate([b["index"].numpy() for b in evaluated])
    np.testing.assert_array_equal(np.sort(order), np.arange(len(train)))
    np.testing.assert_array_equal(evaluated[0]["x"].numpy(), train.images[evaluated[0]["index"].numpy()])
    again = np.concatenate([b["index"].numpy() for b in datamodule.train_eval_dataloader()])
    np.testing.assert_array_equal(again, order)


def fit(data, net, sequence_length=None, epochs=2, callbacks=()):
    pl.seed_everything(0, workers=True)
    module = SteeringRegressor(
        net(),
        MSELoss(),
        lambda p: torch.optim.Adam(p, lr=1e-3),
        data.denormalize,
        scheduler=lambda o: torch.optim.lr_scheduler.LambdaLR(o, InverseTimeDecay(1e-4)),
    )
    trainer = pl.Trainer(
        max_epochs=epochs,
        accelerator="cpu",
        deterministic=True,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        callbacks=list(callbacks),
    )
    datamodule = SteeringDataModule(data, batch_size=16, sequence_length=sequence_length, seed=0)
    trainer.fit(module, datamodule=datamodule)
    fit_metrics = set(trainer.callback_metrics)
    metrics = trainer.test(module, datamodule=datamodule, verbose=False)[0]
    return metrics, module.test_predictions, fit_metrics, module


def test_fit_reports_metrics_in_degrees_and_is_deterministic():
    data = FakePreparedData(channels=1)
    metrics, predictions, fit_metrics, _ = fit(data, lambda: PilotNet((1, 64, 64)))
    test = data.split("test")
    assert sorted(predictions["index"].tolist()) == list(range(len(test)))
    np.testing.assert_allclose(predictions["truth_deg"], test.labels_deg[predictions["index"]], rtol=1e-6)
    expected_rmse = np.sqrt(np.mean((predictions["truth_deg"] - predictions["prediction_deg"]) ** 2))
    assert metrics["test/rmse_deg"] == pytest.approx(expected_rmse, rel=1e-5)
    assert metrics["test/eva"] == pytest.approx(
        explained_variance_score(predictions["truth_deg"], predictions["prediction_deg"]), rel=1e-5, abs=1e-6
    )
    assert {"train/loss", "val/loss", "val/rmse_deg", "val/eva"} <= fit_metrics
    again, *_ = fit(data, lambda: PilotNet((1, 64, 64)))
    assert again == metrics


def test_fit_recurrent_model_on_sequences():
    data = FakePreparedData(channels=1, n={"train": 32, "val": 16, "test": 16})
    metrics, predictions, *_ = fit(data, lambda: CNNLSTM((1, 64, 64)), sequence_length=3, epochs=1)
    assert np.isfinite(metrics["test/rmse_deg"]) and len(predictions["index"]) == 16


class WeightLayouts(pl.Callback):
    """Whether the last convolution's weight is channels-last in each training and test step (the first one's has
    one input channel: both layouts at once)."""

    def __init__(self) -> None:
        self.seen: dict[str, set[bool]] = {"train": set(), "test": set()}

    def _record(self, stage: str, module: pl.LightningModule) -> None:
        conv = [m for m in module.modules() if isinstance(m, torch.nn.Conv2d)][-1]
        self.seen[stage].add(conv.weight.is_contiguous(memory_format=torch.channels_last))

    def on_train_batch_start(self, trainer, module, batch, batch_idx):
        self._record("train", module)

    def on_test_batch_start(self, trainer, module, batch, batch_idx, dataloader_idx=0):
        self._record("test", module)


@pytest.mark.parametrize(
    "net, sequence_length", [(lambda: PilotNet((1, 64, 64)), None), (lambda: CNNLSTM((1, 64, 64)), 3)]
)
def test_channels_last_evaluation_moves_no_metric_and_leaves_training_unchanged(net, sequence_length):
    data = FakePreparedData(channels=1, n={"train": 48, "val": 16, "test": 32})
    layouts = WeightLayouts()
    plain, plain_pred, _, plain_module = fit(data, net, sequence_length)
    fast, fast_pred, _, fast_module = fit(data, net, sequence_length, callbacks=[ChannelsLastEvaluation(), layouts])
    assert layouts.seen == {"train": {False}, "test": {True}}
    for a, b in zip(plain_module.parameters(), fast_module.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)  # validation in channels-last left training as it was
        assert b.is_contiguous()  # the default layout is back after the test
    np.testing.assert_array_equal(fast_pred["index"], plain_pred["index"])
    np.testing.assert_allclose(fast_pred["prediction_deg"], plain_pred["prediction_deg"], rtol=1e-4, atol=1e-4)
    for name in ("test/rmse_deg", "test/eva"):
        assert fast[name] == pytest.approx(plain[name], abs=1e-3)
