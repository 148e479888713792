"""Training speed at the cpu preset's input size, ratios measured in one run.

1. Training-step samples/s (forward, backward, Adam step) of each model on in-memory batches.
2. Evaluation samples/s of each model (inference mode, the evaluation batch size) in channels-last memory, as
   ``ChannelsLastEvaluation`` evaluates, against the default layout (target: >= 1.05x, a measurable gain).
3. The data loader's samples/s over the real prepared cache (synthetic dataset, cpu preset preparation), which
   must be several times what the models consume (target: >= 3x the training rate).
4. Lightning against a plain PyTorch loop on the same model and batches: per-step time ratio (target <= 1.10).

    python benchmarks/bench_train.py [--threads 1] [--steps 12] [--repeats 5] [--dataset-size smoke] [--json F]
"""

from __future__ import annotations

import argparse
import tempfile
import time
import warnings

import pytorch_lightning as pl
import torch
from hydra.utils import instantiate
from report import Figures, best_of, json_argument, print_machine
from torch.utils.data import DataLoader, Dataset

from evsteer.data.prepare import prepare
from evsteer.tables.spec import compose_job
from evsteer.training.datamodule import SteeringDataModule
from evsteer.training.module import SteeringRegressor

MODELS = {"resnet18": "events", "resnet50": "events", "pilotnet": "grayscale", "cnn_lstm": "grayscale"}


def compose_cfg(overrides: list[str]):
    return compose_job(["preset=cpu", *overrides])


class FixedBatches(Dataset):
    """The same few random batches, served as a map-style dataset of whole batches (as the datamodule does)."""

    def __init__(self, batches: list[dict[str, torch.Tensor]], steps: int) -> None:
        self.batches, self.steps = batches, steps

    def __len__(self) -> int:
        return self.steps

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return self.batches[i % len(self.batches)]


def make_module(cfg, shape) -> SteeringRegressor:
    net = instantiate(cfg.model.net, _partial_=True)(input_shape=shape)
    return SteeringRegressor(
        net,
        instantiate(cfg.loss),
        instantiate(cfg.optimizer),
        denormalize=lambda y: y,
        scheduler=instantiate(cfg.scheduler),
    )


def random_batches(cfg, shape, n: int = 3) -> list[dict[str, torch.Tensor]]:
    size = cfg.data.batch_size
    length = cfg.model.sequence_length
    x_shape = (size, length, *shape) if length else (size, *shape)
    return [
        {
            "x": torch.rand(x_shape),
            "y": torch.rand(size) * 2 - 1,
            "y_deg": torch.zeros(size),
            "index": torch.arange(size),
        }
        for _ in range(n)
    ]


def plain_loop(module: SteeringRegressor, loader: DataLoader, warmup: int) -> float:
    """Seconds per step after ``warmup`` steps of the plain PyTorch equivalent of the Lightning training loop."""
    optimizer = module.optimizer_factory(module.parameters())
    scheduler = module.scheduler_factory(optimizer)
    module.train()
    for step, batch in enumerate(loader):
        if step == warmup:
            start = time.perf_counter()
        loss = module.loss(module(batch["x"]), batch["y"], 0)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        scheduler.step()
    return (time.perf_counter() - start) / (len(loader) - warmup)


class StepTimer(pl.Callback):
    def __init__(self, warmup: int) -> None:
        self.warmup, self.start, self.end, self.steps = warmup, 0.0, 0.0, 0

    def on_train_batch_start(self, trainer, module, batch, batch_idx):
        if batch_idx == self.warmup:
            self.start = time.perf_counter()

    def on_train_batch_end(self, trainer, module, outputs, batch, batch_idx):
        self.end, self.steps = time.perf_counter(), batch_idx + 1 - self.warmup


def lightning_loop(module: SteeringRegressor, loader: DataLoader, warmup: int) -> float:
    timer = StepTimer(warmup)
    with tempfile.TemporaryDirectory() as root:
        trainer = pl.Trainer(
            max_epochs=1,
            accelerator="cpu",
            deterministic=True,
            logger=False,
            callbacks=[timer],
            enable_checkpointing=False,
            enable_progress_bar=False,
            enable_model_summary=False,
            limit_val_batches=0,
            default_root_dir=root,
        )
        trainer.fit(module, train_dataloaders=loader)
    return (timer.end - timer.start) / timer.steps


