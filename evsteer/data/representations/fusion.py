"""APS + DVS fusion: the channels of an event representation stacked with the latest grayscale frame of each window.

Both parts are written into one cache file per recording, on one window grid, so that they align by construction;
each part keeps its own datasets and fits its own scaling on the training windows.
"""

from __future__ import annotations

import dataclasses
from collections.abc import MutableMapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import h5py
import numpy as np

from evsteer.data.representations.base import Representation, stacked_inputs
from evsteer.data.representations.grayscale import Grayscale
from evsteer.data.settings import PreparationError

if TYPE_CHECKING:
    from evsteer.data.cache import WindowGrid
    from evsteer.data.ddd17 import Recording
    from evsteer.data.settings import RecordingSpec


@dataclass(frozen=True)
class Fusion(Representation):
    """The event part's channels first, then one channel: the frame ``Grayscale`` picks for the same window (the
    one whose exposure ended last strictly before the window's end, which is exclusive). One ``window_ms`` sets
    both parts' windows."""

    events: Representation | None = None
    frames: Grayscale | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if type(self.frames) is not Grayscale:
            raise PreparationError(
                f"modality.frames must be the grayscale representation (the latest frame), got {self.frames!r}"
            )
        if not isinstance(self.events, Representation) or self.events.parts() != (self.events,):
            raise PreparationError(f"modality.events must be a representation of one stored input, got {self.events!r}")
        if self.events.cache_kind == self.frames.cache_kind:
            raise PreparationError(
                f"modality.events={self.events.name} reads the APS frames, which the frame part holds already: "
                f"choose an event representation (modality@modality.events=events)"
            )
        for key, part in (("events", self.events), ("frames", self.frames)):
            if part.window_us != self.window_us:
                raise PreparationError(
                    f"modality.{key}.window_ms={part.window_ms} differs from modality.window_ms="
                    f"{self.window_ms}: both parts share one window (leave the parts' window_ms unset)"
                )

    @property
    def channels(self) -> int:  # type: ignore[override]
        return sum(part.channels for part in self.parts())

    @property
    def cache_kind(self) -> str:  # type: ignore[override]
        return f"fusion-{self.events.cache_kind}"

    def parts(self) -> tuple[Representation, ...]:
        return (self.events, self.frames)

    def write_cache(
        self, rec: Recording, f: h5py.File, grid: WindowGrid, spec: RecordingSpec, timing: MutableMapping[str, float]
    ) -> None:
        for part in self.parts():
            part.write_cache(rec, f, grid, spec, timing)

    def input_rows(self, f: h5py.File) -> np.ndarray:
        """Every part's rows side by side (events first): what the window reads, -1 where a part has none."""
        return np.hstack([part.input_rows(f) for part in self.parts()])

    def fitted(self, caches: list[Path], train_windows: list[np.ndarray]) -> Fusion:
        return dataclasses.replace(
            self, events=self.events.fitted(caches, train_windows), frames=self.frames.fitted(caches, train_windows)
        )

    def scale(self, stored: Sequence[np.ndarray]) -> np.ndarray:
        """The stacked input from one array of stored rows per part, (k, n, ...) as each part's ``input_rows``."""
        return stacked_inputs(self.parts(), stored)

    def fit_record(self) -> dict:
        return {**self.events.fit_record(), **self.frames.fit_record()}
