"""Small raw recordings with known labels and frames, and configs composed from conf/, for the preparation tests;
what the writer keeps of a recording (whole 128-row blocks only, as the recorder), for every test that writes one."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import h5py
import numpy as np
from hydra import compose, initialize_config_dir

from evsteer.data.ddd17 import EVENT_DTYPE, ClockModel, write_recording
from evsteer.data.ddd17.caer import CHUNK_ROWS, HEADER_DTYPE, HEADER_SIZE
from evsteer.data.manifest import ManifestEntry, write_manifest
from evsteer.data.prepare import prepare
from evsteer.data.representations import EventCounts
from evsteer.paths import CONF_DIR

CLOCK = ClockModel(drift_ppm=0.0)
DEVICE_START_US = 1_000_000
STEERING_DEG_PER_S = 10.0  # steering = (host µs - HOST_ZERO) * 1e-5 deg: linear, so interpolation is exact
HOST_ZERO = int(CLOCK.to_host(DEVICE_START_US))
FRAME_PERIOD_US = 50_000


def run_out(host_us: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A signal logged on past its last sample (at its last interval, holding its last value) to a whole number of
    128-sample blocks, so that the writer, which keeps whole blocks only, keeps every sample given."""
    host_us, values = np.asarray(host_us, np.int64), np.asarray(values, np.float64)
    extra = -len(host_us) % CHUNK_ROWS
    more = host_us[-1] + (host_us[-1] - host_us[-2]) * np.arange(1, extra + 1)
    return np.r_[host_us, more], np.r_[values, np.full(extra, values[-1])]


def written_counts(path: Path) -> dict[int, int]:
    """Events per packet type (``caer.POLARITY``, ...; valid or not) in the rows the file holds, from their headers.

    The writer keeps the packets in time order up to its last whole 128-row block, so the events of one type that a
    file holds are the first ones given: ``events[: written_counts(path)[caer.POLARITY]]``.
    """
    with h5py.File(path) as f:
        headers = [h[:HEADER_SIZE] for h in f["dvs/data"][:, 1] if h.size]
    if not headers:
        return {}
    h = np.concatenate(headers).view(HEADER_DTYPE)
    return {int(etype): int(h["enumber"][h["etype"] == etype].sum()) for etype in np.unique(h["etype"])}


def steering_at(host_us: np.ndarray) -> np.ndarray:
    return (np.asarray(host_us, np.float64) - HOST_ZERO) * STEERING_DEG_PER_S / 1e6


def write_drive(
    path: Path,
    seconds: float = 9.0,
    rate_hz: float = 10_000,
    seed: int = 0,
    signals: tuple = ("steering_wheel_angle", "vehicle_speed"),
    slow_from_s: float | None = None,
) -> Path:
    """Random events, one frame every 50 ms whose pixels all equal 300 * (index + 1), linear steering, and a speed
    of 50 km/h (10 km/h after ``slow_from_s``), logged from 0.5 s before the events to 0.5 s after them and then
    run out to whole blocks."""
    rng = np.random.default_rng(seed)
    n = int(seconds * rate_hz)
    t0, t1 = DEVICE_START_US, DEVICE_START_US + int(seconds * 1e6)
    ev = np.empty(n, EVENT_DTYPE)
    ev["t"] = np.sort(rng.integers(t0, t1, n))
    ev["x"] = rng.integers(0, 346, n)
    ev["y"] = rng.integers(0, 260, n)
    ev["p"] = rng.integers(0, 2, n)
    frame_t = np.arange(t0 + FRAME_PERIOD_US, t1, FRAME_PERIOD_US, dtype=np.int64)
    frames = (300 * (np.arange(len(frame_t)) + 1)).astype(np.uint16)[:, None, None] * np.ones((1, 260, 346), np.uint16)
    host = CLOCK.to_host(np.arange(t0 - 500_000, t1 + 500_000, 100_000, dtype=np.int64))
    speed = np.full(len(host), 50.0)
    if slow_from_s is not None:
        speed[host >= HOST_ZERO + slow_from_s * 1e6] = 10.0
    values = {"steering_wheel_angle": steering_at(host), "vehicle_speed": speed}
    return write_recording(
        path,
        ev,
        frames=frames,
        frame_times=frame_t,
        clock=CLOCK,
        seed=seed,
        signals={name: run_out(host, values[name]) for name in signals},
    )


def write_dataset(root: Path, n: int = 2, **kw) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    files = [write_drive(root / f"rec{i}.hdf5", seed=i, **kw) for i in range(n)]
    subsets = ["day", "night"]
    return write_manifest(root / "manifest.csv", [ManifestEntry(f, subsets[i % 2]) for i, f in enumerate(files)])


def compose_cfg(manifest: Path, cache_dir: Path, *overrides: str):
    """The evsteer-prepare config for a manifest dataset, with short 4 s / 2 s sequences for short recordings."""
    with initialize_config_dir(str(CONF_DIR), version_base="1.3"):
        return compose(
            "prepare",
            overrides=[
                "dataset=manifest",
                f"dataset.manifest={manifest}",
                f"preparation.cache_dir={cache_dir}",
                "preparation.split.train_s=4",
                "preparation.split.test_s=2",
                "preparation.split.val_fraction=0.34",
                *overrides,
            ],
        )


def prepare_config(cfg):
    """``prepare`` with the nodes of a composed evsteer-prepare or evsteer-train config."""
    return prepare(cfg.dataset, cfg.subset.name, cfg.modality, cfg.preparation)


@dataclass(frozen=True)
class SignedCounts(EventCounts):
    """A representation defined outside the package: one channel, ON minus OFF of the scaled counts, on [0, 1]."""

    channels: ClassVar[int] = 1

    def scale(self, stored):
        on_off = super().scale(stored)
        return 0.5 + 0.5 * (on_off[:, :1] - on_off[:, 1:])
