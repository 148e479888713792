"""The benchmark reports: figures against their targets, the JSON handed to run_all, and run_all's table.

No speed is asserted here (machines are shared and noisy); the speed targets live in the benchmarks themselves.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCHMARKS))

import report  # noqa: E402
import run_all  # noqa: E402


def test_figures_compare_value_or_ratio_with_the_target(tmp_path, capsys):
    figures = report.Figures("bench_x")
    on_value = figures.add("kernel", 220.0, "M ev/s", "np.histogram2d", 5.5, 200)
    on_ratio = figures.add("kernel vs histogram2d", 220.0, "M ev/s", "np.histogram2d", 10.0, 25, "ratio")
    untargeted = figures.add("kernel vs tonic", 220.0, "M ev/s", "tonic", 8.0)
    assert on_value.met is True and on_ratio.met is False and untargeted.met is None
    assert on_ratio.ratio == pytest.approx(22.0)
    printed = capsys.readouterr().out
    assert "target >= 200 M ev/s: met" in printed and "target x25: NOT met" in printed
    figures.write(tmp_path / "f.json")
    written = json.loads((tmp_path / "f.json").read_text())
    assert set(written["machine"]) >= {"cpu", "cores", "load", "numpy", "numba", "torch"}
    assert [f["met"] for f in written["figures"]] == [True, False, None]


def test_run_all_table_lists_every_figure_with_its_verdict():
    figures = [
        {**vars(f), "ratio": f.ratio, "met": f.met}
        for f in (
            report.Figure("b", "prep", 57.3, "x real time", "real time", 1.0, 50),
            report.Figure("b", "eval", 75.5, "samples/s", "default layout", 60.9, 1.05, "ratio"),
            report.Figure("b", "decode", 40.0, "M ev/s", "per-packet", 10.0, 50),
        )
    ]
    lines = run_all.table({"bench_x": {"figures": figures}})
    assert len(lines) == 5
    assert lines[2] == "| bench_x | prep | 57.3 x real time | real time: 1.00 | 57.30 | >= 50 x real time | yes |"
    assert "ratio >= 1.05" in lines[3] and lines[3].endswith("| yes |")
    assert lines[4].endswith("| **no** |")


@pytest.mark.slow
def test_run_all_quick_writes_the_table(tmp_path):
    out = tmp_path / "benchmarks.md"
    subprocess.run(
        [sys.executable, str(BENCHMARKS / "run_all.py"), "--quick", "--only", "bench_decode", "--out", str(out)],
        check=True,
        capture_output=True,
    )
    text = out.read_text()
    assert "| bench_decode | Recording.events(), steady |" in text and "Machine: " in text
    assert (tmp_path / "benchmarks.log").read_text().count("$ ") == 1
