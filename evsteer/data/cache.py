"""Write and find the per-recording cache files: window grid, labels and the representation's inputs.

Each recording is prepared once per cache-relevant setting into ``<cache_dir>/<stem>-<key>.h5``: the window grid,
the labels and whatever the representation stores for *every* window. The protocol (split, filters,
normalisation, input scaling) is applied on top of the caches each time, as index selection, so context windows
removed by the training filters stay readable.

Each file is sealed last with a SHA-256 of its layout and index arrays (``INTEGRITY_ATTR``): a file that does not
open, lacks the seal or fails it is named in a warning, moved aside (never deleted) and prepared again.

Parallel jobs that need the same cache prepare it once (``common.make_once``: a lock per cache file, in
``<cache_dir>/.locks/``); the others wait for it and read it.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from collections import defaultdict
from collections.abc import Iterable, MutableMapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import h5py
import numpy as np

from evsteer.common import atomic_path, make_once, parallel_map, remove_stale_temporaries
from evsteer.data.ddd17 import Recording, RecordingError
from evsteer.data.labels import window_labels
from evsteer.data.representations import Representation
from evsteer.data.settings import PreparationError, RecordingSpec

INTEGRITY_ATTR = "index_sha256"  # written last: marks the file complete and checks its index arrays
BLANK_INPUT = {"events": "no polarity events in any window", "frames": "every APS frame is black"}
DAMAGE = (OSError, KeyError, ValueError, RuntimeError)  # what h5py raises on a damaged file, by the damage

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class WindowGrid:
    """Consecutive windows on the host clock (µs), window k = [edge(k), edge(k + 1)), of one length (``regular``)
    or of one number of events (``window_grid``); ``edges`` int64 (n + 1,), increasing."""

    edges: np.ndarray

    @classmethod
    def regular(cls, t_origin: int, window_us: int, n: int) -> WindowGrid:
        """``n`` windows of ``window_us`` from ``t_origin``."""
        return cls(int(t_origin) + int(window_us) * np.arange(n + 1, dtype=np.int64))

    @property
    def n(self) -> int:
        return len(self.edges) - 1

    def edge(self, k: int | np.ndarray) -> np.int64 | np.ndarray:
        return self.edges[k]

    @property
    def t_start(self) -> np.ndarray:
        return self.edges[:-1]

    @property
    def t_end(self) -> np.ndarray:
        return self.edges[1:]


def every_nth(batches: Iterable[np.ndarray], n: int) -> tuple[np.ndarray, int]:
    """int64: elements 0, n, 2n, ... of the concatenated ``batches`` (one read at a time), and their total count."""
    picked, seen = [], 0
    for batch in batches:
        picked.append(np.array(batch[-seen % n :: n], np.int64))  # a copy: the batch is let go
        seen += len(batch)
    return (np.concatenate(picked) if picked else np.zeros(0, np.int64)), seen


def window_grid(rec: Recording, spec: RecordingSpec, timing: MutableMapping[str, float]) -> WindowGrid:
    """The windows of a recording's host span under ``spec``: of ``window_us`` from its first packet, or of N =
    ``window_events`` polarity events from its first event: window k holds events [k N, (k + 1) N) and ends at
    the stamp of event (k + 1) N, the first one after it (events that share the stamp of an edge fall in the later
    window, and where more than N share one stamp, the windows that would be empty are left out: a window then
    holds more than N). Their stamps are read ``read_span_us`` at a time, a second decoding pass over the events."""
    t_origin, t_last = rec.host_span_us
    if spec.window_events is None:
        grid = WindowGrid.regular(t_origin, spec.window_us, (t_last - t_origin) // spec.window_us)
        if grid.n < 1:
            raise RecordingError(
                f"{rec.path}: the recording spans {(t_last - t_origin) / 1e3:.1f} ms, shorter than one "
                f"{spec.window_name} window"
            )
        return grid
    start = time.perf_counter()
    spans = range(t_origin, t_last, spec.read_span_us)
    edges, total = every_nth(
        (rec.events(a, min(a + spec.read_span_us, t_last))["t"] for a in spans), spec.window_events
    )
    timing["window_edges"] += time.perf_counter() - start
    edges = np.unique(edges)  # more than N events on one stamp: its window takes them all, none is empty
    if len(edges) < 2:
        raise RecordingError(
            f"{rec.path}: {total} polarity events in the recording, too few for one window of {spec.window_name} "
            f"(it takes {spec.window_events + 1}: the window's and the one that ends it)"
        )
    return WindowGrid(edges)


def _signal(rec: Recording, name: str, role: str) -> tuple[np.ndarray, np.ndarray]:
    if name not in rec.signal_names:
        present = ", ".join(rec.signal_names) or "none"
        raise RecordingError(f"{rec.path}: no {role} signal '{name}' (signals present: {present})")
    t, v = rec.signal(name)
    if len(t) == 0:
        raise RecordingError(f"{rec.path}: the {role} signal '{name}' holds no samples")
    return t, v


def prepare_recording(
    path: str | os.PathLike,
    spec: RecordingSpec,
    representation: Representation,
    out_path: str | os.PathLike,
    rotate180: bool = False,
) -> dict[str, float]:
    """Write the cache file of one recording (read rotated by 180 degrees if ``rotate180``), streamed span by span;
    returns the time spent per stage.

    The file is written under a temporary name, sealed (``INTEGRITY_ATTR``) and renamed when complete, so an
    interrupted run leaves no file that a later run would take as valid. A recording whose inputs are all zero is
    refused (``RecordingError``), as it would train to a run that looks finished on nothing.

    Windows whose label comes from a NaN or infinite steering or speed sample are left out of the samples
    (``label_valid`` False), with a warning that counts them, as windows outside the signals are: a non-finite
    sample is a missing measurement, and refusing the whole recording for it would throw away every good window
    around it, while keeping it would make the loss and the metrics NaN. The count is kept in the file's
    ``nonfinite_label_windows`` attribute.
    """
    path, out_path = Path(path), Path(out_path)
    timing: dict[str, float] = defaultdict(float)
    start_time = time.perf_counter()
    with Recording(path, rotate180=rotate180) as rec:
        steering = _signal(rec, spec.steering_signal, "steering")
        speed = _signal(rec, spec.speed_signal, "speed")
        t_origin = rec.host_span_us[0]  # the origin of the train/test sequences, whatever the windows
        grid = window_grid(rec, spec, timing)
        t_end = grid.t_end
        angle, kmh, inside = window_labels(t_end, steering, speed, spec.label_offset_us)
        nonfinite = inside & ~(np.isfinite(angle) & np.isfinite(kmh))
        valid = inside & ~nonfinite
        if not valid.any():
            raise RecordingError(
                f"{path}: no window has a finite steering sample {spec.label_offset_us / 1e3:g} ms after "
                f"its end and a finite speed sample at its end (signals span "
                f"{(steering[0][-1] - steering[0][0]) / 1e6:.1f} s and "
                f"{(speed[0][-1] - speed[0][0]) / 1e6:.1f} s; {int(nonfinite.sum())} window(s) NaN or infinite)"
            )
        if nonfinite.any():
            signals = {spec.steering_signal: steering[1], spec.speed_signal: speed[1]}
            log.warning(_nonfinite_note(path, signals, int(nonfinite.sum()), grid.n))
        with atomic_path(out_path) as tmp, h5py.File(tmp, "w") as f:
            f.attrs["recording"] = str(path)
            f.attrs["spec"] = json.dumps(asdict(spec))
            f.attrs["rotate180"] = rotate180
            f.attrs["t_origin_us"] = t_origin
            f.attrs["nonfinite_label_windows"] = int(nonfinite.sum())
            f["t_start_us"] = grid.t_start
            f["t_end_us"] = t_end
            f["steering_deg"] = angle.astype(np.float32)
            f["speed_kmh"] = kmh.astype(np.float32)
            f["label_valid"] = valid
            representation.write_cache(rec, f, grid, spec, timing)
            for part in representation.parts():
                if not _any_nonzero(f[part.stored]):
                    blank = BLANK_INPUT.get(part.cache_kind, f"its {part.cache_kind} are all zero")
                    raise RecordingError(
                        f"{path}: the {part.name} input of all {grid.n} windows is zero ({blank}), so "
                        f"there is nothing to learn from: check the recording, or leave it out of the manifest"
                    )
            f.attrs[INTEGRITY_ATTR] = index_digest(f)
    timing["total"] = time.perf_counter() - start_time
    timing["recording_s"] = (grid.t_end[-1] - grid.t_start[0]) / 1e6
    return dict(timing)


def _nonfinite_note(path: Path, signals: dict[str, np.ndarray], dropped: int, n_windows: int) -> str:
    """The warning for the windows left out because their label comes from NaN or infinite signal samples."""
    counts = {name: int(np.count_nonzero(~np.isfinite(values))) for name, values in signals.items()}
    samples = ", ".join(f"{n} in '{name}'" for name, n in counts.items() if n)
    return (
        f"{path}: {dropped} of {n_windows} windows left out: their label comes from NaN or infinite samples ({samples})"
    )


def _any_nonzero(ds: h5py.Dataset) -> bool:
    """Whether any stored input is non-zero, read a chunk at a time up to the first non-zero one (for a recording
    with inputs, the first chunk)."""
    rows = ds.chunks[0] if ds.chunks else max(ds.shape[0], 1)
    return any(np.any(ds[start : start + rows]) for start in range(0, ds.shape[0], rows))


def index_digest(f: h5py.File) -> str:
    """SHA-256 of the layout of a cache file (every dataset's name, dtype and shape) and of the bytes of its index
    arrays (the 1-D and 2-D datasets: window times, labels, frame indices), but not of the image-sized inputs:
    milliseconds to check at every start, and it sees an emptied, cut or edited file and changed labels."""
    datasets: list[tuple[str, h5py.Dataset]] = []
    f.visititems(lambda name, obj: datasets.append((name, obj)) if isinstance(obj, h5py.Dataset) else None)
    digest = hashlib.sha256()
    for name, ds in sorted(datasets, key=lambda item: item[0]):
        digest.update(f"{name}:{ds.dtype.str}:{ds.shape};".encode())
        if ds.ndim <= 2:
            digest.update(np.ascontiguousarray(ds[()]).tobytes())
    return digest.hexdigest()


def cache_damage(path: Path) -> str | None:
    """Why the cache file at ``path`` cannot be trusted (it does not open, has no seal, or fails it), or None."""
    try:
        with h5py.File(path, "r") as f:
            seal = f.attrs.get(INTEGRITY_ATTR)
            if seal is None:
                return "it has no completion seal (its writer did not finish)"
            if index_digest(f) != seal:
                return "its index arrays or layout fail their checksum"
    except DAMAGE as exc:
        return f"it cannot be read ({type(exc).__name__}: {' '.join(str(exc).split())})"
    return None


def set_aside(path: Path) -> Path:
    """Rename ``path`` to ``<name>.corrupt-<time>-<pid>`` beside it, where no reader takes it for a cache (nothing
    is deleted: what is wrong with it can still be looked at)."""
    aside = path.with_name(f"{path.name}.corrupt-{time.strftime('%Y%m%dT%H%M%S')}-{os.getpid()}")
    path.rename(aside)
    return aside


def _usable(cache: Path) -> bool:
    """Whether ``cache`` is there and sound; a damaged one is named in a warning and set aside."""
    if not cache.is_file():
        return False
    problem = cache_damage(cache)
    if problem is None:
        return True
    try:
        aside = set_aside(cache)
    except FileNotFoundError:  # another process set it aside first
        return False
    log.warning("%s: %s; moved aside to %s, preparing it again", cache, problem, aside.name)
    return False


def _prepare_job(args: tuple) -> dict[str, float]:
    return prepare_recording(*args)


def _unusable(todo: Sequence[tuple]) -> list[tuple]:
    """The preparation jobs whose cache (``job[3]``) is not there and sound, asked again under their locks."""
    return [job for job in todo if not _usable(job[3])]


def _prepare_all(todo: list[tuple], n_jobs: int | str, desc: str) -> dict[str, float]:
    """Prepare the caches of ``todo`` in ``n_jobs`` processes; the summed stage timings."""
    for job in todo:
        log.info("preparing %s", job[3])
    return _summed(parallel_map(_prepare_job, todo, n_jobs, desc=desc, unit="rec"))


def _summed(timings: Sequence[dict[str, float]]) -> dict[str, float]:
    """The stage timings added up, stage by stage."""
    totals: dict[str, float] = defaultdict(float)
    for timing in timings:
        for k, v in timing.items():
            totals[k] += v
    return dict(totals)


def ensure_caches(
    files: list[Path],
    spec: RecordingSpec,
    representation: Representation,
    cache_dir: Path,
    n_jobs: int = 1,
    rotate180: Sequence[bool] | None = None,
) -> tuple[list[Path], dict[str, float]]:
    """Cache file of each recording, preparing the missing ones (``n_jobs`` processes, -1 all cores);
    ``rotate180[i]`` reads recording i rotated by 180 degrees (none by default).

    Temporary files of killed preparations are removed first, and damaged caches set aside and prepared again. A
    cache that another job is preparing is waited for and read, not prepared twice. Returns the cache paths and the
    summed stage timings of what was prepared in this call (empty where it prepared nothing).
    """
    missing = [str(p) for p in files if not p.is_file()]
    if missing:
        raise PreparationError(f"recording(s) listed in the manifest do not exist: {', '.join(missing)}")
    rotations = [False] * len(files) if rotate180 is None else [bool(r) for r in rotate180]
    caches = [Path(cache_dir) / f"{p.stem}-{spec.key(p, r)}.h5" for p, r in zip(files, rotations)]
    remove_stale_temporaries(cache_dir)
    todo = [(p, spec, representation, c, r) for p, c, r in zip(files, caches, rotations) if not _usable(c)]
    desc = f"prepare {spec.source} @ {spec.window_name}"
    return caches, _summed(
        make_once(todo, lambda job: job[3], _unusable, lambda mine: _prepare_all(mine, n_jobs, desc))
    )
