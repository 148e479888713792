"""Turn a dataset (manifest of raw recordings) into cached training samples for one modality and integration time.

Each recording is prepared once per preparation-relevant setting into ``<cache_dir>/<stem>-<key>.h5``: the window
grid, labels and the compact inputs of *every* window (uint16 event counts, or the resized APS frames once each
plus a per-window frame index). The protocol (split, filters, normalisation, input scaling) is cheap and is applied
on top of the cache each time ``prepare`` runs, as index selection, so context windows removed by the training
filters stay readable.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import time
from collections import OrderedDict, defaultdict
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path

import h5py
import numpy as np
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from evsteer.data.ddd17 import Recording, RecordingError
from evsteer.data.ddd17.caer import HEIGHT, WIDTH
from evsteer.data.events import EVENT_SCALINGS, event_histograms, scale_counts
from evsteer.data.frames import area_resize, crop, latest_distinct_pairs, sum_resize, to_uint16
from evsteer.data.labels import window_labels
from evsteer.data.manifest import ManifestEntry, read_manifest, select_subset
from evsteer.data.split import LabelNormalizer, SampleFilter, alternating_sequences, choose_validation, near_boundary

CACHE_VERSION = 1
HIST_BINS = 256  # per-window histogram of count values 0..254, last bin = 255 and above (for the percentile clip)
SOURCE_OF_MODALITY = {"events": "events", "grayscale": "frames", "diff": "frames"}
CHANNELS_OF_MODALITY = {"events": 2, "grayscale": 1, "diff": 1}
SPLITS = ("train", "val", "test")
CHUNK_CACHE_BYTES = 128 << 20  # decoded chunks kept per process by the sample reader
LOG_DIFF_EPS = 1e-3  # released code: (log(I_t + 1e-3) - log(I_t-1 + 1e-3)) / (log 255 - log 1e-3), I in 0..255


class PreparationError(ValueError):
    """A dataset or setting that cannot be turned into samples; the message names what is missing."""


# ---------------------------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class RecordingSpec:
    """Everything that decides the content of one recording's cache file (hashed into its key)."""

    source: str  # "events" or "frames"
    window_us: int
    crop: tuple[int, int, int, int] | None
    output_size: tuple[int, int]
    label_offset_us: int
    steering_signal: str
    speed_signal: str
    read_span_us: int
    chunk_windows: int
    compression: str | None
    compression_level: int | None

    def key(self, recording: Path) -> str:
        stat = recording.stat()
        material = {"version": CACHE_VERSION, "spec": asdict(self), "recording": recording.name,
                    "size": stat.st_size, "mtime_ns": stat.st_mtime_ns}
        return hashlib.sha256(json.dumps(material, sort_keys=True).encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Protocol:
    """The choices applied on top of the cache: split, filters, normalisation, input scaling."""

    modality: str
    train_us: int
    test_us: int
    guard_us: int
    val_fraction: float
    train_filter: SampleFilter
    eval_filter: SampleFilter
    trim_sigma: float
    event_percentile: float
    frame_full_scale: float
    diff_scaling: str
    seed: int
    event_scaling: str = "linear"
    mirror: float = 0.0  # probability that a training sample is served left-right mirrored


def _positive(value, what: str) -> float:
    if value is None or float(value) <= 0:
        raise PreparationError(f"{what} must be > 0, got {value}")
    return float(value)


def _guard_us(value) -> int:
    if value is None or float(value) < 0:
        raise PreparationError(f"preparation.split.guard_s must be >= 0 seconds, got {value}")
    return int(round(float(value) * 1e6))


def _probability(value, what: str) -> float:
    if value is None or not 0.0 <= float(value) <= 1.0:
        raise PreparationError(f"{what} must be a probability in [0, 1], got {value}")
    return float(value)


def _filter(node) -> SampleFilter:
    return SampleFilter(node.get("min_speed_kmh"), node.get("small_angle_deg"), float(node.get("small_angle_keep", 1.0)))


def settings_from_config(cfg: DictConfig) -> tuple[RecordingSpec, Protocol]:
    """Validate the ``modality`` and ``preparation`` groups and split them into cache and protocol settings."""
    mod, prep = cfg.modality, cfg.preparation
    if mod.name not in SOURCE_OF_MODALITY:
        raise PreparationError(f"unknown modality '{mod.name}' (choose from {', '.join(SOURCE_OF_MODALITY)})")
    if int(mod.channels) != CHANNELS_OF_MODALITY[mod.name]:
        raise PreparationError(f"modality {mod.name} has {CHANNELS_OF_MODALITY[mod.name]} channel(s), config says {mod.channels}")
    window_us = int(round(_positive(mod.window_ms, "modality.window_ms (the integration time)") * 1000))
    if window_us <= 0:
        raise PreparationError(f"modality.window_ms={mod.window_ms} is below one microsecond")
    if (prep.label_offset_us is None) == (prep.label_offset_windows is None):
        raise PreparationError("set exactly one of preparation.label_offset_us and preparation.label_offset_windows")
    offset = int(prep.label_offset_us) if prep.label_offset_us is not None else int(prep.label_offset_windows) * window_us
    box = None if prep.crop is None else tuple(int(prep.crop[k]) for k in ("top", "left", "height", "width"))
    size = tuple(int(v) for v in prep.output_size)
    crop(np.zeros((HEIGHT, WIDTH), np.uint8), box)  # raises if the crop does not fit the sensor
    in_h, in_w = (HEIGHT, WIDTH) if box is None else box[2:]
    if len(size) != 2 or not (0 < size[0] <= in_h and 0 < size[1] <= in_w):
        raise PreparationError(f"preparation.output_size {list(size)} must be 2 positive sizes within the {in_h} x {in_w} crop")
    if prep.diff_scaling not in ("linear", "log"):
        raise PreparationError(f"preparation.diff_scaling must be 'linear' or 'log', got '{prep.diff_scaling}'")
    if prep.event_scaling not in EVENT_SCALINGS:
        raise PreparationError(f"preparation.event_scaling must be one of {', '.join(EVENT_SCALINGS)}, got '{prep.event_scaling}'")
    spec = RecordingSpec(
        source=SOURCE_OF_MODALITY[mod.name],
        window_us=window_us,
        crop=box,
        output_size=size,
        label_offset_us=offset,
        steering_signal=str(prep.signals.steering),
        speed_signal=str(prep.signals.speed),
        read_span_us=int(_positive(prep.read_span_s, "preparation.read_span_s") * 1e6),
        chunk_windows=int(_positive(prep.chunk_windows, "preparation.chunk_windows")),
        compression=prep.compression,
        compression_level=prep.get("compression_level"),
    )
    protocol = Protocol(
        modality=str(mod.name),
        train_us=int(_positive(prep.split.train_s, "preparation.split.train_s") * 1e6),
        test_us=int(_positive(prep.split.test_s, "preparation.split.test_s") * 1e6),
        guard_us=_guard_us(prep.split.guard_s),
        val_fraction=float(prep.split.val_fraction),
        train_filter=_filter(prep.filters.train),
        eval_filter=_filter(prep.filters.eval),
        trim_sigma=_positive(prep.trim_sigma, "preparation.trim_sigma"),
        event_percentile=_positive(prep.event_percentile, "preparation.event_percentile"),
        frame_full_scale=_positive(prep.frame_full_scale, "preparation.frame_full_scale"),
        diff_scaling=str(prep.diff_scaling),
        seed=int(prep.seed),
        event_scaling=str(prep.event_scaling),
        mirror=_probability(prep.augment.mirror, "preparation.augment.mirror"),
    )
    return spec, protocol


# ---------------------------------------------------------------------------------------------- one recording
def _signal(rec: Recording, name: str, role: str) -> tuple[np.ndarray, np.ndarray]:
    if name not in rec.signal_names:
        raise RecordingError(f"{rec.path}: no {role} signal '{name}' (signals present: {', '.join(rec.signal_names) or 'none'})")
    t, v = rec.signal(name)
    if len(t) == 0:
        raise RecordingError(f"{rec.path}: the {role} signal '{name}' holds no samples")
    return t, v


def _spans(n_windows: int, spec: RecordingSpec):
    """Window ranges read at once: about ``read_span_us`` long, whole chunks, so writes fill chunks."""
    per_span = max(1, spec.read_span_us // spec.window_us)
    per_span = -(-per_span // spec.chunk_windows) * spec.chunk_windows
    for start in range(0, n_windows, per_span):
        yield start, min(start + per_span, n_windows)


def _create_dataset(f: h5py.File, name: str, shape: tuple, dtype, spec: RecordingSpec, chunk_rows: int, **kw) -> h5py.Dataset:
    rows = max(1, min(chunk_rows, shape[0])) if shape[0] else chunk_rows
    return f.create_dataset(name, shape, dtype=dtype, chunks=(rows,) + shape[1:],
                            compression=spec.compression, compression_opts=spec.compression_level,
                            shuffle=spec.compression is not None, **kw)


def _write_event_counts(rec: Recording, f: h5py.File, t_origin: int, n: int, spec: RecordingSpec, timing: dict) -> None:
    out_h, out_w = spec.output_size
    counts_ds = _create_dataset(f, "counts", (n, 2, out_h, out_w), np.uint16, spec, spec.chunk_windows)
    hist_ds = _create_dataset(f, "count_hist", (n, 2, HIST_BINS), np.uint32, spec, spec.chunk_windows)
    for start, stop in _spans(n, spec):
        t0 = time.perf_counter()
        events = rec.events(int(t_origin + start * spec.window_us), int(t_origin + stop * spec.window_us))
        timing["decode"] += time.perf_counter() - t0
        timing["events"] += len(events)
        for block in range(start, stop, spec.chunk_windows):  # one HDF5 chunk at a time: small, cache-resident
            end = min(block + spec.chunk_windows, stop)
            t1 = time.perf_counter()
            full = event_histograms(events, t_origin + np.arange(block, end + 1, dtype=np.int64) * spec.window_us)
            t2 = time.perf_counter()
            counts = to_uint16(sum_resize(crop(full, spec.crop), spec.output_size))
            values = np.minimum(counts, HIST_BINS - 1).reshape(end - block, 2, -1)
            value_hist = np.stack([[np.bincount(v, minlength=HIST_BINS) for v in w] for w in values])
            t3 = time.perf_counter()
            counts_ds[block:end] = counts
            hist_ds[block:end] = value_hist
            timing["histogram"] += t2 - t1
            timing["resize"] += t3 - t2
            timing["write"] += time.perf_counter() - t3


def _write_frames(rec: Recording, f: h5py.File, t_end: np.ndarray, spec: RecordingSpec, timing: dict) -> None:
    out_h, out_w = spec.output_size
    frames_ds = _create_dataset(f, "frames", (0, out_h, out_w), np.uint16, spec, spec.chunk_windows, maxshape=(None, out_h, out_w))
    times = []
    for start, stop in _spans(len(t_end), spec):
        t0 = time.perf_counter()
        frame_t, images = rec.frames(None if start == 0 else int(t_end[start - 1]), int(t_end[stop - 1]))
        t1 = time.perf_counter()
        resized = to_uint16(area_resize(crop(images, spec.crop), spec.output_size))
        t2 = time.perf_counter()
        frames_ds.resize(frames_ds.shape[0] + len(resized), axis=0)
        frames_ds[frames_ds.shape[0] - len(resized):] = resized
        t3 = time.perf_counter()
        times.append(frame_t)
        timing["decode"] += t1 - t0
        timing["resize"] += t2 - t1
        timing["write"] += t3 - t2
        timing["frames"] += len(frame_t)
    frame_t = np.concatenate(times)
    if len(frame_t) == 0:
        raise RecordingError(f"{rec.path}: no APS frames in the recording (needed by frame-based modalities)")
    f["frame_t_us"] = frame_t
    f["frame_index"] = latest_distinct_pairs(frame_t, t_end).astype(np.int32)


def prepare_recording(path: str | os.PathLike, spec: RecordingSpec, out_path: str | os.PathLike) -> dict:
    """Write the cache file of one recording, streamed span by span; returns the time spent per stage.

    The file is written under a temporary name and renamed when complete, so an interrupted run leaves no file
    that a later run would take as valid.
    """
    path, out_path = Path(path), Path(out_path)
    timing: dict[str, float] = defaultdict(float)
    tmp = out_path.with_name(f"{out_path.name}.tmp{os.getpid()}")
    start_time = time.perf_counter()
    try:
        with Recording(path) as rec:
            steering = _signal(rec, spec.steering_signal, "steering")
            speed = _signal(rec, spec.speed_signal, "speed")
            t_origin, t_last = rec.host_span_us
            n = (t_last - t_origin) // spec.window_us
            if n < 1:
                raise RecordingError(f"{path}: the recording spans {(t_last - t_origin) / 1e3:.1f} ms, shorter than one "
                                     f"{spec.window_us / 1e3:g} ms window")
            t_start = t_origin + np.arange(n, dtype=np.int64) * spec.window_us
            t_end = t_start + spec.window_us
            angle, kmh, valid = window_labels(t_end, steering, speed, spec.label_offset_us)
            if not valid.any():
                raise RecordingError(f"{path}: no window has a steering sample {spec.label_offset_us / 1e3:g} ms after "
                                     f"its end and a speed sample at its end (signals span "
                                     f"{(steering[0][-1] - steering[0][0]) / 1e6:.1f} s and "
                                     f"{(speed[0][-1] - speed[0][0]) / 1e6:.1f} s)")
            out_path.parent.mkdir(parents=True, exist_ok=True)
            with h5py.File(tmp, "w") as f:
                f.attrs["recording"] = str(path)
                f.attrs["spec"] = json.dumps(asdict(spec))
                f.attrs["t_origin_us"] = t_origin
                f["t_start_us"] = t_start
                f["t_end_us"] = t_end
                f["steering_deg"] = angle.astype(np.float32)
                f["speed_kmh"] = kmh.astype(np.float32)
                f["label_valid"] = valid
                if spec.source == "events":
                    _write_event_counts(rec, f, t_origin, n, spec, timing)
                else:
                    _write_frames(rec, f, t_end, spec, timing)
        os.replace(tmp, out_path)
    finally:
        tmp.unlink(missing_ok=True)
    timing["total"] = time.perf_counter() - start_time
    timing["recording_s"] = n * spec.window_us / 1e6
    return dict(timing)


def _prepare_job(args: tuple) -> dict:
    return prepare_recording(*args)


def ensure_caches(files: list[Path], spec: RecordingSpec, cache_dir: Path, n_jobs: int = 1) -> tuple[list[Path], dict]:
    """Cache file of each recording, preparing the missing ones (``n_jobs`` processes, with a progress bar).

    Returns the cache paths and the summed stage timings of what was prepared in this call.
    """
    missing = [str(p) for p in files if not p.is_file()]
    if missing:
        raise PreparationError(f"recording(s) listed in the manifest do not exist: {', '.join(missing)}")
    caches = [Path(cache_dir) / f"{p.stem}-{spec.key(p)}.h5" for p in files]
    todo = [(p, spec, c) for p, c in zip(files, caches) if not c.is_file()]
    totals: dict[str, float] = defaultdict(float)
    n_jobs = _n_jobs(n_jobs)
    if todo:
        bar = tqdm(total=len(todo), desc=f"prepare {spec.source} @ {spec.window_us / 1e3:g} ms", unit="rec")
        if n_jobs == 1 or len(todo) == 1:
            results = []
            for job in todo:
                results.append(_prepare_job(job))
                bar.update()
        else:
            ctx = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(min(n_jobs, len(todo)), mp_context=ctx) as pool:
                futures = [pool.submit(_prepare_job, job) for job in todo]
                results = []
                for future in as_completed(futures):
                    results.append(future.result())
                    bar.update()
        bar.close()
        for timing in results:
            for k, v in timing.items():
                totals[k] += v
    return caches, dict(totals)


# ---------------------------------------------------------------------------------------------- reading samples
class InputStore:
    """Reads the cached inputs of (recording, window) pairs and scales them to [0, 1].

    Files are opened lazily and whole chunks are decoded and kept (LRU, per process); the open files and chunks are
    dropped when pickled, so the store can travel to DataLoader worker processes.
    """

    def __init__(self, files: list[Path], modality: str, frame_index: list[np.ndarray] | None,
                 first_window: np.ndarray, event_clip: np.ndarray | None, frame_full_scale: float, diff_scaling: str,
                 event_scaling: str = "linear"):
        self.files = [str(f) for f in files]
        self.modality = modality
        self.frame_index = frame_index
        self.first_window = first_window
        self.event_clip = event_clip
        self.frame_full_scale = float(frame_full_scale)
        self.diff_scaling, self.event_scaling = diff_scaling, event_scaling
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

    def _dataset(self, recording: int) -> h5py.Dataset:
        if self._pid != os.getpid():  # a forked worker: HDF5 handles must not be shared across processes
            self._forget()
        if recording not in self._open:
            self._open[recording] = h5py.File(self.files[recording], "r")
        return self._open[recording]["counts" if self.modality == "events" else "frames"]

    def _chunk(self, recording: int, chunk: int) -> np.ndarray:
        key = (recording, chunk)
        block = self._chunks.get(key)
        if block is None:
            ds = self._dataset(recording)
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

    def _rows(self, recording: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Stored rows (windows, or frames) of each recording, in the order asked."""
        ds = self._dataset(int(recording[0]) if len(recording) else 0)
        out = np.empty((len(rows),) + ds.shape[1:], ds.dtype)
        for r in np.unique(recording):
            at = np.flatnonzero(recording == r)
            chunk_rows = self._dataset(int(r)).chunks[0]
            chunk_of = rows[at] // chunk_rows
            for c in np.unique(chunk_of):
                block = self._chunk(int(r), int(c))
                pick = at[chunk_of == c]
                out[pick] = block[rows[pick] - c * chunk_rows]
        return out

    def inputs(self, recording: np.ndarray, window: np.ndarray) -> np.ndarray:
        """float32 (n, C, H, W) in [0, 1] for each (recording, window)."""
        recording = np.asarray(recording, np.intp)
        window = np.asarray(window, np.intp)
        if self.modality == "events":
            return scale_counts(self._rows(recording, window), self.event_clip, self.event_scaling)
        pairs = np.stack([self.frame_index[r][w] for r, w in zip(recording, window)]) if len(window) else np.zeros((0, 2), np.intp)
        if self.modality == "grayscale":
            return (self._rows(recording, pairs[:, 0]).astype(np.float32) / self.frame_full_scale)[:, None]
        both = self._rows(np.concatenate([recording, recording]), np.concatenate([pairs[:, 0], pairs[:, 1]]))
        latest, previous = np.split(both.astype(np.float32) / self.frame_full_scale, 2)
        if self.diff_scaling == "log":
            # on the 8-bit scale the public tools use (value // 256 for 16-bit frames)
            to8 = 255.0
            latest, previous = np.log(latest * to8 + LOG_DIFF_EPS), np.log(previous * to8 + LOG_DIFF_EPS)
            diff = (latest - previous) / (np.log(255.0) - np.log(LOG_DIFF_EPS))
        else:
            diff = latest - previous
        return (0.5 + 0.5 * np.clip(diff, -1.0, 1.0)).astype(np.float32)[:, None]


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

    def _indices(self, indices) -> np.ndarray:
        return np.atleast_1d(np.arange(len(self))[indices])

    def inputs(self, indices) -> np.ndarray:
        """float32 (n, C, H, W) in [0, 1] of the samples at ``indices`` (int, slice, or array of ints)."""
        idx = self._indices(indices)
        return self.store.inputs(self.recording[idx], self.window[idx])

    def context(self, indices, length: int) -> np.ndarray:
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

    def denormalize(self, labels_norm: np.ndarray) -> np.ndarray:
        """Normalised labels or predictions back to degrees."""
        return self.normalizer.denormalize(labels_norm)

    @property
    def label_stats(self) -> dict:
        return self.normalizer.as_dict()


# ---------------------------------------------------------------------------------------------- assembly
def _percentile_from_hist(hist: np.ndarray, q: float, overflow_values) -> float:
    """``np.percentile(values, q)`` (linear) of the non-zero values counted in ``hist`` (bin v = value v, last bin
    = that value and above; ``overflow_values()`` returns those exactly when the percentile falls among them)."""
    cumulative = np.cumsum(hist[1:].astype(np.int64))  # cumulative[i]: number of values <= i + 1
    n = int(cumulative[-1])
    if n == 0:
        return 1.0
    below_overflow = int(cumulative[-2])
    position = q / 100.0 * (n - 1)
    low, high = int(np.floor(position)), int(np.ceil(position))
    overflow = np.sort(overflow_values()) if high >= below_overflow else None

    def value_at(rank: int) -> float:
        if rank < below_overflow:
            return float(np.searchsorted(cumulative, rank, side="right") + 1)
        return float(overflow[rank - below_overflow])

    return value_at(low) + (position - low) * (value_at(high) - value_at(low))


def _event_clip(caches: list[Path], windows: list[np.ndarray], q: float) -> np.ndarray:
    """Per-polarity ``q``-th percentile of the non-zero counts of the given windows of each cache file."""
    hist = np.zeros((2, HIST_BINS), np.int64)
    for path, w in zip(caches, windows):
        if len(w):
            with h5py.File(path, "r") as f:
                hist += f["count_hist"][:][w].sum(axis=0, dtype=np.int64)

    def overflow_values(polarity: int):
        def read():
            parts = []
            for path, w in zip(caches, windows):
                with h5py.File(path, "r") as f:
                    for s in range(0, len(w), 256):
                        c = f["counts"][w[s : s + 256]][:, polarity]
                        parts.append(c[c >= HIST_BINS - 1])
            return np.concatenate(parts) if parts else np.zeros(0)
        return read

    return np.array([max(1.0, _percentile_from_hist(hist[p], q, overflow_values(p))) for p in range(2)])


def _n_jobs(value) -> int:
    return (os.cpu_count() or 1) if int(value) in (-1, 0) else int(value)


def _dataset_entries(cfg: DictConfig) -> tuple[str, list[ManifestEntry]]:
    """(manifest path, entries) of the configured dataset; a synthetic one is generated on first use."""
    ds = cfg.dataset
    if ds.kind == "synthetic":
        from evsteer.data import synthetic

        manifest = synthetic.ensure_dataset(ds.root, preset=ds.preset, n_jobs=_n_jobs(ds.n_jobs))
    elif ds.kind == "manifest":
        manifest = ds.manifest
    else:
        raise PreparationError(f"unknown dataset.kind '{ds.kind}' (expected 'synthetic' or 'manifest')")
    return str(manifest), read_manifest(manifest)


def prepare(cfg: DictConfig) -> PreparedData:
    """Prepared samples of ``cfg.dataset`` / ``cfg.subset`` for ``cfg.modality`` under ``cfg.preparation``,
    preparing (in parallel) only the recordings whose cache is missing."""
    spec, protocol = settings_from_config(cfg)
    manifest, entries = _dataset_entries(cfg)
    chosen = select_subset(entries, cfg.subset.name, source=manifest)
    files = [Path(e.file) for e in chosen]
    cache_dir = Path(cfg.preparation.cache_dir)
    caches, timing = ensure_caches(files, spec, cache_dir, int(cfg.preparation.n_jobs))
    data = assemble(caches, spec, protocol)
    data.info.update({
        "dataset": str(cfg.dataset.name), "manifest": manifest, "subset": str(cfg.subset.name),
        "recordings": [str(f) for f in files], "subsets": [e.subset for e in chosen],
        "cache_dir": str(cache_dir), "prepared_now": len(timing) > 0, "prepare_timing_s": timing,
        "config": {"modality": OmegaConf.to_container(cfg.modality, resolve=True),
                   "preparation": OmegaConf.to_container(cfg.preparation, resolve=True)},
    })
    return data


def assemble(caches: list[Path], spec: RecordingSpec, protocol: Protocol) -> PreparedData:
    """Apply the protocol to prepared recordings: sequences, validation, filters, normalisation, input scaling."""
    columns = defaultdict(list)
    frame_index, first_window = [], []
    sequence_base = 0
    for r, path in enumerate(caches):
        with h5py.File(path, "r") as f:
            t_start, t_end = f["t_start_us"][:], f["t_end_us"][:]
            usable = f["label_valid"][:]
            if spec.source == "frames":
                pairs = f["frame_index"][:].astype(np.intp)
                has_input = pairs[:, 0 if protocol.modality == "grayscale" else 1] >= 0
                frame_index.append(pairs)
            else:
                has_input = np.ones(len(t_end), bool)
            if not has_input.any():
                raise PreparationError(f"{f.attrs['recording']}: no window has the {protocol.modality} input")
            first_window.append(int(np.argmax(has_input)))
            usable &= has_input
            t_origin = int(f.attrs["t_origin_us"])
            local_seq, is_train = alternating_sequences(t_start, t_origin, protocol.train_us, protocol.test_us)
            usable &= ~near_boundary(t_start, t_end, t_origin, protocol.train_us, protocol.test_us, protocol.guard_us)
            columns["labels_deg"].append(f["steering_deg"][:])
            columns["speed_kmh"].append(f["speed_kmh"][:])
        columns["t_us"].append(t_end)
        columns["recording"].append(np.full(len(t_end), r, np.int32))
        columns["sequence"].append(local_seq + sequence_base)
        columns["window"].append(np.arange(len(t_end), dtype=np.int64))
        columns["is_train"].append(is_train)
        columns["usable"].append(usable)
        sequence_base += 2 * (int(local_seq.max()) // 2 + 1)  # ids stay unique across recordings, even = train
    c = {k: np.concatenate(v) for k, v in columns.items()}
    rng = np.random.default_rng(protocol.seed)
    train_sequences = np.unique(c["sequence"][c["is_train"] & c["usable"]])
    val_sequences = choose_validation(train_sequences, protocol.val_fraction, rng)
    in_val = np.isin(c["sequence"], val_sequences)
    masks = {
        "train": c["is_train"] & ~in_val & c["usable"],
        "val": in_val & c["usable"],
        "test": ~c["is_train"] & c["usable"],
    }
    selected = {}
    for name in SPLITS:
        idx = np.flatnonzero(masks[name])
        rule = protocol.train_filter if name == "train" else protocol.eval_filter
        selected[name] = idx[rule.keep(c["labels_deg"][idx], c["speed_kmh"][idx], rng)]
    if len(selected["train"]) == 0:
        raise PreparationError(f"no training samples left after the split and filters ({len(caches)} recording(s))")
    train_deg = c["labels_deg"][selected["train"]].astype(np.float64)
    if protocol.mirror > 0:  # mirrored samples carry the negated angles: fit on the distribution actually served
        train_deg = np.concatenate([train_deg, -train_deg])
    normalizer = LabelNormalizer.fit(train_deg, protocol.trim_sigma)

    event_clip = None
    if protocol.modality == "events":
        train = selected["train"]
        per_recording = [c["window"][train[c["recording"][train] == r]] for r in range(len(caches))]
        event_clip = _event_clip(caches, per_recording, protocol.event_percentile)
    store = InputStore(caches, protocol.modality, frame_index or None, np.array(first_window, np.intp), event_clip,
                       protocol.frame_full_scale, protocol.diff_scaling, protocol.event_scaling)
    splits = {}
    for name, idx in selected.items():
        labels = c["labels_deg"][idx].astype(np.float32)
        splits[name] = SampleSet(
            name=name, labels_deg=labels, labels_norm=normalizer.normalize(labels),
            speed_kmh=c["speed_kmh"][idx].astype(np.float32), t_us=c["t_us"][idx].astype(np.int64),
            recording=c["recording"][idx], sequence=c["sequence"][idx], window=c["window"][idx], store=store,
            mirror=protocol.mirror if name == "train" else 0.0,
        )
    channels = CHANNELS_OF_MODALITY[protocol.modality]
    info = {
        "modality": protocol.modality,
        "window_us": spec.window_us,
        "spec": asdict(spec),
        "protocol": asdict(protocol),
        "cache_files": [str(p) for p in caches],
        "cache_keys": [p.stem.rsplit("-", 1)[-1] for p in caches],
        "cache_version": CACHE_VERSION,
        "label_stats": normalizer.as_dict(),
        "event_clip": None if event_clip is None else event_clip.tolist(),
        "n_samples": {k: int(len(v)) for k, v in selected.items()},
        "n_sequences": {k: int(len(np.unique(c["sequence"][v]))) for k, v in selected.items()},
        "val_sequences": val_sequences.tolist(),
    }
    return PreparedData(splits, normalizer, (channels, *spec.output_size), info)
