"""Real-time factor of the synthetic recording generator, per lighting condition, on one core.

Prints recording seconds per wall second (target >= 3.0 on one core, at full 346 x 260 resolution with events and
frames: "met" or "NOT met" per condition), the events per second produced, and where the time goes (render, DVS,
APS, file writing, the rest: road, drive, traffic, signals, sorting). Untimed, as a dataset build does them once:
a short recording that loads the numba kernels, and each condition's Hydra composition (the build hands
``generate_recording`` composed conditions). Run:
``python benchmarks/bench_synth.py [--seconds 6] [--scene urban] [--json FILE]``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
from report import Figures, json_argument, print_machine

from evsteer.data.ddd17 import Recording
from evsteer.data.synthetic import aps, dvs, recording, render
from evsteer.data.synthetic.config import condition_names, load_condition

TARGET = 3.0  # recording seconds per wall second on one core

STAGES = {
    "render": (render.Renderer, "render"),
    "dvs": (dvs.DvsSensor, "step"),
    "aps": (aps.ApsSensor, "read"),
}


def timed(spent: dict, stage: str, fn):
    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            spent[stage] += time.perf_counter() - start

    return wrapper


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=6.0, help="recording length per condition")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--conditions", nargs="*", default=condition_names())
    parser.add_argument(
        "--scene", choices=["urban", "rural", "highway"], help="one scene type (default: the seed's pick)"
    )
    json_argument(parser)
    args = parser.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    print_machine()
    figures = Figures("bench_synth")
    spent = defaultdict(float)
    for stage, (cls, name) in STAGES.items():
        setattr(cls, name, timed(spent, stage, getattr(cls, name)))
    recording.write_recording = timed(spent, "write", recording.write_recording)

    print(
        f"{'condition':10s} {'rec s':>6s} {'wall s':>7s} {'RTF':>6s} {'Mev/s':>6s} {'km/h':>5s}  "
        f"time share: render / dvs / aps / write / rest  target {TARGET:g}x"
    )
    ratios = []
    with tempfile.TemporaryDirectory() as tmp:
        recording.generate_recording(Path(tmp) / "warm-up.hdf5", args.conditions[0], 0.1, args.seed)
        for condition in args.conditions:
            spent.clear()
            path = Path(tmp) / f"{condition}.hdf5"
            composed = load_condition(condition)
            start = time.perf_counter()
            recording.generate_recording(
                path, composed, args.seconds, args.seed, scenes=[args.scene] if args.scene else None
            )
            wall = time.perf_counter() - start
            with Recording(path) as rec:
                n_events = len(rec.events())
                speed = rec.signal("vehicle_speed")[1].mean()
            rest = wall - sum(spent.values())
            shares = " / ".join(f"{100 * spent[s] / wall:4.1f}%" for s in ("render", "dvs", "aps", "write"))
            ratio = args.seconds / wall
            ratios.append(ratio)
            print(
                f"{condition:10s} {args.seconds:6.1f} {wall:7.2f} {ratio:6.2f} {n_events / args.seconds / 1e6:6.3f} "
                f"{speed:5.0f}  {shares} / {100 * rest / wall:4.1f}%  {'met' if ratio >= TARGET else 'NOT met'}"
            )
    for condition, ratio in zip(args.conditions, ratios):
        figures.add(f"generator, {condition}", ratio, "x real time", "real time", 1.0, TARGET)
    figures.write(args.json)
    print(
        f"real-time factor (recording s / wall s, baseline = real time 1.0): min {min(ratios):.2f}, "
        f"geometric mean {np.exp(np.mean(np.log(ratios))):.2f}; target {TARGET:g}x "
        f"{'met in every condition' if min(ratios) >= TARGET else 'NOT met in every condition'}"
    )


if __name__ == "__main__":
    main()
