"""The physical claims of each lighting condition, measured as the dataset card measures them, on short drives.

Thresholds come from results/dataset_card.md (8 s probes), loosened for 3 s ones: day_sun loses road to saturation,
night to the APS noise floor, while the events keep the road markings' contrast in every condition.
"""

from __future__ import annotations

import csv

import pytest

from evsteer.data.synthetic import load_condition
from evsteer.data.synthetic.card import COLUMNS, condition_physics, main


@pytest.fixture(scope="module")
def physics():
    return {c: condition_physics(c, seconds=3.0) for c in ("day", "day_sun", "evening", "night")}


def test_day_sun_saturates_the_road_that_day_exposes_well(physics):
    assert physics["day"]["road_saturated"] < 0.001 and physics["day"]["road_below_floor"] < 0.001
    assert physics["day_sun"]["road_saturated"] > 0.02
    assert physics["day_sun"]["exposure_ms"] < 0.5 * physics["day"]["exposure_ms"]  # the sun drives the exposure


def test_night_frames_lose_the_road_to_the_noise_floor_and_blur(physics):
    night, day, evening = physics["night"], physics["day"], physics["evening"]
    assert night["road_below_floor"] > 0.1
    assert night["marking_contrast_frames"] < 0.25 * day["marking_contrast_frames"]
    cap_ms = 0.9 * 1e3 / load_condition("night").aps.fps  # exposure capped by the frame period
    assert night["exposure_ms"] == pytest.approx(cap_ms)
    assert night["blur_px"] > 10 * day["blur_px"]
    assert night["marking_contrast_frames"] < evening["marking_contrast_frames"] < day["marking_contrast_frames"]


def test_events_keep_the_marking_contrast_in_every_condition(physics):
    day = physics["day"]["marking_contrast_events"]
    assert day > 3  # a passing marking makes several events per pixel
    for condition in ("day_sun", "evening", "night"):
        assert physics[condition]["marking_contrast_events"] > 0.5 * day


def test_card_command_writes_every_measure_per_subset(tmp_path):
    main(["dataset.size=smoke", "--out", str(tmp_path), "--probe-seconds", "2"])
    with open(tmp_path / "dataset_card.csv", newline="") as f:
        rows = {r["subset"]: r for r in csv.DictReader(f)}
    assert set(rows) == {"day", "day_sun", "evening", "night"}
    assert all(float(rows[s]["minutes"]) == pytest.approx(0.1) for s in rows)  # one 6 s recording each
    assert all(int(rows[s]["train_windows"]) > 0 for s in rows)
    text = (tmp_path / "dataset_card.md").read_text()
    assert all(header in text for _, header, _ in COLUMNS) and "size `smoke`" in text
