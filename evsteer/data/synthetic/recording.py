"""One synthetic recording: road, drive, traffic, renders, APS frames, DVS events and CAN signals, written atomically.

Renders happen at a rate chosen from the known motion (faster when the car moves faster), the DVS
interpolates the log intensity linearly between renders, and the APS integrates the same piecewise-linear
irradiance over each exposure window, so both sensors see one scene.
"""

from __future__ import annotations

import math
import os
import sys
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit
from tqdm import tqdm

from evsteer.common import LOG_BAR_INTERVAL_S, atomic_path
from evsteer.data.ddd17 import EVENT_DTYPE, ClockModel, write_recording
from evsteer.data.synthetic.aps import ApsSensor, window_weights
from evsteer.data.synthetic.config import Condition, load_condition
from evsteer.data.synthetic.dvs import DvsSensor
from evsteer.data.synthetic.render import HEIGHT, WIDTH, Renderer
from evsteer.data.synthetic.road import SCENE_TYPES, check_scenes, make_road
from evsteer.data.synthetic.signals import vehicle_signals
from evsteer.data.synthetic.traffic import Traffic, make_traffic
from evsteer.data.synthetic.vehicle import body_pitch, drive

UNIX_START = 1_490_000_000  # recording of seed s starts at this + 1000 s (Unix seconds)
MAX_SEED = 1_000_000
Z_MARGIN = 400.0  # m of road beyond the end of the drive (the camera sees ~250 m ahead)
BAR = "{desc} {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s [{elapsed}<{remaining}]"
CHUNK_S = 1.0  # events are time-sorted and handed to the writer in chunks of this many seconds


@dataclass(frozen=True)
class ObservedFrame:
    """One APS frame with what made it: the irradiance averaged over its exposure, where the road surface is in
    view at mid-exposure, the exposure (µs) and the sensor (for its constants)."""

    frame: np.ndarray
    irradiance: np.ndarray
    road: np.ndarray
    exposure_us: float
    aps: ApsSensor


FrameObserver = Callable[[ObservedFrame], None]


def recording_name(seed: int) -> str:
    """``rec<unix seconds>.hdf5``: distinct for distinct seeds, fixed per seed."""
    return f"rec{UNIX_START + 1000 * seed}.hdf5"


def _check_args(condition, seconds, seed) -> None:
    if not isinstance(seconds, int | float) or not math.isfinite(seconds) or seconds <= 0:
        raise ValueError(f"seconds must be a positive number of seconds, got {seconds!r}")
    if not isinstance(seed, int | np.integer) or not 0 <= seed < MAX_SEED:
        raise ValueError(f"seed must be an integer in [0, {MAX_SEED}), got {seed!r}")
    if not isinstance(condition, str | Mapping | Condition):
        raise ValueError(f"condition must be a name, a mapping or a Condition, got {type(condition).__name__}")


def generate_recording(
    path: str | os.PathLike,
    condition: str | Mapping | Condition,
    seconds: float,
    seed: int,
    *,
    speed_kmh: float | None = None,
    texture: float | None = None,
    scenes: list[str] | None = None,
    traffic: bool = True,
    observe: FrameObserver | None = None,
    render_hz_min: float = 30.0,
    render_hz_per_mps: float = 5.0,
    render_hz_max: float = 160.0,
    progress: bool = False,
    position: int = 0,
) -> Path:
    """Write one raw DDD17-layout recording of ``seconds`` under ``condition`` and return its path.

    ``path`` is the file, or an existing folder to write ``recording_name(seed)`` into. ``condition`` is a name
    (day, day_sun, evening, night), a mapping of condition parameters (``base: <name>`` plus overrides) or a
    ``Condition``.
    ``speed_kmh`` drives at a fixed speed without stops; ``texture`` and ``scenes`` override the condition's scene;
    ``traffic=False`` leaves out the other vehicles (a scene that moves only with our car). ``observe`` is called
    for every APS frame with what made it (see ``FrameObserver``), to measure the sensors on the road.
    Renders happen at clip(render_hz_min + render_hz_per_mps * speed, ..., render_hz_max) Hz.
    """
    _check_args(condition, seconds, seed)
    cond = load_condition(condition)
    scene_types = list(scenes) if scenes is not None else list(cond.scene.scenes)
    check_scenes(scene_types)
    path = Path(path)
    if path.is_dir():
        path = path / recording_name(int(seed))
    rng = np.random.default_rng([int(seed), 0x5EED])
    rngs = rng.spawn(8)
    order = rngs[0].permutation(len(scene_types))
    chosen = [scene_types[i] for i in order[: max(1, min(len(order), math.ceil(seconds / 60)))]]
    v_mean = np.mean([SCENE_TYPES[s].cruise_kmh for s in chosen]) / 3.6 if speed_kmh is None else speed_kmh / 3.6
    road = make_road(v_mean * seconds * 1.1 + Z_MARGIN, chosen, rngs[1], cond.scene.lane_width, cond.light.lamp_spacing)
    traj = drive(road, seconds, rngs[2], speed_kmh=speed_kmh)
    pitch = body_pitch(traj.t, traj.v, rngs[6], cond.scene.pitch_std_deg, cond.scene.pitch_hz)
    renderer = Renderer(road, cond.light, rngs[3], texture=cond.scene.texture if texture is None else texture)
    others = make_traffic(road, traj, seconds, rngs[7], enabled=traffic)

    device_start = int(rngs[0].integers(5_000_000, 500_000_000))
    unix_us = (UNIX_START + 1000 * int(seed)) * 1_000_000
    clock = ClockModel(offset_us=unix_us - device_start)
    events, frames, frame_times = _simulate(
        cond,
        renderer,
        traj,
        others,
        pitch,
        seconds,
        device_start,
        rngs[4],
        rngs[5],
        (render_hz_min, render_hz_per_mps, render_hz_max),
        observe,
        tqdm(
            total=int(round(seconds * 1e6)),  # simulated µs, shown in s: whole steps add up to the total exactly
            unit_scale=1e-6,
            desc=path.name,
            position=position,
            leave=False,
            disable=not progress,
            mininterval=0.1 if sys.stderr.isatty() else LOG_BAR_INTERVAL_S,
            bar_format=BAR,
        ),
    )
    signals = vehicle_signals(traj, seconds, device_start, clock, cond.light.headlights > 0, rngs[0])
    with atomic_path(path) as tmp:
        write_recording(
            tmp, events, frames=frames, frame_times=frame_times, signals=signals, clock=clock, seed=int(seed)
        )
    return path


