"""Check the ``preparation`` config node against its schema, and split it into what decides a cache file and what
is applied on it."""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import h5py
import hdf5plugin
import numpy as np
from omegaconf import OmegaConf

from evsteer.common import SENSOR_HEIGHT, SENSOR_WIDTH, stable_hash
from evsteer.data.frames import crop
from evsteer.data.split import SampleFilter
from evsteer.errors import UserError
from evsteer.schema import PreparationSchema, check_ranges

if TYPE_CHECKING:
    from evsteer.data.cache import WindowGrid
    from evsteer.data.representations import Representation

CACHE_VERSION = 2  # 2: caches are sealed (cache.INTEGRITY_ATTR); unsealed ones of version 1 keep their own keys


class PreparationError(UserError, ValueError):
    """A dataset or setting that cannot be turned into samples; the message names what is missing."""


def positive(value: object, what: str) -> float:
    """``value`` as a float, or a PreparationError naming ``what`` unless it is > 0."""
    if value is None or float(value) <= 0:
        raise PreparationError(f"{what} must be > 0, got {value}")
    return float(value)


def one_of(value: object, choices: tuple[str, ...], what: str) -> str:
    """``value``, or a PreparationError naming ``what`` and the choices unless it is one of them."""
    if value not in choices:
        raise PreparationError(f"{what} must be one of {', '.join(choices)}, got '{value}'")
    return str(value)


def checked(prep: Mapping) -> Mapping:
    """``prep`` checked against the preparation schema (``evsteer.schema``: the types and ranges of its keys, written
    there once), for callers that pass a plain mapping rather than a composed config."""
    check_ranges(OmegaConf.merge(OmegaConf.structured(PreparationSchema), prep), "preparation.")
    return prep


