"""Write and find the per-recording cache files: window grid, labels and the representation's inputs.

Each recording is prepared once per cache-relevant setting into ``<cache_dir>/<stem>-<key>.h5``: the window grid,
the labels and whatever the representation stores for *every* window. The protocol (split, filters,
normalisation, input scaling) is applied on top of the caches each time, as index selection, so context windows
removed by the training filters stay readable.
"""

from __future__ import annotations

import json
import os
import time
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import h5py
import numpy as np

from evsteer.common import atomic_path, parallel_map
from evsteer.data.ddd17 import Recording, RecordingError
from evsteer.data.labels import window_labels
from evsteer.data.representations import Representation
from evsteer.data.settings import PreparationError, RecordingSpec


@dataclass(frozen=True)
class WindowGrid:
    """Consecutive windows of ``window_us`` from ``t_origin`` (host µs), window k = [edge(k), edge(k + 1))."""

    t_origin: int
    window_us: int
    n: int

    def edge(self, k: int | np.ndarray) -> int | np.ndarray:
        return self.t_origin + k * self.window_us

    @property
    def t_start(self) -> np.ndarray:
        return self.edge(np.arange(self.n, dtype=np.int64))

    @property
    def t_end(self) -> np.ndarray:
        return self.t_start + self.window_us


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

    The file is written under a temporary name and renamed when complete, so an interrupted run leaves no file
    that a later run would take as valid.
    """
    path, out_path = Path(path), Path(out_path)
    timing: dict[str, float] = defaultdict(float)
    start_time = time.perf_counter()
    with Recording(path, rotate180=rotate180) as rec:
        steering = _signal(rec, spec.steering_signal, "steering")
        speed = _signal(rec, spec.speed_signal, "speed")
        t_origin, t_last = rec.host_span_us
        grid = WindowGrid(t_origin, spec.window_us, (t_last - t_origin) // spec.window_us)
        if grid.n < 1:
            raise RecordingError(
                f"{path}: the recording spans {(t_last - t_origin) / 1e3:.1f} ms, shorter than one "
                f"{spec.window_us / 1e3:g} ms window"
            )
        t_end = grid.t_end
        angle, kmh, valid = window_labels(t_end, steering, speed, spec.label_offset_us)
        if not valid.any():
            raise RecordingError(
                f"{path}: no window has a steering sample {spec.label_offset_us / 1e3:g} ms after "
                f"its end and a speed sample at its end (signals span "
                f"{(steering[0][-1] - steering[0][0]) / 1e6:.1f} s and "
                f"{(speed[0][-1] - speed[0][0]) / 1e6:.1f} s)"
            )
        with atomic_path(out_path) as tmp, h5py.File(tmp, "w") as f:
            f.attrs["recording"] = str(path)
            f.attrs["spec"] = json.dumps(asdict(spec))
            f.attrs["rotate180"] = rotate180
            f.attrs["t_origin_us"] = t_origin
            f["t_start_us"] = grid.t_start
            f["t_end_us"] = t_end
            f["steering_deg"] = angle.astype(np.float32)
            f["speed_kmh"] = kmh.astype(np.float32)
            f["label_valid"] = valid
            representation.write_cache(rec, f, grid, spec, timing)
    timing["total"] = time.perf_counter() - start_time
    timing["recording_s"] = grid.n * spec.window_us / 1e6
    return dict(timing)


def _prepare_job(args: tuple) -> dict[str, float]:
    return prepare_recording(*args)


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

    Returns the cache paths and the summed stage timings of what was prepared in this call.
    """
    missing = [str(p) for p in files if not p.is_file()]
    if missing:
        raise PreparationError(f"recording(s) listed in the manifest do not exist: {', '.join(missing)}")
    rotations = [False] * len(files) if rotate180 is None else [bool(r) for r in rotate180]
    caches = [Path(cache_dir) / f"{p.stem}-{spec.key(p, r)}.h5" for p, r in zip(files, rotations)]
    todo = [(p, spec, representation, c, r) for p, c, r in zip(files, caches, rotations) if not c.is_file()]
    totals: dict[str, float] = defaultdict(float)
    if todo:
        desc = f"prepare {spec.source} @ {spec.window_us / 1e3:g} ms"
        for timing in parallel_map(_prepare_job, todo, n_jobs, desc=desc, unit="rec"):
            for k, v in timing.items():
                totals[k] += v
    return caches, dict(totals)