def _simulate(
    cond,
    renderer: Renderer,
    traj,
    traffic: Traffic,
    pitch: np.ndarray,
    seconds: float,
    device_start: int,
    aps_rng,
    dvs_rng,
    render_rate,
    observe: FrameObserver | None,
    bar,
):
    """Run renderer, DVS and APS over the drive; returns (event chunks, frames, (N, 4) frame times)."""
    hz_min, hz_per_mps, hz_max = render_rate
    end_us = int(round(seconds * 1e6))

    def pose(t_us: int) -> tuple:
        s = traj.at(t_us * 1e-6)
        at = (float(s["x"]), float(s["y"]), float(s["psi"]), float(s["station"]))
        return *at, float(np.interp(t_us * 1e-6, traj.t, pitch)), traffic.at(t_us * 1e-6)

    def render(t_us: int) -> np.ndarray:
        return renderer.render(*pose(t_us))

    image = render(0)
    dvs = DvsSensor(cond.dvs, dvs_rng, image, device_start)
    aps = ApsSensor(cond.aps, aps_rng)
    aps.start_exposure(image)
    period = aps.period_us
    history = deque([(0, image)])
    next_frame = period
    frames, frame_times, chunks, pending = [], [], [], []
    chunk_end = CHUNK_S * 1e6
    t = 0
    with bar:
        while t < end_us:
            speed = float(np.interp(t * 1e-6, traj.t, traj.v))
            step = int(round(1e6 / min(max(hz_min + hz_per_mps * speed, hz_min), hz_max)))
            t1 = min(t + step, end_us)
            image = render(t1)
            pending.append(_time_sorted(dvs.step(image, device_start + t1)))
            history.append((t1, image))
            while next_frame <= t1:
                start = next_frame - aps.exposure_us
                times = np.array([h[0] for h in history], np.float64)
                weights = window_weights(times, start, next_frame)
                mean = np.empty(history[0][1].shape)
                for k, i in enumerate(np.flatnonzero(weights > 0)):
                    _add_weighted(mean, weights[i], history[i][1], k == 0)
                lo, hi = device_start + round(start), device_start + round(next_frame)
                frame_times.append((lo, hi, lo, hi))
                exposure_us = aps.exposure_us
                frames.append(aps.read(mean.astype(np.float32)))
                if observe is not None:
                    t_mid = round(next_frame - exposure_us / 2)
                    _, road = renderer.render(*pose(t_mid), road_mask=True)
                    observe(ObservedFrame(frames[-1], mean, road, exposure_us, aps))
                next_frame += period
            while len(history) > 2 and history[1][0] <= next_frame - period:
                history.popleft()
            if t1 >= chunk_end or t1 >= end_us:
                chunk = np.concatenate(pending) if pending else np.zeros(0, EVENT_DTYPE)
                if not _in_time_order(chunk):  # the steps' events overlap in time (they do not: each ends at t1)
                    chunk = chunk[np.argsort(chunk["t"], kind="stable")]
                chunks.append(chunk)
                pending, chunk_end = [], chunk_end + CHUNK_S * 1e6
            bar.update(t1 - t)
            t = t1
    frames = np.stack(frames) if frames else np.zeros((0, HEIGHT, WIDTH), np.uint16)
    return chunks, frames, np.array(frame_times, np.int64).reshape(-1, 4)


@njit(cache=True, nogil=True)
def _add_weighted(mean, weight, image, first):
    """``mean = 0 + weight * image`` (``first``) or ``mean += weight * image``, in float64: the terms of Python's
    ``sum`` over the NumPy products it replaced, in one pass each."""
    for i in range(image.shape[0]):
        for j in range(image.shape[1]):
            term = weight * np.float64(image[i, j])
            mean[i, j] = 0 + term if first else mean[i, j] + term


@njit(cache=True, nogil=True)
def _time_sorted(events):
    """``events`` stably sorted by time (counting sort over the step's few thousand µs). Steps sorted so and
    concatenated in order are the chunk a stable sort of the concatenation gives, at a tenth of its cost."""
    if len(events) == 0:
        return events.copy()
    t0 = t1 = events[0].t
    for i in range(len(events)):
        t0, t1 = min(t0, events[i].t), max(t1, events[i].t)
    start = np.zeros(t1 - t0 + 2, np.int64)
    for i in range(len(events)):
        start[events[i].t - t0 + 1] += 1
    start = np.cumsum(start)
    out = np.empty_like(events)
    for i in range(len(events)):
        k = events[i].t - t0
        out[start[k]] = events[i]
        start[k] += 1
    return out


@njit(cache=True, nogil=True)
def _in_time_order(events) -> bool:
    """Whether ``events`` are in time order (a chunk of steps each sorted by ``_time_sorted``)."""
    for i in range(1, len(events)):
        if events[i].t < events[i - 1].t:
            return False
    return True
