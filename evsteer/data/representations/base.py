"""What every input representation provides to preparation: its cache, its inputs per window, its scaling."""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from collections.abc import MutableMapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar

import h5py
import numpy as np

from evsteer.data.settings import PreparationError, positive

if TYPE_CHECKING:
    from evsteer.data.cache import WindowGrid
    from evsteer.data.ddd17 import Recording
    from evsteer.data.settings import RecordingSpec


@dataclass(frozen=True)
class Representation(ABC):
    """An input representation, chosen by ``_target_`` in ``conf/modality/``.

    It owns what it writes into a recording's cache file, which cached rows make the input of each window (so
    which windows have an input at all), its channel count and its scaling to [0, 1]. Representations with the
    same ``cache_kind`` share one cache file per recording (grayscale and its difference read the same frames).
    Preparation knows nothing else about them, so a new representation is one module and one config file.

    The windows are consecutive runs of ``window_ms`` or, where ``window_events`` is set, of that many polarity
    events (``cache.WindowGrid``): a representation reads its windows from the grid it is given, so any of them
    works on either.
    """

    name: str
    window_ms: float
    window_events: int | None = field(default=None, kw_only=True)  # None: windows of window_ms

    channels: ClassVar[int]
    cache_kind: ClassVar[str]  # what the cache file holds; enters its key
    stored: ClassVar[str]  # the cache dataset whose rows ``scale`` turns into inputs

    def __post_init__(self) -> None:
        window_us = int(round(positive(self.window_ms, "modality.window_ms (the integration time)") * 1000))
        if window_us <= 0:
            raise PreparationError(f"modality.window_ms={self.window_ms} is below one microsecond")
        n = self.window_events
        if n is not None and (isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1):
            raise PreparationError(f"modality.window_events must be a whole number of events >= 1, got {n!r}")

    @property
    def window_us(self) -> int:
        return int(round(float(self.window_ms) * 1000))

    @abstractmethod
    def write_cache(
        self, rec: Recording, f: h5py.File, grid: WindowGrid, spec: RecordingSpec, timing: MutableMapping[str, float]
    ) -> None:
        """Write this representation's datasets for every window of ``grid`` into the open cache file ``f``,
        streamed ``spec.read_span_us`` at a time; add the seconds spent per stage to ``timing``."""

    def input_rows(self, f: h5py.File) -> np.ndarray:
        """intp (n_windows, k): the rows of ``stored`` that make each window's input; -1 where one is missing.
        By default one row per window, window k's own (the event representations)."""
        return np.arange(len(f["t_end_us"]), dtype=np.intp)[:, None]

    def fitted(self, caches: list[Path], train_windows: list[np.ndarray]) -> Representation:
        """This representation with its scaling fitted on the training windows of each cache (default: none)."""
        return self

    @abstractmethod
    def scale(self, stored: np.ndarray) -> np.ndarray:
        """float32 (n, channels, H, W) in [0, 1] from the stored rows, shape (k, n, ...) as ``input_rows`` lists."""

    def fit_record(self) -> dict:
        """What ``fitted`` learned, for the record of the prepared data."""
        return {}

    def parts(self) -> tuple[Representation, ...]:
        """The representations of one ``stored`` dataset each whose scaled channels, stacked in this order, make
        this one's input: itself, unless it is a composite of several (``Fusion``). Preparation reads each part's
        ``stored`` rows (as its ``input_rows`` lists them) and scales them with the part's ``scale``."""
        return (self,)


def stacked_inputs(parts: Sequence[Representation], stored: Sequence[np.ndarray]) -> np.ndarray:
    """float32 (n, channels, H, W): each part's ``scale`` of its own stored rows, channels stacked in part order."""
    inputs = [part.scale(rows) for part, rows in zip(parts, stored, strict=True)]
    return inputs[0] if len(inputs) == 1 else np.concatenate(inputs, axis=1)


def representation_node(representation: Representation) -> dict:
    """The ``_target_`` node that builds ``representation`` again, its fitted scaling and its parts (``Fusion``)
    included: what a run records, so that ``evsteer-predict`` scales a recording's inputs as the run did."""
    node = {"_target_": f"{type(representation).__module__}.{type(representation).__qualname__}"}
    for field_ in dataclasses.fields(representation):
        value = getattr(representation, field_.name)
        node[field_.name] = representation_node(value) if isinstance(value, Representation) else value
    return node
