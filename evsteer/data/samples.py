"""The prepared samples: splits of aligned labels and metadata whose inputs are read lazily from the caches."""

from __future__ import annotations

import os
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import hdf5plugin  # noqa: F401  registers the Blosc filter that the caches are written with
import numpy as np

from evsteer.data.representations import Representation
from evsteer.data.representations.base import stacked_inputs
from evsteer.data.settings import PreparationError
from evsteer.data.split import LabelNormalizer

CHUNK_CACHE_BYTES = 128 << 20  # decoded chunks kept per process by the sample reader


class InputStore:
    """Reads the inputs of (recording, window) pairs: for each part of the representation (``parts``; one for most),
    the rows of its stored dataset that each window needs (``rows[recording][part]``, as the part's ``input_rows``
    gave them), scaled by the fitted part, channels stacked in part order.

    Files are opened lazily and whole chunks are decoded and kept (LRU, per process); the open files and chunks are
    dropped when pickled, so the store can travel to DataLoader worker processes.
    """

    def __init__(
        self,
        files: list[Path],
        representation: Representation,
        rows: list[tuple[np.ndarray, ...]],
        first_window: np.ndarray,
    ) -> None:
        self.files = [str(f) for f in files]
        self.representation = representation
        self.rows = rows
        self.first_window = first_window
        self._forget()

    def _forget(self) -> None:
        self._pid = os.getpid()
        self._open: dict[int, h5py.File] = {}
        self._chunks: OrderedDict = OrderedDict()
        self._chunk_bytes = 0

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        for name in ("_pid", "_open", "_chunks", "_chunk_bytes"):
            del state[name]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._forget()

    def _dataset(self, recording: int, name: str) -> h5py.Dataset:
        if self._pid != os.getpid():  # a forked worker: HDF5 handles must not be shared across processes
            self._forget()
        if recording not in self._open:
            self._open[recording] = h5py.File(self.files[recording], "r")
        return self._open[recording][name]

    def _chunk(self, recording: int, name: str, chunk: int) -> np.ndarray:
        key = (recording, name, chunk)
        block = self._chunks.get(key)
        if block is None:
            ds = self._dataset(recording, name)
            rows = ds.chunks[0]
            block = ds[chunk * rows : (chunk + 1) * rows]
            self._chunks[key] = block
            self._chunk_bytes += block.nbytes
            while self._chunk_bytes > CHUNK_CACHE_BYTES and len(self._chunks) > 1:
                _, old = self._chunks.popitem(last=False)
                self._chunk_bytes -= old.nbytes
        else:
            self._chunks.move_to_end(key)
        return block

    def _read(self, name: str, recording: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Rows of the stored dataset ``name`` of each recording, in the order asked."""
        ds = self._dataset(int(recording[0]) if len(recording) else 0, name)
        out = np.empty((len(rows),) + ds.shape[1:], ds.dtype)
        for r in np.unique(recording):
            at = np.flatnonzero(recording == r)
            chunk_rows = self._dataset(int(r), name).chunks[0]
            chunk_of = rows[at] // chunk_rows
            for c in np.unique(chunk_of):
                block = self._chunk(int(r), name, int(c))
                pick = at[chunk_of == c]
                out[pick] = block[rows[pick] - c * chunk_rows]
        return out

    def _stored(self, part: int, name: str, recording: np.ndarray, window: np.ndarray) -> np.ndarray:
        """(k, n, ...): the k stored rows of part ``part`` (dataset ``name``) that each (recording, window) reads."""
        k = self.rows[0][part].shape[1]
        rows = np.empty((len(window), k), np.intp)
        for r in np.unique(recording):
            at = recording == r
            rows[at] = self.rows[r][part][window[at]]
        stored = self._read(name, np.tile(recording, k), rows.T.ravel())
        return stored.reshape(k, len(window), *stored.shape[1:])

    def inputs(self, recording: np.ndarray, window: np.ndarray) -> np.ndarray:
        """float32 (n, C, H, W) in [0, 1] for each (recording, window)."""
        recording = np.asarray(recording, np.intp)
        window = np.asarray(window, np.intp)
        parts = self.representation.parts()
        stored = [self._stored(i, part.stored, recording, window) for i, part in enumerate(parts)]
        return stacked_inputs(parts, stored)


@dataclass(repr=False)
class SampleSet:
    """The samples of one split: aligned 1-D label/metadata arrays and lazily read inputs."""

    name: str
    labels_deg: np.ndarray
    labels_norm: np.ndarray
    speed_kmh: np.ndarray
    t_us: np.ndarray
    recording: np.ndarray
    sequence: np.ndarray
    window: np.ndarray
    store: InputStore = field(repr=False)
    mirror: float = 0.0  # probability that a sample is served mirrored (``mirror_drive``); training only

    def __len__(self) -> int:
        return len(self.labels_deg)

    def __repr__(self) -> str:
        return f"SampleSet({self.name!r}, {len(self)} samples, {len(np.unique(self.recording))} recording(s))"

    def check_labels(self, sources: list[str]) -> None:
        """Refuse (``PreparationError``) labels that would train or score to a silently wrong result: NaN or
        infinite ones (naming ``sources[r]``, what recording r was prepared into), or one constant label, which
        leaves nothing to learn and an undefined EVA. An empty split passes: whoever needs it refuses it."""
        bad = ~np.isfinite(self.labels_deg)
        if bad.any():
            files = ", ".join(sources[r] for r in np.unique(self.recording[bad]))
            raise PreparationError(
                f"{files}: {int(bad.sum())} of the {len(self)} {self.name} labels are NaN or infinite: delete the "
                f"file(s) to prepare them again from their recordings"
            )
        if len(self) and np.ptp(self.labels_deg) == 0:
            files = ", ".join(sources[r] for r in np.unique(self.recording))
            raise PreparationError(
                f"{files}: all {len(self)} {self.name} labels are {float(self.labels_deg[0]):g} deg, a constant "
                f"that no model can learn from or be scored on: add recordings with steering, or choose other "
                f"preparation.split or preparation.filters settings"
            )

    def _indices(self, indices: int | slice | np.ndarray | list[int]) -> np.ndarray:
        return np.atleast_1d(np.arange(len(self))[indices])

    def inputs(self, indices: int | slice | np.ndarray | list[int]) -> np.ndarray:
        """float32 (n, C, H, W) in [0, 1] of the samples at ``indices`` (int, slice, or array of ints)."""
        idx = self._indices(indices)
        return self.store.inputs(self.recording[idx], self.window[idx])

    def context(self, indices: int | slice | np.ndarray | list[int], length: int) -> np.ndarray:
        """float32 (n, length, C, H, W): the ``length`` consecutive windows of the same recording ending at each
        sample (filtered-out windows included); the first window with an input is repeated at a recording start."""
        if length < 1:
            raise ValueError(f"context length must be >= 1, got {length}")
        idx = self._indices(indices)
        rec = self.recording[idx]
        windows = self.window[idx][:, None] - np.arange(length - 1, -1, -1)[None, :]
        windows = np.maximum(windows, self.store.first_window[rec][:, None])
        flat = self.store.inputs(np.repeat(rec, length), windows.ravel())
        return flat.reshape(len(idx), length, *flat.shape[1:])


@dataclass
class PreparedData:
    """The prepared dataset: three splits, the label normalisation and every choice that made them."""

    splits: dict[str, SampleSet]
    normalizer: LabelNormalizer
    input_shape: tuple[int, int, int]
    info: dict

    def split(self, name: str) -> SampleSet:
        if name not in self.splits:
            raise KeyError(f"no split '{name}' (splits: {', '.join(self.splits)})")
        return self.splits[name]

    def check_labels(self) -> None:
        """Refuse the prepared data if any split has NaN, infinite or constant labels (``SampleSet.check_labels``),
        naming the recordings' cache files and, where known, the recordings."""
        caches = self.info["cache_files"]
        recordings = self.info.get("recordings", [None] * len(caches))
        sources = [c if r is None else f"{c} (from {r})" for c, r in zip(caches, recordings)]
        for samples in self.splits.values():
            samples.check_labels(sources)

    def denormalize(self, labels_norm: np.ndarray) -> np.ndarray:
        """Normalised labels or predictions back to degrees."""
        return self.normalizer.denormalize(labels_norm)

    @property
    def label_stats(self) -> dict:
        return self.normalizer.as_dict()
