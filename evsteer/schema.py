"""The types and ranges of the config groups, as structured-config schemas in Hydra's ConfigStore.

Each group's option files name their schema first in their defaults list (``- /schema/modality@_here_``), so that
Hydra type-checks every value while it composes the config (``modality.window_ms=abc`` fails there, naming the
key). OmegaConf checks types only; the ranges sit beside the types, as metadata of the schema's fields, and
``check_ranges`` checks them on the composed config, once, before a command does any work. Values keep the type the
YAML gives them (``Number`` is int or float), so that config hashes and logged params stay as they were.
"""

from __future__ import annotations

import operator
from collections.abc import Sequence
from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any, List, Optional, Union  # noqa: UP035 - OmegaConf reads these annotations

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, ListConfig, OmegaConf

from evsteer.common import SENSOR_HEIGHT, SENSOR_WIDTH
from evsteer.errors import UserError

Number = Union[int, float]  # noqa: UP007 - OmegaConf reads the annotation
Bound = float | Sequence[float] | None  # a sequence bounds each item of a list by its own value
COMPRESSIONS = ("blosc_lz4", "lzf", "gzip", "none")


class RangeError(UserError, ValueError):
    """A config value of the right type outside its range; the message names the key and the range."""


def bounded(
    *,
    gt: Bound = None,
    ge: Bound = None,
    le: Bound = None,
    lt: Bound = None,
    length: int | None = None,
    default: Any = MISSING,
) -> Any:
    """A schema field (value from the YAML, or ``default``) whose value, or each item of its list, must lie within
    the bounds."""
    limits = {"gt": gt, "ge": ge, "le": le, "lt": lt, "length": length}
    return field(default=default, metadata={k: v for k, v in limits.items() if v is not None})


def one_of(*choices: str | None, default: Any = MISSING) -> Any:
    """A schema field (value from the YAML, or ``default``) that must be one of ``choices``."""
    return field(default=default, metadata={"choices": choices})


@dataclass
class ModalitySchema:
    _target_: str = MISSING
    name: str = MISSING
    window_ms: Number = bounded(gt=0)  # the integration time T
    # windows of this many polarity events instead of window_ms (None); hashed away at None (training.tracking)
    window_events: Optional[int] = bounded(ge=1, default=None)  # noqa: UP045


@dataclass
class EventsSchema(ModalitySchema):
    percentile: Number = bounded(gt=0, le=100)  # set from preparation.event_percentile, or on its own
    scaling: str = MISSING


@dataclass
class VoxelSchema(ModalitySchema):
    bins: int = bounded(ge=1)  # temporal bins per window
    polarity: str = one_of("signed", "split")
    percentile: Number = bounded(gt=0, le=100)


@dataclass
class TimeSurfaceSchema(ModalitySchema):
    tau_ms: Number = bounded(gt=0)  # the decay time


@dataclass
class GrayscaleSchema(ModalitySchema):
    full_scale: Number = MISSING


@dataclass
class DiffSchema(GrayscaleSchema):
    scaling: str = MISSING


@dataclass
class FusionSchema(ModalitySchema):
    events: Any = MISSING  # a modality node of its own (conf/modality/), checked by its own schema
    frames: Any = MISSING


@dataclass
class CropSchema:
    top: int = bounded(ge=0)
    left: int = bounded(ge=0)
    height: int = bounded(gt=0, le=SENSOR_HEIGHT)
    width: int = bounded(gt=0, le=SENSOR_WIDTH)


@dataclass
class SignalsSchema:
    steering: str = MISSING
    speed: str = MISSING


@dataclass
class SplitSchema:
    # the paper's sequences, or Hu et al.'s share of each recording; the defaults are those hashed away (tracking)
    mode: str = one_of("alternating", "fraction", default="alternating")
    train_fraction: Number = bounded(gt=0, lt=1, default=0.7)  # mode fraction: the first share of each recording
    train_s: Number = bounded(gt=0)
    test_s: Number = bounded(gt=0)
    guard_s: Number = bounded(ge=0)
    val_fraction: Number = bounded(ge=0, lt=1)


@dataclass
class FilterSchema:
    min_speed_kmh: Optional[Number] = bounded(ge=0)  # noqa: UP045 - OmegaConf reads the annotation
    small_angle_deg: Optional[Number] = bounded(ge=0)  # noqa: UP045
    small_angle_keep: Number = bounded(ge=0, le=1)


@dataclass
class FiltersSchema:
    train: FilterSchema = field(default_factory=FilterSchema)
    eval: FilterSchema = field(default_factory=FilterSchema)


@dataclass
class AugmentSchema:
    mirror: Number = bounded(ge=0, le=1)  # a probability


@dataclass
class PreparationSchema:
    name: str = MISSING
    crop: Optional[CropSchema] = None  # noqa: UP045 - the whole sensor
    output_size: List[int] = bounded(gt=0, le=(SENSOR_HEIGHT, SENSOR_WIDTH), length=2)  # noqa: UP006
    label_offset_us: Optional[int] = bounded(ge=0)  # noqa: UP045
    label_offset_windows: Optional[int] = bounded(ge=0)  # noqa: UP045
    signals: SignalsSchema = field(default_factory=SignalsSchema)
    split: SplitSchema = field(default_factory=SplitSchema)
    filters: FiltersSchema = field(default_factory=FiltersSchema)
    augment: AugmentSchema = field(default_factory=AugmentSchema)
    trim_sigma: Number = bounded(gt=0)
    event_percentile: Number = bounded(gt=0, le=100)
    event_scaling: str = one_of("linear", "log")
    frame_full_scale: Number = bounded(gt=0)
    diff_scaling: str = one_of("linear", "log")
    seed: int = MISSING
    n_jobs: int = MISSING
    read_span_s: Number = bounded(gt=0)
    chunk_windows: int = bounded(ge=1)
    compression: str = one_of(*COMPRESSIONS)
    compression_level: Optional[int] = bounded(ge=0, le=9)  # noqa: UP045
    cache_dir: str = MISSING


