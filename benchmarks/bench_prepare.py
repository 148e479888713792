"""Speed of sample preparation, with the baselines measured in the same run.

    python benchmarks/bench_prepare.py [--recording PATH] [--repeat 5] [--json FILE]

1. Event histograms (2 x 260 x 346): ``event_histograms`` against ``np.histogram2d`` once per polarity (the public
   tools' method) and tonic's ``ToFrame`` on the same events: one window of 1e6 random events, 50 ms windows of 1 M
   random events/s, and 50 ms windows of the first 20 s of a default-dataset recording (real rates and pixel
   clusters). Targets on one core: >= 200 M events/s on the 1e6-event window, >= 150 M events/s on 50 ms windows,
   >= 25x histogram2d.
2. Whole preparation of recordings one after another in one fresh process (default: the first 3 of the default
   synthetic dataset; without it a 30 s recording at ~1 M events/s with 20 fps frames written into ``--workdir``):
   events at 50 ms (paper and cpu preparation), grayscale frames, events over fixed-count windows
   (``events_fixed_count``, which reads the events twice: once for the window edges), and the voxel grid and the
   time surface (paper preparation); recording seconds per wall second (numba's one-time start of ~0.5 s included;
   the files read once before, so that the disk is not measured), where the time goes and the cache's size.
   Targets: >= 50x real time per core for event counts and frames, >= 20x for the other three.
3. Reading samples back (``SampleSet.inputs`` / ``context``) in random batches of 16, as a data loader does:
   samples per second against the ~25-100 samples/s that CPU models consume.
"""

from __future__ import annotations

import argparse
import csv
import multiprocessing
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from omegaconf import OmegaConf
from report import Figures, best_of, json_argument, print_machine

from evsteer.common import SENSOR_HEIGHT as H
from evsteer.common import SENSOR_WIDTH as W
from evsteer.common import atomic_path
from evsteer.data.cache import prepare_recording
from evsteer.data.ddd17 import EVENT_DTYPE, ClockModel, Recording, write_recording
from evsteer.data.ddd17.caer import CHUNK_ROWS
from evsteer.data.events import event_histograms
from evsteer.data.protocol import assemble
from evsteer.data.settings import protocol, recording_spec
from evsteer.paths import CONF_DIR, PROJECT_ROOT
from evsteer.tables.spec import compose_job

DEFAULT_DATASET = PROJECT_ROOT / "data" / "synthetic" / "default"
PREPARATIONS = (  # (modality, preparation, target in x real time per core)
    ("events", "paper", 50),
    ("events", "cpu", 50),
    ("events_fixed_count", "cpu", 20),
    ("grayscale", "cpu", 50),
    ("voxel", "paper", 20),
    ("time_surface", "paper", 20),
)
SCATTER_LIMIT = 1e9


def random_events(n: int, t0: int, t1: int, rng: np.random.Generator) -> np.ndarray:
    ev = np.empty(n, EVENT_DTYPE)
    ev["t"] = np.sort(rng.integers(t0, t1, n))
    ev["x"] = rng.integers(0, W, n)
    ev["y"] = rng.integers(0, H, n)
    ev["p"] = rng.integers(0, 2, n)
    return ev


def histogram2d_per_polarity(events: np.ndarray, edges: np.ndarray) -> np.ndarray:
    out = np.zeros((len(edges) - 1, 2, H, W), np.uint16)
    bounds = np.searchsorted(events["t"], edges)
    for k in range(len(edges) - 1):
        w = events[bounds[k] : bounds[k + 1]]
        for c, p in enumerate((1, 0)):
            sel = w[w["p"] == p]
            out[k, c] = np.histogram2d(sel["y"], sel["x"], bins=(H, W), range=((0, H), (0, W)))[0]
    return out


def histogram_cases(recording: Path | None) -> list[tuple[str, np.ndarray, np.ndarray, float | None]]:
    """(label, events, window edges, target M events/s) of the three histogram measurements."""
    rng = np.random.default_rng(0)
    cases = [
        ("1 window of 1e6 random events", random_events(1_000_000, 0, 1_000_000, rng), np.array([0, 1_000_000]), 200),
        ("50 ms windows, 1 M random ev/s, 2 s", random_events(2_000_000, 0, 2_000_000, rng), None, 150),
    ]
    if recording is not None:
        with Recording(recording) as rec:
            t0 = rec.host_span_us[0]
            events = rec.events(t0, t0 + 20_000_000)
        cases.append((f"50 ms windows, {recording.name}, first 20 s", events, None, 150))
    out = []
    for label, events, edges, target in cases:
        if edges is None:
            t0 = int(events["t"][0])
            edges = np.arange(t0, int(events["t"][-1]) + 1, 50_000)
        out.append((label, events, edges, target))
    return out


