"""Other vehicles: a car ahead in our lane and oncoming cars in the other one, as billboards that move over time.

Both make events of their own and occlude the road behind them, as real traffic does. The car ahead keeps a
time gap to ours that drifts slowly (it closes up at stops, falls back and drives off out of sight on some
stretches); oncoming cars drive at about the stretch's cruise speed on the left lane of two-way roads.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evsteer.data.synthetic.road import OBJECT_KINDS, Road
from evsteer.data.synthetic.vehicle import SIM_HZ, Trajectory

CAR_WIDTH, CAR_HEIGHT = (1.7, 1.9), (1.35, 1.6)  # m ranges
MIN_GAP = 7.0  # m, bumper to bumper standing behind the car ahead
AWAY = 300.0  # m the car ahead falls back to when it drives off (out of the camera's range)


@dataclass
class Billboards:
    """Camera-facing rectangles standing on the ground: world position of the bottom centre, size, albedo, kind."""

    x: np.ndarray
    y: np.ndarray
    width: np.ndarray
    height: np.ndarray
    albedo: np.ndarray
    kind: np.ndarray  # index into OBJECT_KINDS

    @classmethod
    def empty(cls) -> Billboards:
        return cls(*(np.zeros(0) for _ in range(5)), np.zeros(0, np.int64))


@dataclass
class Traffic:
    """The other vehicles of one drive; ``at(t)`` places them at time ``t`` (s)."""

    road: Road
    traj: Trajectory
    lead_gap: np.ndarray  # (n,) on traj.t: distance of the car ahead in front of ours along the road, m
    lead_size: tuple[float, float, float]  # width, height, albedo
    oncoming_s0: np.ndarray  # (m,) arc length of each oncoming car at t = 0
    oncoming_speed: np.ndarray  # m/s
    oncoming_size: np.ndarray  # (m, 3) width, height, albedo

    def at(self, t: float) -> Billboards:
        road = self.road
        station = float(np.interp(t, self.traj.t, self.traj.station))
        gap = float(np.interp(t, self.traj.t, self.lead_gap))
        s_on = self.oncoming_s0 - self.oncoming_speed * t
        near = (s_on > station) & (s_on < station + 200.0) & (road.oncoming_gap[road.index(s_on)] > 0)
        n_near = int(near.sum())
        s = np.concatenate(([station + gap], s_on[near]))
        lat = np.concatenate(([road.lane[road.index(station + gap)]], np.full(n_near, road.lane_width / 2)))
        x, y = road.offset_point(s, lat)
        size = np.concatenate((np.array(self.lead_size)[None], self.oncoming_size[near]))
        ahead, oncoming = OBJECT_KINDS.index("car_ahead"), OBJECT_KINDS.index("car_oncoming")
        kinds = np.concatenate(([ahead], np.full(n_near, oncoming)))
        return Billboards(x, y, size[:, 0], size[:, 1], size[:, 2], kinds.astype(np.int64))


def _car_sizes(n: int, rng: np.random.Generator) -> np.ndarray:
    return np.column_stack([rng.uniform(*CAR_WIDTH, n), rng.uniform(*CAR_HEIGHT, n), rng.uniform(0.04, 0.7, n)])


def make_traffic(
    road: Road, traj: Trajectory, seconds: float, rng: np.random.Generator, enabled: bool = True
) -> Traffic:
    """Traffic for a drive of ``seconds`` along ``road`` by ``traj``, following each stretch's scene type; none at
    all unless ``enabled``."""
    n = len(traj.t)
    # presence of the car ahead: a slow random switch with the stretch's share, smoothed over ~6 s
    share = road.lead_share[road.index(traj.station)] * enabled
    switch, on, j = np.zeros(n), rng.random() < share[0], 0
    while j < n:
        length = int(rng.exponential(25.0) * SIM_HZ) + 1
        switch[j : j + length] = on
        on = rng.random() < share[min(j + length, n - 1)]
        j += length
    kernel = np.hanning(min(int(6 * SIM_HZ), n) | 1)
    present = np.convolve(switch, kernel / kernel.sum(), mode="same")
    headway = rng.uniform(1.0, 2.5) + 0.5 * np.sin(2 * np.pi * traj.t / rng.uniform(20, 40) + rng.uniform(0, 6.3))
    lead_gap = MIN_GAP + headway * traj.v + (1 - present) * AWAY
    # oncoming cars: Poisson along the road ahead of where each will meet us
    reach = road.s[-1] + 30.0 * seconds
    gap = float(road.oncoming_gap[road.oncoming_gap > 0].mean()) if road.oncoming_gap.any() else 0.0
    count = int(rng.poisson(reach / gap)) if gap and enabled else 0
    s0 = np.sort(rng.uniform(0, reach, count))
    speed = road.cruise_kmh[road.index(np.minimum(s0, road.s[-1]))] / 3.6 * rng.uniform(0.8, 1.1, count)
    return Traffic(
        road=road,
        traj=traj,
        lead_gap=lead_gap,
        lead_size=tuple(_car_sizes(1, rng)[0]),
        oncoming_s0=s0,
        oncoming_speed=speed,
        oncoming_size=_car_sizes(count, rng),
    )
