"""Other vehicles: where they drive, that they hide the road behind them, and that they make events of their own."""

from __future__ import annotations

import numpy as np

from evsteer.data.ddd17 import Recording
from evsteer.data.synthetic import generate_recording, load_condition
from evsteer.data.synthetic.render import Renderer
from evsteer.data.synthetic.road import OBJECT_KINDS, make_road
from evsteer.data.synthetic.traffic import Billboards, make_traffic
from evsteer.data.synthetic.vehicle import drive


def drive_with_traffic(scene: str, seconds: float = 60.0, seed: int = 2):
    rng = np.random.default_rng(seed)
    road = make_road(2500, [scene], rng)
    traj = drive(road, seconds, rng)
    return road, traj, make_traffic(road, traj, seconds, rng)


def test_car_ahead_keeps_to_our_lane_ahead_of_us_and_oncoming_cars_come_toward_us():
    road, traj, traffic = drive_with_traffic("rural")
    ahead = OBJECT_KINDS.index("car_ahead")
    assert traffic.lead_gap.min() >= 7.0  # never closer than standing behind it
    assert (traffic.lead_gap < 60).mean() > 0.2 and (traffic.lead_gap > 200).mean() > 0.05  # comes and goes
    seen = closer = 0
    for t in np.arange(1.0, 59.0, 0.5):
        boards = traffic.at(t)
        assert boards.kind[0] == ahead
        here = traj.at(t)
        assert np.hypot(boards.x[0] - here["x"], boards.y[0] - here["y"]) >= 6.0
        i = road.index(traj.station[int(t * 100)] + traffic.lead_gap[int(t * 100)])
        lane_of_lead = (boards.y[0] - road.y[i]) * np.cos(road.theta[i]) - (boards.x[0] - road.x[i]) * np.sin(
            road.theta[i]
        )
        assert abs(lane_of_lead - road.lane[i]) < 0.5  # in our lane
        later = traffic.at(t + 0.1)
        for x, y in zip(boards.x[1:], boards.y[1:]):
            seen += 1
            moved = np.hypot(later.x[1:] - x, later.y[1:] - y)
            if len(moved) and moved.min() < 5.0:  # the same car 0.1 s later, nearer to us
                j = moved.argmin() + 1
                closer += np.hypot(later.x[j] - here["x"], later.y[j] - here["y"]) < np.hypot(
                    x - here["x"], y - here["y"]
                )
    assert closer > 0.9 * seen
    assert seen > 10
    _, _, highway = drive_with_traffic("highway")
    assert len(highway.oncoming_s0) == 0  # a divided carriageway: nobody comes the other way


def test_no_traffic_when_disabled():
    rng = np.random.default_rng(2)
    road = make_road(2500, ["rural"], rng)
    traj = drive(road, 30.0, rng)
    traffic = make_traffic(road, traj, 30.0, rng, enabled=False)
    assert len(traffic.oncoming_s0) == 0 and traffic.lead_gap.min() > 200


def test_a_car_ahead_hides_the_road_behind_it():
    rng = np.random.default_rng(1)
    road = make_road(800, ["highway"], rng)
    renderer = Renderer(road, load_condition("day").light, rng)
    pose = (float(road.x[40]), float(road.y[40]) - road.lane_width / 2, float(road.theta[40]), float(road.s[40]))
    x, y = road.offset_point(np.array([road.s[40] + 15.0]), -road.lane_width / 2)
    car = Billboards(
        x, y, np.array([1.8]), np.array([1.5]), np.array([0.5]), np.array([OBJECT_KINDS.index("car_ahead")])
    )
    empty, road_empty = renderer.render(*pose, road_mask=True)
    with_car, road_with_car = renderer.render(*pose, traffic=car, road_mask=True)
    changed = np.abs(with_car - empty) > 1e-4
    rows, cols = np.nonzero(changed)
    assert 500 < changed.sum() < 5000  # a car's rear 15 m ahead: ~30 x 35 pixels
    assert abs(cols.mean() - 173) < 25  # straight ahead
    hidden = road_empty & ~road_with_car
    assert hidden.sum() > 200 and not (road_with_car & ~road_empty).any()
    assert changed[hidden].all()


def test_passing_cars_make_events_while_we_stand_still(tmp_path):
    def events(traffic):
        path = generate_recording(
            tmp_path / f"{traffic}.hdf5", "day", 4.0, 3, speed_kmh=0.0, scenes=["urban"], traffic=traffic
        )
        with Recording(path) as rec:
            return rec.events()

    quiet, busy = events(False), events(True)
    assert len(busy) > 3 * len(quiet) + 10_000
