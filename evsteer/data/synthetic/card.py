"""The dataset card: what the synthetic default holds and what each lighting condition does to the two sensors.

Per subset it counts the driving and the windows left after the paper's split and filters, with the steering's
spread per split. Per condition it measures, on a short drive at 50 km/h, the claims the paper's argument rests
on: how much of the road the APS loses to saturation or to its noise floor, how much of the road's marking
contrast survives in frames and in the DVS's log response, the event rate, and the motion blur.

    evsteer-card                         # the default dataset: results/dataset_card.md and .csv
    evsteer-card dataset.size=smoke --out /tmp/card
"""

from __future__ import annotations

import argparse
import csv
import math
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from evsteer.data.ddd17 import Recording
from evsteer.data.manifest import read_manifest
from evsteer.data.prepare import prepare
from evsteer.data.synthetic.config import GENERATOR_VERSION, Condition, compose_config, load_condition
from evsteer.data.synthetic.dvs import log_response
from evsteer.data.synthetic.recording import ObservedFrame, generate_recording
from evsteer.data.synthetic.render import WIDTH, CameraParams
from evsteer.paths import RESULTS_DIR

PROBE_KMH = 50.0
BLUR_DISTANCE_M = 10.0  # the blur is quoted for a road point this far ahead
STEER_BEND_DEG = 5.0
WINDOW_MS = 50


def road_measures(frames: Sequence[ObservedFrame], threshold: float, knee: float) -> dict[str, float]:
    """What the APS and the DVS make of the road surface over ``frames`` (one probe drive).

    A road pixel is saturated where its expected signal reaches the full well, below the noise floor where it is
    under the read noise. Marking contrast is the 99th against the 50th percentile of the road: in frames in
    units of the noise at the median (so 3 is barely visible), in the DVS's log response in units of its
    threshold ``threshold`` (the events one passing marking makes per pixel)."""
    saturated = floor = road_px = 0
    frame_contrast, event_contrast, exposure = [], [], []
    for obs in frames:
        p = obs.aps.params
        signal = obs.irradiance[obs.road] * (p.sensitivity * obs.exposure_us * 1e-6)
        if signal.size < 100:
            continue
        road_px += signal.size
        saturated += int((signal >= p.full_well).sum())
        floor += int((signal < obs.aps.read_noise).sum())
        clipped = np.minimum(signal, p.full_well)
        q50, q99 = np.percentile(clipped, [50, 99])
        frame_contrast.append((q99 - q50) / math.sqrt(q50 + obs.aps.read_noise**2))
        log_i = log_response(obs.irradiance[obs.road], knee)
        l50, l99 = np.percentile(log_i, [50, 99])
        event_contrast.append((l99 - l50) / threshold)
        exposure.append(obs.exposure_us)
    if not road_px:
        raise ValueError("no frame showed the road: the probe drive is too short")
    camera = CameraParams()
    fx = (WIDTH / 2) / math.tan(math.radians(camera.hfov_deg) / 2)
    image_speed = fx * camera.height * (PROBE_KMH / 3.6) / BLUR_DISTANCE_M**2  # px/s of a ground point
    median_exposure = float(np.median(exposure))
    return {
        "road_saturated": saturated / road_px,
        "road_below_floor": floor / road_px,
        "marking_contrast_frames": float(np.median(frame_contrast)),
        "marking_contrast_events": float(np.median(event_contrast)),
        "exposure_ms": median_exposure / 1e3,
        "blur_px": image_speed * median_exposure * 1e-6,
    }


def condition_physics(condition: str | Mapping | Condition, seconds: float = 8.0, seed: int = 900) -> dict[str, float]:
    """The sensor measures of one condition on a probe drive of ``seconds`` at 50 km/h, with traffic."""
    cond = load_condition(condition)
    observed: list[ObservedFrame] = []
    with tempfile.TemporaryDirectory() as tmp:
        path = generate_recording(
            Path(tmp) / "probe.hdf5", cond, seconds, seed, speed_kmh=PROBE_KMH, observe=observed.append
        )
        with Recording(path) as rec:
            events = rec.events()
    measures = road_measures(observed, cond.dvs.threshold, cond.dvs.knee)
    measures["event_rate_mev_s"] = len(events) / seconds / 1e6
    measures["on_share"] = float(events["p"].mean()) if len(events) else 0.0
    return measures


def split_measures(overrides: Sequence[str], subset: str) -> dict[str, float]:
    """Minutes of driving, and per split the windows left after the filters and the steering's spread, for
    50 ms event windows of ``subset`` (the training config composed with ``overrides``)."""
    cfg = compose_config(
        "train", [*overrides, f"subset={subset}", "modality=events", f"modality.window_ms={WINDOW_MS}"]
    )
    data = prepare(cfg.dataset, subset, cfg.modality, cfg.preparation)
    out = {}
    for name, split in data.splits.items():
        angles = split.labels_deg
        out[f"{name}_windows"] = len(angles)
        out[f"{name}_steer_std_deg"] = float(np.std(angles)) if len(angles) else 0.0
        out[f"{name}_bends"] = float(np.mean(np.abs(angles) > STEER_BEND_DEG)) if len(angles) else 0.0
    used = set(data.info["recordings"])
    entries = [e for e in read_manifest(Path(data.info["manifest"])) if str(e.file) in used]
    out["minutes"] = sum(e.duration_s for e in entries) / 60
    return out


