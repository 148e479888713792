"""evsteer-inspect: the summary a user reads before using a recording, as text and as JSON."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from prepare_helpers import written_counts

from evsteer.cli.inspect import main
from evsteer.data.ddd17 import caer
from evsteer.data.ddd17.example import example_events, write_example_recording

SECONDS, RATE_HZ = 3.0, 100_000
GIVEN = ("steering_wheel_angle", "vehicle_speed")  # the example's signals; the recorder's other groups stay empty


@pytest.fixture(scope="module")
def example(tmp_path_factory):
    return write_example_recording(
        tmp_path_factory.mktemp("rec") / "rec1500000000.hdf5", seconds=SECONDS, rate_hz=RATE_HZ, fps=20.0
    )


def test_json_summary_describes_the_recording(example, capsys):
    assert main([str(example), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    written = written_counts(example)  # the last packets, under one 128-row block, are not in the file
    t_start = (1 << caer.TS_BITS) - int(SECONDS * 5e5)  # the example's events, drawn first from its seed-0 generator
    t = example_events(SECONDS, RATE_HZ, t_start, np.random.default_rng(0))["t"][: written[caer.POLARITY]]
    assert s["events"]["count"] == len(t) > 0.9 * SECONDS * RATE_HZ
    assert s["duration_s"] == pytest.approx((t[-1] - t[0]) / 1e6, abs=0.01)
    assert s["events"]["mean_rate_ev_s"] == pytest.approx(RATE_HZ, rel=0.01)
    assert s["events"]["peak_rate_ev_s"] >= s["events"]["mean_rate_ev_s"] * 0.99
    assert s["frames"]["count"] == written[caer.FRAME] and s["frames"]["rate_hz"] == pytest.approx(20.0, rel=0.01)
    assert s["signals"]["steering_wheel_angle"]["samples"] == 128  # 30 in the 3 s, logged on to one whole block
    assert s["steering_deg"][0] == pytest.approx(-30, abs=1) and s["steering_deg"][1] == pytest.approx(30, abs=1)
    assert s["speed_kmh"] == pytest.approx([30.0, 50.0], abs=0.5)
    assert s["clock_wraps"] == 1
    assert abs(s["clock"]["drift_ppm"] - 20.0) < 60 and s["clock"]["residual_max_us"] < 1_000
    assert s["skipped"]["damaged_packets"] == 0 and s["skipped"]["imu_packets"] > 0
    assert s["rows"]["zero_tail"] > 0


def test_text_summary_has_one_line_per_topic(example, capsys):
    assert main([str(example)]) == 0
    out = capsys.readouterr().out
    for label in ("duration", "events", "frames", "steering", "speed", "clock", "wraps", "skipped", "signals"):
        assert any(line.startswith(label) for line in out.splitlines()), label
    assert f"{written_counts(example)[caer.POLARITY]:,}" in out and "1 clock wrap(s)" in out and "vehicle_speed" in out


def test_empty_signal_groups_fold_into_one_line_and_stay_in_the_json(example, capsys):
    assert main([str(example)]) == 0
    lines = capsys.readouterr().out.splitlines()
    empty = [name for name in sorted(caer.SIGNAL_GROUPS) if name not in GIVEN]
    assert [line.split()[0] for line in lines if " samples " in line] == list(GIVEN)
    assert f"  {len(empty)} empty signal group(s): {', '.join(empty)}" in lines
    assert main([str(example), "--json"]) == 0
    signals = json.loads(capsys.readouterr().out)["signals"]
    assert sorted(signals) == sorted(caer.SIGNAL_GROUPS)
    assert all(signals[name] == {"samples": 0, "min": None, "max": None, "rate_hz": None} for name in empty)


def test_bad_file_prints_one_line_and_exits_2(tmp_path):
    bad = tmp_path / "broken.hdf5"
    bad.write_bytes(b"\x00" * 100)
    proc = subprocess.run([sys.executable, "-m", "evsteer.cli.inspect", str(bad)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "broken.hdf5" in lines[0] and "not an HDF5 file" in lines[0]


def test_write_example_then_inspect(tmp_path, capsys):
    path = tmp_path / "example.hdf5"
    assert main([str(path), "--write-example", "--json"]) == 0
    assert path.is_file() and json.loads(capsys.readouterr().out)["events"]["count"] > 0