def bench_histograms(figures: Figures, repeat: int, recording: Path | None) -> None:
    try:
        import tonic
    except ImportError:
        tonic = None
    print("== event histograms (2 x 260 x 346), best of", repeat)
    for label, ev, edges, target in histogram_cases(recording):
        n = np.count_nonzero((ev["t"] >= edges[0]) & (ev["t"] < edges[-1]))
        ours = event_histograms(ev, edges)
        rate = n / best_of(lambda ev=ev, edges=edges: event_histograms(ev, edges), repeat)
        assert np.array_equal(histogram2d_per_polarity(ev, edges), ours)
        base = n / best_of(lambda ev=ev, edges=edges: histogram2d_per_polarity(ev, edges), max(1, repeat // 3))
        print(
            f"-- {label}: {n / 1e6:.2f} M events in {len(edges) - 1} windows ({rate / SCATTER_LIMIT:.0%} of ~1 G ev/s)"
        )
        figures.add(f"event_histograms, {label}", rate / 1e6, "M ev/s", "np.histogram2d", base / 1e6, target)
        figures.add(
            f"event_histograms vs histogram2d, {label}", rate / 1e6, "M ev/s", "np.histogram2d", base / 1e6, 25, "ratio"
        )
        if tonic is not None:
            to_frame = tonic.transforms.ToFrame(
                sensor_size=(W, H, 2),
                time_window=int(edges[1] - edges[0]),
                start_time=int(edges[0]),
                end_time=int(edges[-1]),
            )
            assert np.array_equal(to_frame(ev.copy())[:, ::-1], ours)
            tonic_rate = n / best_of(lambda f=to_frame, ev=ev: f(ev.copy()), max(1, repeat // 3))
            figures.add(
                f"event_histograms vs tonic ToFrame, {label}", rate / 1e6, "M ev/s", "tonic ToFrame", tonic_rate / 1e6
            )


def write_bench_recording(path: Path, seconds: float, rate: float) -> None:
    print(f"writing {seconds:g} s at {rate:g} ev/s with 20 fps frames to {path} ...", flush=True)
    rng = np.random.default_rng(1)
    t0 = 1_000_000
    chunks = [random_events(int(rate), t0 + s * 1_000_000, t0 + (s + 1) * 1_000_000, rng) for s in range(int(seconds))]
    frame_t = np.arange(t0 + 50_000, t0 + int(seconds * 1e6), 50_000, dtype=np.int64)
    frames = rng.integers(0, 65535, (1, H, W)).astype(np.uint16).repeat(len(frame_t), axis=0)
    clock = ClockModel()
    # 10 Hz signals logged on past the end to whole 128-sample blocks: the writer keeps whole blocks only
    n_signal = -(-(int(seconds * 10) + 1) // CHUNK_ROWS) * CHUNK_ROWS
    host = clock.to_host(t0 + 100_000 * np.arange(n_signal, dtype=np.int64))
    signals = {
        "steering_wheel_angle": (host, np.sin(np.arange(len(host)) / 50) * 30),
        "vehicle_speed": (host, np.full(len(host), 50.0)),
    }
    with atomic_path(path) as tmp:
        write_recording(tmp, chunks, frames=frames, frame_times=frame_t, signals=signals, clock=clock)


def representation_and_spec(modality: str, preparation: str):
    """``paper``: the paper's protocol on the full frame at 130 x 173; ``cpu``: what the cpu preset's runs prepare."""
    if preparation == "cpu":
        cfg = compose_job(["preset=cpu", f"modality={modality}"])
    else:
        with initialize_config_dir(str(CONF_DIR), version_base="1.3"):
            cfg = compose("prepare", overrides=[f"modality={modality}", f"preparation={preparation}"])
    representation = instantiate(cfg.modality)
    prep = OmegaConf.to_container(cfg.preparation, resolve=True)
    return representation, prep, recording_spec(prep, representation)


def prepare_each(paths: list[Path], modality: str, preparation: str) -> list[dict[str, float]]:
    """Timings of the preparation of each recording in turn in this (fresh) process, as ``evsteer-prepare`` with
    ``n_jobs=1`` does: the first one also loads numba's kernels."""
    representation, _, spec = representation_and_spec(modality, preparation)
    timings = []
    with tempfile.TemporaryDirectory() as out:
        for k, path in enumerate(paths):
            cache = Path(out) / f"{k}.h5"
            cpu = time.process_time()
            timing = prepare_recording(path, spec, representation, cache)
            timings.append({**timing, "cpu_s": time.process_time() - cpu, "bytes": cache.stat().st_size})
    return timings


def read_through(paths: list[Path]) -> None:
    """Read the files once, so that every configuration finds them in the page cache: the disk is not measured."""
    for path in paths:
        with path.open("rb") as f:
            while f.read(1 << 24):
                pass


def bench_recordings(figures: Figures, paths: list[Path]) -> None:
    read_through(paths)
    spawn = multiprocessing.get_context("spawn")
    for modality, preparation, target in PREPARATIONS:
        with ProcessPoolExecutor(1, mp_context=spawn) as fresh:
            timings = fresh.submit(prepare_each, paths, modality, preparation).result()
        _, _, spec = representation_and_spec(modality, preparation)
        size = "x".join(map(str, spec.output_size))
        recording_s, total = sum(t["recording_s"] for t in timings), sum(t["total"] for t in timings)
        stages = {
            k: sum(t[k] for t in timings)
            for k in timings[0]
            if k not in ("total", "recording_s", "events", "frames", "bytes", "cpu_s")
        }
        split = ", ".join(
            f"{k} {v:.2f} s ({v / total:.0%})" for k, v in {**stages, "other": total - sum(stages.values())}.items()
        )
        print(
            f"== preparation of {len(paths)} recordings in one fresh process, {modality} @ {spec.window_name}, {size}"
        )
        print(f"   {recording_s:.1f} recording s in {total:.2f} s: {split}")
        print(f"   cache: {sum(t['bytes'] for t in timings) / 1e6 / recording_s * 60:.1f} MB per recording minute")
        cpu_s = sum(t["cpu_s"] for t in timings)
        print(f"   {recording_s / cpu_s:.1f}x real time per CPU second of this process (the same on a busy machine)")
        first = timings[0]
        print(
            f"   the first recording alone (numba's start included): "
            f"{first['recording_s'] / first['total']:.1f}x real time"
        )
        figures.add(
            f"preparation, {modality} {size} @ {spec.window_name}",
            recording_s / total,
            "x real time",
            "real time",
            1.0,
            target,
        )
    representation, prep, spec = representation_and_spec("events", "cpu")
    with tempfile.TemporaryDirectory() as out:
        cache = Path(out) / "bench.h5"
        prepare_recording(paths[0], spec, representation, cache)
        bench_reading(figures, assemble([cache], spec, representation, protocol(prep)).split("train"))


def bench_reading(figures: Figures, samples, batch: int = 16, batches: int = 40) -> None:
    rng = np.random.default_rng(0)
    print(f"== reading samples ({len(samples)} training samples), random batches of {batch}")
    for label, read in (("inputs", lambda i: samples.inputs(i)), ("context(5)", lambda i: samples.context(i, 5))):
        start = time.perf_counter()
        for _ in range(batches):
            read(rng.integers(0, len(samples), batch))
        rate = batch * batches / (time.perf_counter() - start)
        figures.add(f"reading samples, {label}", rate, "samples/s", "a CPU model's most", 100.0, 4, "ratio")


def default_recordings(n: int) -> list[Path]:
    """The first ``n`` recordings of the default synthetic dataset's manifest (none when it was not generated)."""
    manifest = DEFAULT_DATASET / "manifest.csv"
    if not manifest.is_file():
        return []
    with manifest.open(newline="") as f:
        return [DEFAULT_DATASET / row["file"] for row in csv.DictReader(f)][:n]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--recording", type=Path, nargs="*", help="raw recordings to prepare (default: see above)")
    parser.add_argument("--recordings", type=int, default=3, help="how many of the default dataset's recordings")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--workdir", type=Path, default=PROJECT_ROOT / "data" / "bench")
    json_argument(parser)
    args = parser.parse_args()
    print_machine()
    figures = Figures("bench_prepare")
    paths = args.recording or default_recordings(args.recordings)
    bench_histograms(figures, args.repeat, paths[0] if paths else None)
    if not paths:
        paths = [args.workdir / "bench_30s_1e+06.hdf5"]
        print(f"no default dataset at {DEFAULT_DATASET}: preparing a random recording instead")
        if not paths[0].is_file():
            args.workdir.mkdir(parents=True, exist_ok=True)
            write_bench_recording(paths[0], 30.0, 1e6)
    bench_recordings(figures, paths)
    figures.write(args.json)


if __name__ == "__main__":
    main()
