"""Speed of sample preparation, with the baselines measured in the same run.

    python benchmarks/bench_prepare.py [--seconds 30] [--rate 1e6] [--workdir DIR]

1. Event histograms (2 x 260 x 346): ``event_histograms`` vs ``np.histogram2d`` once per polarity (the public tools'
   method) vs tonic's ``ToFrame`` on the same events, for one window of 1e6 events and for 50 ms windows; events per
   second, ratios, and the distance to ~1 G events/s (the scatter-increment limit on these machines).
   Targets: >= 200 M events/s on one core, >= 25x histogram2d.
2. Whole preparation of one recording (default 30 s at ~1 M events/s with 20 fps frames, written once into
   ``--workdir``) at 50 ms windows, in one process: recording seconds per wall second, and where the time goes
   (decode, histogram, resize, write). Target: >= 50x real time per core.
3. Reading samples back (``SampleSet.inputs`` / ``context``) in random batches of 16, as a data loader does:
   samples per second against the ~25-100 samples/s that CPU models consume.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from omegaconf import OmegaConf

from evsteer.common import SENSOR_HEIGHT as H
from evsteer.common import SENSOR_WIDTH as W
from evsteer.common import atomic_path
from evsteer.data.cache import prepare_recording
from evsteer.data.ddd17 import EVENT_DTYPE, ClockModel, write_recording
from evsteer.data.ddd17.caer import CHUNK_ROWS
from evsteer.data.events import event_histograms
from evsteer.data.protocol import assemble
from evsteer.data.settings import protocol, recording_spec
from evsteer.paths import CONF_DIR, PROJECT_ROOT

SCATTER_LIMIT = 1e9


def random_events(n: int, t0: int, t1: int, rng: np.random.Generator) -> np.ndarray:
    ev = np.empty(n, EVENT_DTYPE)
    ev["t"] = np.sort(rng.integers(t0, t1, n))
    ev["x"] = rng.integers(0, W, n)
    ev["y"] = rng.integers(0, H, n)
    ev["p"] = rng.integers(0, 2, n)
    return ev


def best_of(fn, repeat: int) -> float:
    fn()  # warm up (first touches of fresh memory are slow on virtual machines)
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def histogram2d_per_polarity(events: np.ndarray, edges: np.ndarray) -> np.ndarray:
    out = np.zeros((len(edges) - 1, 2, H, W), np.uint16)
    bounds = np.searchsorted(events["t"], edges)
    for k in range(len(edges) - 1):
        w = events[bounds[k] : bounds[k + 1]]
        for c, p in enumerate((1, 0)):
            sel = w[w["p"] == p]
            out[k, c] = np.histogram2d(sel["y"], sel["x"], bins=(H, W), range=((0, H), (0, W)))[0]
    return out


def bench_histograms(repeat: int) -> None:
    try:
        import tonic
    except ImportError:
        tonic = None
    rng = np.random.default_rng(0)
    print("== event histograms (2 x 260 x 346), best of", repeat)
    for label, n, window_us in (
        ("1 window of 1e6 events", 1_000_000, 1_000_000),
        ("50 ms windows, 1 M ev/s, 2 s", 2_000_000, 50_000),
    ):
        span = n if window_us == 1_000_000 else 2_000_000
        ev = random_events(n, 0, span, rng)
        edges = np.arange(0, span + 1, window_us)
        ours = event_histograms(ev, edges)
        rates = {"event_histograms": n / best_of(lambda ev=ev, edges=edges: event_histograms(ev, edges), repeat)}
        assert np.array_equal(histogram2d_per_polarity(ev, edges), ours)
        rates["np.histogram2d per polarity"] = n / best_of(
            lambda ev=ev, edges=edges: histogram2d_per_polarity(ev, edges), max(1, repeat // 3)
        )
        if tonic is not None:
            to_frame = tonic.transforms.ToFrame(
                sensor_size=(W, H, 2), time_window=window_us, start_time=0, end_time=span
            )
            assert np.array_equal(to_frame(ev.copy())[:, ::-1], ours)
            rates["tonic ToFrame"] = n / best_of(lambda f=to_frame, ev=ev: f(ev.copy()), max(1, repeat // 3))
        print(f"-- {label}")
        for name, rate in rates.items():
            print(
                f"   {name:30s} {rate / 1e6:8.1f} M ev/s   x{rates['event_histograms'] / rate:6.1f} slower than ours"
                if name != "event_histograms"
                else f"   {name:30s} {rate / 1e6:8.1f} M ev/s   {rate / SCATTER_LIMIT:.0%} of ~1 G ev/s"
                f"   target 200 M ev/s: {'met' if rate >= 200e6 else 'NOT met'}"
            )
        ratio = rates["event_histograms"] / rates["np.histogram2d per polarity"]
        print(f"   ratio to histogram2d: {ratio:.1f}x (target >= 25x: {'met' if ratio >= 25 else 'NOT met'})")


def bench_recording(path: Path, seconds: float, rate: float) -> None:
    if not path.is_file():
        print(f"writing {seconds:g} s at {rate:g} ev/s with 20 fps frames to {path} ...", flush=True)
        rng = np.random.default_rng(1)
        t0 = 1_000_000
        chunks = [
            random_events(int(rate), t0 + s * 1_000_000, t0 + (s + 1) * 1_000_000, rng) for s in range(int(seconds))
        ]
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
    with initialize_config_dir(str(CONF_DIR), version_base="1.3"):
        cfg = compose("prepare", overrides=["modality=events", "preparation=paper"])
    representation = instantiate(cfg.modality)
    prep = OmegaConf.to_container(cfg.preparation, resolve=True)
    spec = recording_spec(prep, representation.cache_kind, representation.window_us)
    with tempfile.TemporaryDirectory() as out:
        cache = Path(out) / "bench.h5"
        timing = prepare_recording(path, spec, representation, cache)
        speed = timing["recording_s"] / timing["total"]
        print(f"== whole preparation, events @ 50 ms, {spec.output_size[0]} x {spec.output_size[1]}, one process")
        print(
            f"   {timing['recording_s']:.1f} recording s, {timing['events'] / 1e6:.1f} M events in "
            f"{timing['total']:.2f} s "
            f"-> {speed:.1f}x real time (target >= 50x: {'met' if speed >= 50 else 'NOT met'})"
        )
        for stage in ("decode", "histogram", "resize", "write"):
            print(
                f"   {stage:10s} {timing[stage]:6.2f} s  {timing[stage] / timing['total']:5.1%}"
                f"   ({timing['recording_s'] / timing[stage]:7.1f}x real time alone)"
            )
        other = timing["total"] - sum(timing[s] for s in ("decode", "histogram", "resize", "write"))
        print(f"   {'other':10s} {other:6.2f} s  {other / timing['total']:5.1%}")
        bench_reading(assemble([cache], spec, representation, protocol(prep)).split("train"))


def bench_reading(samples, batch: int = 16, batches: int = 40) -> None:
    rng = np.random.default_rng(0)
    print(f"== reading samples ({len(samples)} training samples, lzf chunks), random batches of {batch}")
    for label, read in (("inputs", lambda i: samples.inputs(i)), ("context(5)", lambda i: samples.context(i, 5))):
        start = time.perf_counter()
        for _ in range(batches):
            read(rng.integers(0, len(samples), batch))
        rate = batch * batches / (time.perf_counter() - start)
        print(f"   {label:12s} {rate:8.0f} samples/s  ({rate / 100:.0f}x the 100 samples/s a CPU model uses at most)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--rate", type=float, default=1e6)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--workdir", type=Path, default=PROJECT_ROOT / "data" / "bench")
    args = parser.parse_args()
    bench_histograms(args.repeat)
    args.workdir.mkdir(parents=True, exist_ok=True)
    bench_recording(args.workdir / f"bench_{args.seconds:g}s_{args.rate:g}.hdf5", args.seconds, args.rate)


if __name__ == "__main__":
    main()
