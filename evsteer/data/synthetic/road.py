"""The road a synthetic recording drives on: centre line from curvature segments, stops, roadside objects.

Everything is sampled along the arc length ``s`` every ``DS`` metres, so later stages look things up by index.
Curvature ``k`` is positive for left turns (counter-clockwise), heading ``theta`` is counter-clockwise from +X.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DS = 0.5  # m between centre-line samples

# scene type -> (cruise speed km/h, radius range m of curves, straight length range m, share of the road in curves,
#                mean distance between stops m or 0 for none, object spacing m, building share)
SCENE_TYPES = {
    "urban": (45.0, (20.0, 90.0), (40.0, 160.0), 0.45, 350.0, 14.0, 0.5),
    "rural": (75.0, (80.0, 300.0), (80.0, 300.0), 0.5, 0.0, 18.0, 0.1),
    "highway": (110.0, (400.0, 1200.0), (200.0, 700.0), 0.5, 0.0, 30.0, 0.0),
}

OBJECT_KINDS = ("pole", "tree", "building", "sign", "lamp")


@dataclass
class Road:
    """Centre line samples plus what stands along it (object arrays share one index)."""

    s: np.ndarray  # (n,) m
    x: np.ndarray  # (n,) world m
    y: np.ndarray
    theta: np.ndarray  # heading, rad
    k: np.ndarray  # curvature 1/m, + = left
    cruise_kmh: np.ndarray  # (n,) cruise speed by scene type of the stretch
    stops: np.ndarray  # (m,) arc lengths of full stops (traffic lights)
    lane_width: float
    obj_s: np.ndarray  # (p,) arc length of each roadside object
    obj_lat: np.ndarray  # lateral offset, + = left of the centre line, m
    obj_width: np.ndarray  # m
    obj_height: np.ndarray  # m
    obj_albedo: np.ndarray
    obj_kind: np.ndarray  # index into OBJECT_KINDS
    obj_x: np.ndarray  # world position
    obj_y: np.ndarray

    def index(self, s: float | np.ndarray) -> np.ndarray:
        return np.clip(np.rint(np.asarray(s) / DS).astype(np.int64), 0, len(self.s) - 1)


def check_scenes(scenes: list[str], source: str = "scenes") -> None:
    """ValueError unless ``scenes`` is a non-empty list of known scene types."""
    if not scenes:
        raise ValueError(f"{source}: no scene type given")
    for scene in scenes:
        if scene not in SCENE_TYPES:
            raise ValueError(f"{source}: unknown scene type '{scene}' (choose from {', '.join(SCENE_TYPES)})")


def _curvature_profile(length: float, scene: str, rng: np.random.Generator) -> np.ndarray:
    """Curvature per sample: straights, then clothoid in, arc, clothoid out, alternating sides at random."""
    _, radii, straights, curve_share, *_ = SCENE_TYPES[scene]
    n = int(length / DS) + 1
    k = np.zeros(n)
    i = int(rng.uniform(*straights) / DS * 0.5)  # start on a straight so recordings begin well-behaved
    while i < n:
        if rng.random() < curve_share:
            radius = np.exp(rng.uniform(np.log(radii[0]), np.log(radii[1])))
            sign = rng.choice([-1.0, 1.0])
            turn = rng.uniform(0.35, 1.6)  # rad of heading change: bends to right-angle turns
            arc = max(radius * turn, 10.0)
            ramp = min(0.3 * arc, 30.0 + radius * 0.05)
            shape = np.concatenate(
                [np.linspace(0, 1, int(ramp / DS)), np.ones(int(arc / DS)), np.linspace(1, 0, int(ramp / DS))]
            )
            seg = sign * shape / radius
        else:
            seg = np.zeros(int(rng.uniform(*straights) / DS))
        k[i : i + len(seg)] = seg[: n - i]
        i += len(seg)
    return k


def make_road(
    length: float, scenes: list[str], rng: np.random.Generator, lane_width: float = 3.5, lamp_spacing: float = 0.0
) -> Road:
    """A road of ``length`` metres through the given scene types, in order, each stretch in proportion to its cruise
    speed (so a drive spends about equal time in each).

    ``lamp_spacing`` > 0 adds street lamps every that many metres (alternating sides) on urban stretches.
    """
    check_scenes(scenes)
    n = int(length / DS) + 1
    speeds = np.array([SCENE_TYPES[scene][0] for scene in scenes])
    bounds = np.rint(np.r_[0, np.cumsum(speeds)] / speeds.sum() * n).astype(int)
    k, cruise = np.zeros(n), np.zeros(n)
    stops, obj = [], []
    for scene, a, b in zip(scenes, bounds[:-1], bounds[1:], strict=True):
        v_kmh, _, _, _, stop_gap, spacing, building_share = SCENE_TYPES[scene]
        k[a:b] = _curvature_profile((b - a) * DS, scene, rng)[: b - a]
        cruise[a:b] = v_kmh
        if stop_gap:
            s = a * DS + rng.uniform(0.4, 1.0) * stop_gap
            while s < b * DS - 30:
                stops.append(s)
                s += rng.uniform(0.6, 1.4) * stop_gap
        s = a * DS + rng.uniform(0, spacing)
        while s < b * DS:
            side = rng.choice([-1.0, 1.0])
            if rng.random() < building_share:
                kind, w, h = 2, rng.uniform(6, 20), rng.uniform(6, 18)
                lat = side * (lane_width + rng.uniform(4, 9))
                albedo = rng.uniform(0.2, 0.6)
            elif rng.random() < 0.55:
                kind, w, h = 1, rng.uniform(2, 5), rng.uniform(4, 10)
                lat = side * (lane_width + rng.uniform(3, 12))
                albedo = rng.uniform(0.06, 0.18)
            elif rng.random() < 0.6:
                kind, w, h = 0, 0.25, rng.uniform(3, 7)
                lat = side * (lane_width + rng.uniform(1.5, 4))
                albedo = rng.uniform(0.3, 0.7)
            else:
                kind, w, h = 3, rng.uniform(0.8, 1.6), rng.uniform(2, 3)
                lat = side * (lane_width + rng.uniform(1.5, 3))
                albedo = rng.uniform(0.5, 0.9)
            obj.append((s, lat, w, h, albedo, kind))
            s += spacing * rng.uniform(0.5, 1.5)
        if lamp_spacing > 0 and scene == "urban":
            for j, s in enumerate(np.arange(a * DS + 5, b * DS, lamp_spacing)):
                obj.append((s, (1 if j % 2 else -1) * (lane_width + 1.5), 0.2, 8.0, 0.3, 4))
    theta = np.cumsum(k) * DS
    theta -= theta[0]
    x = np.cumsum(np.cos(theta)) * DS
    y = np.cumsum(np.sin(theta)) * DS
    x -= x[0]
    y -= y[0]
    o = np.array(sorted(obj), float).reshape(-1, 6)
    io = np.clip((o[:, 0] / DS).astype(int), 0, n - 1)
    ox = x[io] - np.sin(theta[io]) * o[:, 1]
    oy = y[io] + np.cos(theta[io]) * o[:, 1]
    return Road(
        s=np.arange(n) * DS,
        x=x,
        y=y,
        theta=theta,
        k=k,
        cruise_kmh=cruise,
        stops=np.array(stops),
        lane_width=lane_width,
        obj_s=o[:, 0],
        obj_lat=o[:, 1],
        obj_width=o[:, 2],
        obj_height=o[:, 3],
        obj_albedo=o[:, 4],
        obj_kind=o[:, 5].astype(np.int64),
        obj_x=ox,
        obj_y=oy,
    )
