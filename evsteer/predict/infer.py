"""A trained run replayed on one recording with the run's own preparation: its representation with the input
scaling fitted in training, its cache settings (the cache made by ``evsteer.data.cache``, shared with training
where the run prepared this recording), its label normalisation and its train/val/test split."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import torch
from hydra.utils import instantiate
from tqdm import tqdm

from evsteer.data.cache import ensure_caches
from evsteer.data.protocol import input_rows, sequences, usable_span
from evsteer.data.representations import Representation
from evsteer.data.samples import InputStore, SampleSet
from evsteer.data.settings import PreparationError, Protocol, protocol, recording_spec
from evsteer.data.split import LabelNormalizer, SampleFilter
from evsteer.errors import UserError
from evsteer.training.datamodule import SampleBatches
from evsteer.training.record import RunRecord

SPLIT_NAMES = ("train", "val", "test", "none")  # none: in a val/test sequence, but left out by the guard or filter


class ModelMismatchError(UserError, ValueError):
    """The checkpoint's weights do not fit the network its record describes (another modality or model)."""


@dataclass(frozen=True)
class Replay:
    """The windows of one recording that have an input and a label, their samples and their predictions."""

    recording: Path
    rotate180: bool
    representation: Representation
    samples: SampleSet  # inputs readable by sample index (``samples.inputs``)
    time_s: np.ndarray  # window end, seconds since the recording's first window
    split: np.ndarray  # str: the split the run put (or would put) each window in, one of SPLIT_NAMES
    prediction_deg: np.ndarray


def fitted_representation(record: RunRecord) -> Representation:
    """The run's representation with the scaling it fitted on its training windows."""
    return instantiate(record.prepared["fitted_representation"], _convert_="all")


def run_rotation(record: RunRecord, recording: Path) -> bool | None:
    """Whether the run read ``recording`` rotated by 180 degrees; None if the run did not prepare it."""
    for path, rotated in zip(record.prepared["recordings"], record.prepared.get("rotate180", [])):
        if Path(path).resolve() == recording.resolve():
            return bool(rotated)
    return None


def window_splits(record: RunRecord, rules: Protocol, recording: Path, f: h5py.File, usable: np.ndarray) -> np.ndarray:
    """The split of each window of the open cache ``f``: a training sequence's windows are ``train`` (or ``val``,
    where the run validated on that sequence), a test sequence's ``test`` where the run's guard and evaluation
    filter keep it, else ``none``. A recording the run did not prepare is read uncut, with validation windows
    only where the split mode holds it out by time (the fraction split)."""
    t_start, t_end = f["t_start_us"][:], f["t_end_us"][:]
    recordings = [Path(p).resolve() for p in record.prepared["recordings"]]
    index = recordings.index(recording.resolve()) if recording.resolve() in recordings else None
    cut = (0.0, 0.0) if index is None else tuple(record.prepared.get("cuts_s", [(0.0, 0.0)] * len(recordings))[index])
    span = usable_span(t_start, t_end, cut, str(recording))
    local_seq, near, in_val = sequences(t_start, t_end, int(f.attrs["t_origin_us"]), span, rules)
    is_train = local_seq % 2 == 0
    clear = (t_start >= span[0]) & (t_end <= span[1]) & ~near
    if index is not None:
        in_val = np.isin(local_seq + record.prepared["sequence_base"][index], record.prepared["val_sequences"])
    speed_rule = SampleFilter(rules.eval_filter.min_speed_kmh)
    evaluated = usable & clear & speed_rule.keep(f["steering_deg"][:], f["speed_kmh"][:], np.random.default_rng(0))
    split = np.where(is_train, "train", np.where(evaluated, "test", "none")).astype("<U5")
    split[in_val] = np.where(evaluated[in_val], "val", "none")
    return split