@dataclass
class ModelSchema:
    name: str = MISSING
    imagenet: bool = MISSING
    min_input_px: Optional[int] = bounded(ge=1)  # noqa: UP045
    sequence_length: Optional[int] = bounded(ge=1)  # noqa: UP045 - windows per sample
    net: Any = MISSING


@dataclass
class InitSchema:
    name: str = MISSING
    pretrained: bool = MISSING
    weights: Optional[str] = MISSING  # noqa: UP045
    weights_path: Optional[str] = MISSING  # noqa: UP045
    fallback: Optional[str] = one_of(None, "random")  # noqa: UP045


@dataclass
class TrainerSchema:
    """The Lightning Trainer arguments the configs set (``+trainer.<argument>=...`` adds others)."""

    _target_: str = MISSING
    accelerator: str = MISSING
    devices: Any = MISSING  # per node: a count, a list of device indices, or "auto"
    num_nodes: int = bounded(ge=1)
    strategy: str = MISSING  # auto (one device), ddp, ddp_spawn, ...: Lightning's strategy names
    sync_batchnorm: bool = MISSING
    max_epochs: int = bounded(ge=1)
    limit_train_batches: Number = bounded(gt=0)
    limit_val_batches: Number = bounded(ge=0)
    limit_test_batches: Number = bounded(ge=0)
    limit_predict_batches: Number = bounded(ge=0)
    deterministic: bool = MISSING
    log_every_n_steps: int = bounded(ge=1)
    num_sanity_val_steps: int = MISSING
    enable_progress_bar: bool = MISSING
    enable_model_summary: bool = MISSING


SCHEMAS = {
    "modality/events": EventsSchema,
    "modality/grayscale": GrayscaleSchema,
    "modality/diff": DiffSchema,
    "modality/voxel": VoxelSchema,
    "modality/time_surface": TimeSurfaceSchema,
    "modality/fusion": FusionSchema,
    "preparation": PreparationSchema,
    "model": ModelSchema,
    "init": InitSchema,
    "trainer": TrainerSchema,
}


def register() -> None:
    """Store every schema as ``schema/<group>[/<option>]``, the name the option files give in their defaults."""
    store = ConfigStore.instance()
    for name, schema in SCHEMAS.items():
        group, _, option = f"schema/{name}".rpartition("/")
        store.store(group=group, name=option, node=schema)


def _shown(choice: str | None) -> str:
    return "null" if choice is None else choice


LIMITS = {"gt": (operator.gt, ">"), "ge": (operator.ge, ">="), "le": (operator.le, "<="), "lt": (operator.lt, "<")}


def _violation(value: Any, limits: dict, index: int | None = None) -> str | None:
    """What is wrong with ``value`` against the field's ``limits`` (item ``index`` of a list), or None."""
    if "choices" in limits:
        return None if value in limits["choices"] else f"must be one of {', '.join(map(_shown, limits['choices']))}"
    for name, (holds, sign) in LIMITS.items():
        bound = limits.get(name)
        if isinstance(bound, Sequence):
            bound = bound[index] if index is not None and index < len(bound) else None
        if value is not None and bound is not None and not holds(value, bound):
            return f"must be {sign} {bound:g}"
    return None


def _problem(value: Any, limits: dict) -> str | None:
    """What is wrong with a value, or with the first wrong item of a list, or None."""
    if not isinstance(value, ListConfig):
        problem = _violation(value, limits)
        return problem and f"it {problem}"
    if "length" in limits and len(value) != limits["length"]:
        return f"it must have {limits['length']} items"
    return next((f"item {i} {p}" for i, item in enumerate(value) if (p := _violation(item, limits, i))), None)


def _check_field(node: DictConfig, name: str, limits: dict, key: str) -> None:
    if OmegaConf.is_interpolation(node, name) or OmegaConf.is_missing(node, name):
        return  # checked where it points to; a missing value is OmegaConf's own error
    value = node[name]
    problem = _problem(value, limits)
    if problem:
        shown = list(value) if isinstance(value, ListConfig) else value
        raise RangeError(f"{key}={shown} is invalid: {problem}")


def check_ranges(cfg: DictConfig, prefix: str = "") -> None:
    """Raise a ``RangeError`` naming the first value of ``cfg`` outside the range its schema gives (interpolations
    are checked where they point to)."""
    schema = OmegaConf.get_type(cfg)
    limited = {f.name: dict(f.metadata) for f in fields(schema) if f.metadata} if is_dataclass(schema) else {}
    for name in cfg:
        key = f"{prefix}{name}"
        if name in limited:
            _check_field(cfg, name, limited[name], key)
        elif not OmegaConf.is_interpolation(cfg, name) and not OmegaConf.is_missing(cfg, name):
            child = cfg[name]
            if isinstance(child, DictConfig):
                check_ranges(child, f"{key}.")
