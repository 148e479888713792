"""A real DAVIS346 recording (tests/data/davis346-street, AEDAT4 from DV): read, inspected, and the emulator calibrated
against it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import aedat
import numpy as np
import pytest

from evsteer.cli.inspect import main as inspect_main
from evsteer.data.aedat4 import INSTALL_HINT, Aedat4Error, read_aedat4
from evsteer.data.synthetic import load_condition
from evsteer.data.synthetic.calibrate import calibrate, recommend, write_report
from evsteer.data.synthetic.calibrate import main as calibrate_main

STREET = Path(__file__).parent / "data" / "davis346-street" / "davis346-street.aedat4"


@pytest.fixture(scope="module")
def street():
    return read_aedat4(STREET)


@pytest.fixture(scope="module")
def rows(street):
    return {row.key: row for row in calibrate(street, step_us=2000.0)}


def test_reads_the_readme_numbers(street):
    ev = street.events
    assert len(ev) == 78_830 and ev.dtype.names == ("t", "x", "y", "p")
    assert np.all(np.diff(ev["t"]) >= 0) and ev["x"].max() < 346 and ev["y"].max() < 260
    assert ev["p"].mean() == pytest.approx(0.52, abs=0.01)
    assert (ev["t"][-1] - ev["t"][0]) / 1e6 == pytest.approx(2.36, abs=0.005)
    assert street.frames.shape == (59, 260, 346) and street.frames.dtype == np.uint8
    assert np.all(street.exposure_end_us - street.exposure_begin_us == 500)
    assert np.abs(np.diff(street.frame_t) - 40_000).max() <= 1  # 25 frames/s
    assert street.packets == {"events": 236, "frame": 59, "imus": 236, "triggers": 177}


def test_matches_the_decoders_own_packets(street):
    raw = [p for p in aedat.Decoder(str(STREET))]
    events = np.concatenate([p["events"] for p in raw if "events" in p])
    frames = [p["frame"] for p in raw if "frame" in p]
    for ours, theirs in (("t", "t"), ("x", "x"), ("y", "y"), ("p", "on")):
        assert np.array_equal(street.events[ours], events[theirs].astype(street.events[ours].dtype))
    assert np.array_equal(street.frames, np.stack([f["pixels"] for f in frames]))
    assert np.array_equal(street.frame_t, [f["t"] for f in frames])


def test_inspect_prints_the_summary(capsys):
    assert inspect_main([str(STREET)]) == 0
    out = capsys.readouterr().out
    for label in ("duration", "events", "frames", "exposure", "packets"):
        assert any(line.startswith(label) for line in out.splitlines()), label
    assert "78,830" in out and "ON 52.3%" in out and "2.360 s" in out and "0.500 .. 0.500 ms" in out
    assert inspect_main([str(STREET), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert (
        s["events"]["count"] == 78_830 and s["frames"]["count"] == 59 and s["frames"]["rate_hz"] == pytest.approx(25.0)
    )
    assert s["sensor"] == [346, 260] and s["frames"]["exposure_ms"] == [0.5, 0.5]


def test_missing_and_corrupt_files_give_one_line_naming_the_file(tmp_path, capsys):
    truncated = tmp_path / "truncated.aedat4"
    truncated.write_bytes(STREET.read_bytes()[:100_000])
    garbage = tmp_path / "garbage.aedat4"
    garbage.write_bytes(b"not an aedat file" * 10)
    for path in (tmp_path / "missing.aedat4", truncated, garbage):
        assert inspect_main([str(path)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and path.name in err[0], err
    proc = subprocess.run([sys.executable, "-m", "evsteer.cli.inspect", str(garbage)], capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stdout == "" and "not a readable AEDAT4 file" in proc.stderr


def test_without_the_decoder_the_error_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "aedat", None)  # import aedat now raises ImportError
    with pytest.raises(Aedat4Error, match="davis346-street.aedat4") as err:
        read_aedat4(STREET)
    assert INSTALL_HINT in str(err.value) and INSTALL_HINT == 'pip install "evsteer[davis]"'


def test_calibration_measures_the_real_sensor_in_plausible_ranges(rows):
    assert 0.6 < rows["static_pixels"].real < 0.95
    assert 1e-4 < rows["dvs_noise_rate"].real < 1e-2  # daylight background activity, Hz per pixel
    assert rows["dvs_noise_on_rate"].real > 0.9 * rows["dvs_noise_rate"].real  # leak-like: ON
    assert 0.8 < rows["aps_temporal_noise"].real < 3 and 0.8 < rows["aps_read_noise"].real < 2.5  # DN of 255
    assert 0.5 < rows["aps_column_fpn"].real < 3 and rows["aps_pixel_fpn_frac"].real < 0.1
    assert rows["events"].real == pytest.approx(77_140, rel=0.01)  # within the frames' interval
    assert 1.5 < rows["net_events_per_dlog"].real < 6  # 1/threshold: a threshold of 0.17-0.67


def test_calibration_runs_the_emulator_and_recommends_values(rows, tmp_path):
    assert rows["events"].ours > 10_000 and 0.4 < rows["events_on"].ours < 0.6
    day = load_condition("day").dvs
    assert 0.8 / day.threshold < rows["net_events_per_dlog"].ours < 1.2 / day.threshold  # ~ 1 / threshold
    assert 0.5 * day.leak_hz < rows["dvs_noise_rate"].ours < 2 * (day.leak_hz + day.shot_noise_hz)  # leak + shot
    assert 0 < rows["pixel_count_correlation"].real <= 1
    rec = recommend(list(rows.values()))
    assert set(rec) == {"dvs.threshold", "dvs.leak_hz", "dvs.shot_noise_hz", "aps.dynamic_range_db", "aps.gain_fpn"}
    assert 0.2 < rec["dvs.threshold"] < 0.6 and 0 < rec["dvs.leak_hz"] < 0.02 and 35 < rec["aps.dynamic_range_db"] < 55
    md, csv_path = write_report(list(rows.values()), rec, STREET, tmp_path, "day")
    assert f"| dvs.threshold | {day.threshold:g} |" in md.read_text()  # the value now beside the one that would match
    assert csv_path.read_text().startswith("quantity,unit,real,ours")


def test_calibrate_command_on_a_bad_file_exits_2(tmp_path, capsys):
    assert calibrate_main([str(tmp_path / "missing.aedat4"), "--out", str(tmp_path)]) == 2
    assert "missing.aedat4" in capsys.readouterr().err
