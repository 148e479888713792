"""The road a synthetic recording drives on: centre line from curvature segments, stops, roadside objects.

Everything is sampled along the arc length ``s`` every ``DS`` metres, so later stages look things up by index.
Curvature ``k`` is positive for left turns (counter-clockwise), heading ``theta`` is counter-clockwise from +X.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DS = 0.5  # m between centre-line samples


@dataclass(frozen=True)
class SceneType:
    """How one kind of road looks and is driven (lengths in m, speeds in km/h)."""

    cruise_kmh: float
    radius: tuple[float, float]  # radius range of the curves (log-uniform)
    turn_rad: tuple[float, float]  # heading change of one curve
    straight: tuple[float, float]  # length range of the straights between curves
    curve_share: float  # chance that the next stretch is a curve rather than a straight
    junction_share: float  # share of the curves that are right-angle turns at a junction (radius 9-16 m)
    stop_gap: float  # mean distance between full stops (traffic lights), 0 for none
    lane_change_gap: float  # mean distance between lane changes (both lanes one way), 0 for none
    oncoming_gap: float  # mean distance between oncoming cars in the other lane, 0 for none
    lead_share: float  # share of the time a car drives ahead in our lane
    object_spacing: float  # mean distance between roadside objects on each side
    building_share: float  # of the roadside objects
    parked_share: float  # of the roadside objects: parked cars at the kerb
    fence_share: float  # of the roadside objects: runs of fence panels


SCENE_TYPES = {
    "urban": SceneType(
        45.0, (20.0, 90.0), (0.35, 1.6), (30.0, 120.0), 0.5, 0.5, 350.0, 0.0, 60.0, 0.6, 7.0, 0.5, 0.25, 0.05
    ),
    # continuous bends: the steering varies all the time, not only at junctions
    "rural": SceneType(
        70.0, (50.0, 400.0), (0.25, 1.3), (0.0, 60.0), 0.85, 0.0, 0.0, 0.0, 120.0, 0.5, 9.0, 0.1, 0.0, 0.25
    ),
    "highway": SceneType(
        105.0, (400.0, 1200.0), (0.1, 0.6), (150.0, 500.0), 0.6, 0.0, 0.0, 500.0, 0.0, 0.7, 16.0, 0.0, 0.0, 0.3
    ),
}

# what a billboard can be: roadside objects (parked cars among them), then the moving traffic
OBJECT_KINDS = ("pole", "tree", "building", "sign", "lamp", "fence", "car", "car_ahead", "car_oncoming")
LANE_CHANGE = 90.0  # m over which a lane change moves the car across one lane


@dataclass
class Road:
    """Centre line samples plus what stands along it (object arrays share one index)."""

    s: np.ndarray  # (n,) m
    x: np.ndarray  # (n,) world m
    y: np.ndarray
    theta: np.ndarray  # heading, rad
    k: np.ndarray  # curvature 1/m, + = left
    cruise_kmh: np.ndarray  # (n,) cruise speed by scene type of the stretch
    lane: np.ndarray  # (n,) lateral offset the driver keeps, + = left of the centre line (lane changes move it)
    oncoming_gap: np.ndarray  # (n,) mean spacing of oncoming cars on the stretch, 0 for none
    lead_share: np.ndarray  # (n,) share of the time a car drives ahead on the stretch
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
        """The nearest sample to each arc length, clamped to the road (``np.clip``'s wrapper took half the time)."""
        return np.minimum(np.maximum(np.rint(np.asarray(s) / DS).astype(np.int64), 0), len(self.s) - 1)

    def offset_point(self, s: np.ndarray, lat: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """World (x, y) of the points ``lat`` m left of the centre line at arc lengths ``s``."""
        i = self.index(s)
        return self.x[i] - np.sin(self.theta[i]) * lat, self.y[i] + np.cos(self.theta[i]) * lat


def check_scenes(scenes: list[str], source: str = "scenes") -> None:
    """ValueError unless ``scenes`` is a non-empty list of known scene types."""
    if not scenes:
        raise ValueError(f"{source}: no scene type given")
    for scene in scenes:
        if scene not in SCENE_TYPES:
            raise ValueError(f"{source}: unknown scene type '{scene}' (choose from {', '.join(SCENE_TYPES)})")


def _curvature_profile(length: float, scene: SceneType, rng: np.random.Generator) -> np.ndarray:
    """Curvature per sample: straights and curves (clothoid in, arc, clothoid out) at random, junction turns
    sharp and right-angled. Each curve turns back toward the initial heading more often than away from it, so the
    road meanders on instead of closing on itself (where it would run through its own roadside objects)."""
    n = int(length / DS) + 1
    k = np.zeros(n)
    heading = 0.0
    i = int(rng.uniform(20.0, 60.0) / DS)  # start on a straight so recordings begin well-behaved
    while i < n:
        if rng.random() < scene.curve_share:
            if rng.random() < scene.junction_share:
                radius, turn = rng.uniform(9.0, 16.0), np.pi / 2
            else:
                radius = np.exp(rng.uniform(np.log(scene.radius[0]), np.log(scene.radius[1])))
                turn = rng.uniform(*scene.turn_rad)
            arc = max(radius * turn, 6.0)
            ramp = min(0.3 * arc, 30.0 + radius * 0.05)
            shape = np.concatenate(
                [np.linspace(0, 1, int(ramp / DS)), np.ones(int(arc / DS)), np.linspace(1, 0, int(ramp / DS))]
            )
            left = rng.random() < 1 / (1 + np.exp(2.0 * heading))
            seg = (1.0 if left else -1.0) * shape / radius
            heading += float(seg.sum()) * DS
        else:
            seg = np.zeros(max(int(rng.uniform(*scene.straight) / DS), 1))
        k[i : i + len(seg)] = seg[: n - i]
        i += len(seg)
    return k


def _lane_profile(n: int, scene: SceneType, lane_width: float, rng: np.random.Generator) -> np.ndarray:
    """The driver's lateral offset per sample: the right lane, or on a one-way carriageway changes between the two
    lanes (a smooth S over ``LANE_CHANGE`` m) every ``lane_change_gap`` m or so."""
    right, left = -lane_width / 2, lane_width / 2
    lane = np.full(n, right)
    if not scene.lane_change_gap:
        return lane
    i, current = int(rng.uniform(0.3, 1.0) * scene.lane_change_gap / DS), right
    ramp = int(LANE_CHANGE / DS)
    while i < n:
        target = left if current == right else right
        shape = current + (target - current) * (1 - np.cos(np.linspace(0, np.pi, ramp))) / 2
        lane[i : i + ramp] = shape[: n - i]
        lane[i + ramp :] = target
        current = target
        i += ramp + int(rng.uniform(0.4, 1.6) * scene.lane_change_gap / DS)
    return lane


def _roadside(a: int, b: int, scene: SceneType, lane_width: float, rng: np.random.Generator) -> list[tuple]:
    """Objects (s, lat, width, height, albedo, kind) along samples [a, b): buildings, trees, poles, signs, parked
    cars and runs of fence panels, each side on its own."""
    out = []
    for side in (-1.0, 1.0):
        s = a * DS + rng.uniform(0, scene.object_spacing)
        while s < b * DS:
            pick = rng.random()
            step = scene.object_spacing * rng.uniform(0.5, 1.5)
            if pick < scene.parked_share:
                kind, w, h, lat = 6, rng.uniform(1.7, 1.9), rng.uniform(1.4, 1.7), lane_width + 1.1
                albedo, step = rng.uniform(0.05, 0.7), rng.uniform(5.0, 9.0)
            elif pick < scene.parked_share + scene.fence_share:
                run = int(rng.integers(4, 12))
                for j in range(run):
                    out.append((s + 2.5 * j, side * (lane_width + 1.4), 2.5, 1.1, 0.35 + 0.1 * (j % 2), 5))
                s += 2.5 * run + step
                continue
            elif pick < scene.parked_share + scene.fence_share + scene.building_share:
                kind, w, h, lat = 2, rng.uniform(6, 20), rng.uniform(6, 18), lane_width + rng.uniform(4, 9)
                albedo = rng.uniform(0.2, 0.6)
            else:
                pick = rng.random()
                if pick < 0.55:
                    kind, w, h, lat = 1, rng.uniform(2, 5), rng.uniform(4, 10), lane_width + rng.uniform(3, 12)
                    albedo = rng.uniform(0.06, 0.18)
                elif pick < 0.85:
                    kind, w, h, lat = 0, 0.25, rng.uniform(3, 7), lane_width + rng.uniform(1.5, 4)
                    albedo = rng.uniform(0.3, 0.7)
                else:
                    kind, w, h, lat = 3, rng.uniform(0.8, 1.6), rng.uniform(2, 3), lane_width + rng.uniform(1.5, 3)
                    albedo = rng.uniform(0.5, 0.9)
            out.append((s, side * lat, w, h, albedo, kind))
            s += step
    return out


def make_road(
    length: float, scenes: list[str], rng: np.random.Generator, lane_width: float = 3.5, lamp_spacing: float = 0.0
) -> Road:
    """A road of ``length`` metres through the given scene types, in order, each stretch in proportion to its cruise
    speed (so a drive spends about equal time in each).

    ``lamp_spacing`` > 0 adds street lamps every that many metres (alternating sides) on urban stretches.
    """
    check_scenes(scenes)
    n = int(length / DS) + 1
    types = [SCENE_TYPES[scene] for scene in scenes]
    speeds = np.array([t.cruise_kmh for t in types])
    bounds = np.rint(np.r_[0, np.cumsum(speeds)] / speeds.sum() * n).astype(int)
    k, cruise, lane, oncoming, lead = (np.zeros(n) for _ in range(5))
    stops, obj = [], []
    for name, scene, a, b in zip(scenes, types, bounds[:-1], bounds[1:], strict=True):
        k[a:b] = _curvature_profile((b - a) * DS, scene, rng)[: b - a]
        lane[a:b] = _lane_profile(b - a, scene, lane_width, rng)
        cruise[a:b], oncoming[a:b], lead[a:b] = scene.cruise_kmh, scene.oncoming_gap, scene.lead_share
        if scene.stop_gap:
            s = a * DS + rng.uniform(0.4, 1.0) * scene.stop_gap
            while s < b * DS - 30:
                stops.append(s)
                s += rng.uniform(0.6, 1.4) * scene.stop_gap
        obj += _roadside(a, b, scene, lane_width, rng)
        if lamp_spacing > 0 and name == "urban":
            for j, s in enumerate(np.arange(a * DS + 5, b * DS, lamp_spacing)):
                obj.append((s, (1 if j % 2 else -1) * (lane_width + 1.5), 0.2, 8.0, 0.3, 4))
    theta = np.cumsum(k) * DS
    theta -= theta[0]
    x = np.cumsum(np.cos(theta)) * DS
    y = np.cumsum(np.sin(theta)) * DS
    x -= x[0]
    y -= y[0]
    o = np.array(sorted(obj), float).reshape(-1, 6)
    road = Road(
        s=np.arange(n) * DS,
        x=x,
        y=y,
        theta=theta,
        k=k,
        cruise_kmh=cruise,
        lane=lane,
        oncoming_gap=oncoming,
        lead_share=lead,
        stops=np.array(stops),
        lane_width=lane_width,
        obj_s=o[:, 0],
        obj_lat=o[:, 1],
        obj_width=o[:, 2],
        obj_height=o[:, 3],
        obj_albedo=o[:, 4],
        obj_kind=o[:, 5].astype(np.int64),
        obj_x=np.zeros(len(o)),
        obj_y=np.zeros(len(o)),
    )
    road.obj_x, road.obj_y = road.offset_point(road.obj_s, road.obj_lat)
    return road