@dataclass(frozen=True)
class RecordingSpec:
    """Everything that decides the content of one recording's cache file (hashed into its key)."""

    source: str  # the representation's cache kind: "events" or "frames"
    window_us: int  # 0 for windows of ``window_events`` events
    crop: tuple[int, int, int, int] | None
    output_size: tuple[int, int]
    label_offset_us: int
    steering_signal: str
    speed_signal: str
    read_span_us: int
    chunk_windows: int
    compression: str | None
    compression_level: int | None
    window_events: int | None = None  # windows of this many events instead of window_us (None: of window_us)

    def key(self, recording: Path, rotate180: bool = False) -> str:
        """Changes with any setting, the code's cache version, the recording's name, size and mtime, and whether it
        is read rotated; ``rotate180`` and ``window_events`` are left out of the hash when not set, so that the keys
        of the caches made before them stay as they were."""
        stat = recording.stat()
        spec = asdict(self)
        if self.window_events is None:
            del spec["window_events"]
        material = {
            "version": CACHE_VERSION,
            "spec": spec,
            "recording": recording.name,
            "size": stat.st_size,
            "mtime_ns": stat.st_mtime_ns,
        }
        if rotate180:
            material["rotate180"] = True
        return stable_hash(material)

    @property
    def window_name(self) -> str:
        """The windows in words: ``50 ms`` or ``20000 events``."""
        return f"{self.window_us / 1e3:g} ms" if self.window_events is None else f"{self.window_events} events"

    def spans(self, grid: WindowGrid) -> Iterator[tuple[int, int]]:
        """Window ranges of ``grid`` read at once, whole chunks so that writes fill chunks: as many windows as last
        ``read_span_us`` on average over the grid, so that a span of N-event windows holds a bounded number of
        events however the activity varies (for windows of one length: spans ``read_span_us`` long)."""
        duration = int(grid.t_end[-1] - grid.t_start[0])
        per_span = max(1, self.read_span_us * grid.n // duration) if duration > 0 else grid.n
        per_span = -(-per_span // self.chunk_windows) * self.chunk_windows
        for start in range(0, grid.n, per_span):
            yield start, min(start + per_span, grid.n)

    def create_dataset(self, f: h5py.File, name: str, shape: tuple, dtype: object, **kw: object) -> h5py.Dataset:
        """A dataset chunked by ``chunk_windows`` rows and compressed as configured, byte-shuffled."""
        rows = max(1, min(self.chunk_windows, shape[0])) if shape[0] else self.chunk_windows
        return f.create_dataset(name, shape, dtype=dtype, chunks=(rows,) + shape[1:], **self._filters(), **kw)

    def _filters(self) -> dict:
        if self.compression == "blosc_lz4":  # hdf5plugin's Blosc: ~4x lzf's write speed at its size (benchmarks/)
            level = 5 if self.compression_level is None else self.compression_level
            return dict(hdf5plugin.Blosc(cname="lz4", clevel=level, shuffle=hdf5plugin.Blosc.SHUFFLE))
        if self.compression == "none":
            return {}
        return dict(compression=self.compression, compression_opts=self.compression_level, shuffle=True)


@dataclass(frozen=True)
class Protocol:
    """The choices applied on top of the caches: split, filters, label normalisation, augmentation."""

    train_us: int
    test_us: int
    guard_us: int
    val_fraction: float
    train_filter: SampleFilter
    eval_filter: SampleFilter
    trim_sigma: float
    seed: int
    mirror: float = 0.0  # probability that a training sample is served left-right mirrored
    split_mode: str = "alternating"  # alternating train_us / test_us sequences, or "fraction" of each recording
    train_fraction: float = 0.7  # mode "fraction": the first share of each recording's usable span trains


def _filter(node: Mapping) -> SampleFilter:
    return SampleFilter(
        node.get("min_speed_kmh"), node.get("small_angle_deg"), float(node.get("small_angle_keep", 1.0))
    )


def recording_spec(prep: Mapping, representation: Representation) -> RecordingSpec:
    """The cache settings of the ``preparation`` node for a representation: its cache kind and its windows (of
    ``window_ms``, or of ``window_events`` events)."""
    prep = checked(prep)
    window_events = representation.window_events
    window_us = representation.window_us if window_events is None else 0
    if window_events is not None and prep["label_offset_windows"] is not None:
        raise PreparationError(
            f"preparation.label_offset_windows has no fixed length in windows of {window_events} events "
            f"(modality.window_events): set preparation.label_offset_windows=null and preparation.label_offset_us"
        )
    if (prep["label_offset_us"] is None) == (prep["label_offset_windows"] is None):
        raise PreparationError("set exactly one of preparation.label_offset_us and preparation.label_offset_windows")
    offset = prep["label_offset_us"]
    offset = int(offset) if offset is not None else int(prep["label_offset_windows"]) * window_us
    box = None if prep["crop"] is None else tuple(int(prep["crop"][k]) for k in ("top", "left", "height", "width"))
    size = tuple(int(v) for v in prep["output_size"])
    try:
        crop(np.zeros((SENSOR_HEIGHT, SENSOR_WIDTH), np.uint8), box)
    except ValueError as exc:
        raise PreparationError(f"preparation.crop: {exc}") from None
    in_h, in_w = (SENSOR_HEIGHT, SENSOR_WIDTH) if box is None else box[2:]
    if len(size) != 2 or not (0 < size[0] <= in_h and 0 < size[1] <= in_w):
        raise PreparationError(
            f"preparation.output_size {list(size)} must be 2 positive sizes within the {in_h} x {in_w} crop"
        )
    return RecordingSpec(
        source=representation.cache_kind,
        window_us=window_us,
        crop=box,
        output_size=size,
        label_offset_us=offset,
        steering_signal=str(prep["signals"]["steering"]),
        speed_signal=str(prep["signals"]["speed"]),
        read_span_us=int(float(prep["read_span_s"]) * 1e6),
        chunk_windows=int(prep["chunk_windows"]),
        compression=str(prep["compression"]),
        compression_level=prep.get("compression_level"),
        window_events=window_events,
    )


def protocol(prep: Mapping) -> Protocol:
    """The split, filter, normalisation and augmentation choices of the ``preparation`` node."""
    split = checked(prep)["split"]
    return Protocol(
        train_us=int(float(split["train_s"]) * 1e6),
        test_us=int(float(split["test_s"]) * 1e6),
        guard_us=int(round(float(split["guard_s"]) * 1e6)),
        val_fraction=float(split["val_fraction"]),
        train_filter=_filter(prep["filters"]["train"]),
        eval_filter=_filter(prep["filters"]["eval"]),
        trim_sigma=float(prep["trim_sigma"]),
        seed=int(prep["seed"]),
        mirror=float(prep["augment"]["mirror"]),
        split_mode=str(split["mode"]),
        train_fraction=float(split["train_fraction"]),
    )