def evaluation_rate(cfg, shape, memory_format: torch.memory_format, repeats: int) -> float:
    """Samples/s of the model's forward pass on evaluation batches in inference mode, weights in ``memory_format``."""
    module = make_module(cfg, shape).eval().to(memory_format=memory_format)
    size, length = cfg.data.eval_batch_size, cfg.model.sequence_length
    x = torch.rand((size, length, *shape) if length else (size, *shape))
    with torch.inference_mode():
        return size / best_of(lambda: module(x), repeats)


def loader_rate(cfg, seconds: float = 10.0) -> tuple[float, tuple[int, int, int]]:
    data = prepare(cfg.dataset, cfg.subset.name, cfg.modality, cfg.preparation)
    datamodule = SteeringDataModule(data, **cfg.data, sequence_length=cfg.model.sequence_length, seed=0)
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for batch in datamodule.train_dataloader():
            n += len(batch["y"])
            if time.perf_counter() - start >= seconds:
                break
    return n / (time.perf_counter() - start), data.input_shape


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--steps", type=int, default=12, help="timed training steps per model (after 2 warm-up)")
    parser.add_argument("--repeats", type=int, default=5, help="interleaved Lightning / plain-loop repetitions")
    parser.add_argument("--dataset-size", default="smoke", help="synthetic dataset size for the loader measurement")
    parser.add_argument("--data-dir", default=None, help="paths.data_dir for the prepared cache (default: project)")
    json_argument(parser)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    warnings.filterwarnings("ignore")
    # short sequences so that even the seconds-long smoke recordings have every split; the rate does not depend on it
    data_overrides = [
        f"dataset.size={args.dataset_size}",
        "preparation.split.train_s=2",
        "preparation.split.test_s=1",
    ] + ([f"paths.data_dir={args.data_dir}"] if args.data_dir else [])
    warmup = 2
    print_machine()
    figures = Figures("bench_train")
    print(f"threads={args.threads}  batch={compose_cfg([]).data.batch_size}  steps={args.steps}")
    for model, modality in MODELS.items():
        cfg = compose_cfg([f"model={model}", f"modality={modality}", *data_overrides])
        load, shape = loader_rate(cfg, seconds=5.0)
        batches = random_batches(cfg, shape)
        loader = DataLoader(FixedBatches(batches, warmup + args.steps), batch_size=None)
        train = cfg.data.batch_size / plain_loop(make_module(cfg, shape), loader, warmup)
        size = "x".join(map(str, shape))
        print(f"-- {model}, {modality} {size}")
        print(f"   training: {train:,.1f} samples/s")
        fast = evaluation_rate(cfg, shape, torch.channels_last, args.repeats)
        default = evaluation_rate(cfg, shape, torch.contiguous_format, args.repeats)
        figures.add(
            f"evaluation in channels-last, {model} {size}", fast, "samples/s", "default layout", default, 1.05, "ratio"
        )
        figures.add(f"data loader vs training, {model} {size}", load, "samples/s", "training", train, 3, "ratio")

    cfg = compose_cfg(["model=resnet18"])
    shape = (2, *cfg.preparation.output_size)
    loader = DataLoader(FixedBatches(random_batches(cfg, shape), warmup + args.steps), batch_size=None)
    plain, lightning = [], []
    for _ in range(args.repeats):  # interleaved, best of n: the machine is shared and noisy
        plain.append(plain_loop(make_module(cfg, shape), loader, warmup))
        lightning.append(lightning_loop(make_module(cfg, shape), loader, warmup))
    print(f"-- Lightning vs plain loop (resnet18, {'x'.join(map(str, shape))}), per-step time ratio target <= 1.10")
    batch = cfg.data.batch_size
    figures.add(
        "Lightning training loop, resnet18",
        batch / min(lightning),
        "samples/s",
        "plain PyTorch loop",
        batch / min(plain),
        round(1 / 1.10, 3),
        "ratio",
    )
    figures.write(args.json)


if __name__ == "__main__":
    main()