METHOD = (
    "How: the windows and steering come from the prepared samples of each subset (the training config's split and "
    "filters; validation and test keep every window). The sensor measures come from a probe drive per condition at "
    f"{PROBE_KMH:g} km/h with traffic, over the road pixels no object hides. A road pixel is saturated where its "
    "expected signal reaches the APS full well, below the noise floor where it is under the read noise. Marking "
    "contrast is the 99th against the 50th percentile of the road: in frames in units of the APS noise at the "
    "median (3 is barely visible), in events in units of the DVS threshold (the events one passing marking makes "
    f"per pixel). Blur: the median exposure times the image speed of a road point {BLUR_DISTANCE_M:g} m ahead."
)

COLUMNS = (  # (key, header, format)
    ("minutes", "driving (min)", "{:.1f}"),
    ("train_windows", "train windows", "{:d}"),
    ("val_windows", "val windows", "{:d}"),
    ("test_windows", "test windows", "{:d}"),
    ("train_steer_std_deg", "steer std train (deg)", "{:.1f}"),
    ("val_steer_std_deg", "steer std val (deg)", "{:.1f}"),
    ("test_steer_std_deg", "steer std test (deg)", "{:.1f}"),
    ("train_bends", "abs(angle) > 5 deg train", "{:.0%}"),
    ("test_bends", "abs(angle) > 5 deg test", "{:.0%}"),
    ("event_rate_mev_s", "events (M/s)", "{:.2f}"),
    ("on_share", "ON share", "{:.0%}"),
    ("road_saturated", "road saturated (APS)", "{:.1%}"),
    ("road_below_floor", "road below noise floor (APS)", "{:.1%}"),
    ("marking_contrast_frames", "marking contrast, frames (noise sd)", "{:.1f}"),
    ("marking_contrast_events", "marking contrast, events (thresholds)", "{:.1f}"),
    ("exposure_ms", "exposure (ms)", "{:.2f}"),
    ("blur_px", "blur at 50 km/h, 10 m ahead (px)", "{:.2f}"),
)


def dataset_card(overrides: Sequence[str] = (), probe_seconds: float = 8.0) -> dict[str, dict[str, float]]:
    """subset -> every measure of the card, for the synthetic dataset the training config composes."""
    cfg = compose_config("train", list(overrides))
    size = cfg.dataset.sizes[cfg.dataset.size]
    return {
        subset: {
            **split_measures(overrides, subset),
            **condition_physics(cfg.dataset.conditions[subset], probe_seconds),
        }
        for subset in size.conditions
    }


def write_card(card: Mapping[str, Mapping[str, float]], out: Path, about: str) -> tuple[Path, Path]:
    """``dataset_card.md`` (subsets as columns, for reading) and ``dataset_card.csv`` (one row per subset)."""
    out.mkdir(parents=True, exist_ok=True)
    subsets = list(card)
    lines = [
        "# Dataset card: the synthetic default",
        "",
        about,
        "",
        "| measure | " + " | ".join(subsets) + " |",
        "|---|" + "---|" * len(subsets),
    ]
    for key, header, fmt in COLUMNS:
        lines.append(f"| {header} | " + " | ".join(fmt.format(card[s][key]) for s in subsets) + " |")
    lines += ["", METHOD]
    md = out / "dataset_card.md"
    md.write_text("\n".join(lines) + "\n")
    path = out / "dataset_card.csv"
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["subset", *(key for key, _, _ in COLUMNS)])
        for subset in subsets:
            writer.writerow([subset, *(card[subset][key] for key, _, _ in COLUMNS)])
    return md, path


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="evsteer-card", description=__doc__.split("\n\n")[0])
    parser.add_argument("overrides", nargs="*", help="training-config overrides, e.g. dataset.size=smoke")
    parser.add_argument("--out", type=Path, default=RESULTS_DIR, help="folder for dataset_card.md and .csv")
    parser.add_argument("--probe-seconds", type=float, default=8.0, help="length of each condition's probe drive")
    args = parser.parse_args(argv)
    cfg = compose_config("train", args.overrides)
    about = (
        f"Dataset: synthetic, size `{cfg.dataset.size}`, generator version {GENERATOR_VERSION}; windows of "
        f"{WINDOW_MS} ms events after the split and filters of preparation `{cfg.preparation.name}`. Sensor "
        f"measures from a {args.probe_seconds:g} s probe drive per condition at {PROBE_KMH:g} km/h, with traffic. "
        f"Made by `{' '.join(['evsteer-card', *args.overrides])}`."
    )
    for path in write_card(dataset_card(args.overrides, args.probe_seconds), args.out, about):
        print(path)


if __name__ == "__main__":
    main()