def load_net(
    record: RunRecord, state_dict: dict[str, torch.Tensor], input_shape: tuple[int, int, int]
) -> torch.nn.Module:
    """The run's network for ``input_shape`` with the checkpoint's weights, in evaluation mode."""
    net = instantiate(record.config["model"]["net"], _partial_=True)(input_shape=input_shape)
    weights = {key.removeprefix("net."): value for key, value in state_dict.items() if key.startswith("net.")}
    try:
        net.load_state_dict(weights)
    except RuntimeError as exc:
        detail = " ".join(str(exc).split())[:300]
        raise ModelMismatchError(
            f"the checkpoint's weights do not fit model={record.config['model']['name']} on the "
            f"{record.config['modality']['name']} input of shape {list(input_shape)} its record names (a checkpoint "
            f"of another modality or model?): {detail}"
        ) from None
    return net.eval().to(memory_format=torch.channels_last)


def predict_degrees(
    net: torch.nn.Module, batches: SampleBatches, normalizer: LabelNormalizer, batch: int
) -> np.ndarray:
    """The network's angle for every sample of ``batches``, in degrees, in evaluation batches of ``batch``."""
    out = []
    with torch.inference_mode():
        for start in tqdm(range(0, len(batches), batch), desc="predict", unit="batch"):
            x = batches[list(range(start, min(start + batch, len(batches))))]["x"]
            out.append(net(x).float().numpy())
    return normalizer.denormalize(np.concatenate(out)).astype(np.float64) if out else np.zeros(0)


def replay(
    record: RunRecord,
    state_dict: dict[str, torch.Tensor],
    recording: Path,
    cache_dir: Path,
    only_split: str | None = None,
    rotate180: bool | None = None,
) -> Replay:
    """Prepare ``recording``'s cache as the run prepared its own (reused where it exists), and predict the angle of
    each of its windows that has an input and a label; ``only_split`` keeps the windows of that split only."""
    if not recording.is_file():
        raise PreparationError(f"{recording}: no such recording")
    prep = record.config["preparation"]
    representation = fitted_representation(record)
    spec = recording_spec(prep, representation)
    rules = protocol(prep)
    if only_split in ("val", "test") and rules.eval_filter.small_angle_keep < 1.0:
        raise PreparationError(
            "preparation.filters.eval.small_angle_keep < 1 draws the evaluated windows at random over the whole "
            f"dataset, so the run's {only_split} windows of one recording cannot be told: leave out --split"
        )
    net = load_net(record, state_dict, (representation.channels, *spec.output_size))  # a mismatch stops here
    rotated = run_rotation(record, recording) if rotate180 is None else rotate180
    (cache,), _ = ensure_caches([recording], spec, representation, cache_dir, 1, [bool(rotated)])
    with h5py.File(cache, "r") as f:
        rows, has_input = input_rows(f, representation)
        usable = f["label_valid"][:] & has_input
        split = window_splits(record, rules, recording, f, usable)
        keep = usable & (split == only_split if only_split else True)
        window = np.flatnonzero(keep)
        t_end = f["t_end_us"][:]
        labels, speed = f["steering_deg"][:][window], f["speed_kmh"][:][window]
        t0 = int(f["t_start_us"][0])
    stats = record.prepared["label_stats"]
    normalizer = LabelNormalizer(stats["mean_deg"], stats["std_deg"], stats["trim_sigma"])
    store = InputStore([cache], representation, [rows], np.array([int(np.argmax(has_input))], np.intp))
    samples = SampleSet(
        name="predict",
        labels_deg=labels.astype(np.float32),
        labels_norm=normalizer.normalize(labels),
        speed_kmh=speed.astype(np.float32),
        t_us=t_end[window].astype(np.int64),
        recording=np.zeros(len(window), np.int32),
        sequence=np.zeros(len(window), np.int64),
        window=window.astype(np.int64),
        store=store,
    )
    batches = SampleBatches(samples, record.config["model"].get("sequence_length"))
    prediction = predict_degrees(net, batches, normalizer, int(record.config["data"]["eval_batch_size"]))
    return Replay(
        recording, bool(rotated), representation, samples, (t_end[window] - t0) / 1e6, split[window], prediction
    )
