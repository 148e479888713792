"""What every benchmark prints and hands to ``run_all.py``: the machine, the versions, and each figure beside the
baseline measured in the same run, its ratio and its target; and how they time a call (``best_of``).

Figures from different machines are not comparable: each benchmark prints the CPU model, the cores it may use, the
load average when it started and the versions of the libraries that decide its speed, so that a figure quoted
elsewhere can say where it came from.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from importlib import metadata
from pathlib import Path

LIBRARIES = ("numpy", "numba", "torch", "h5py", "hdf5plugin", "pytorch-lightning")


def machine() -> dict[str, str]:
    """CPU model, usable cores, load average and library versions of this process's machine."""
    model = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info = {
        "cpu": model,
        "cores": f"{len(os.sched_getaffinity(0))} usable of {os.cpu_count()}",
        "load": "{:.2f} {:.2f} {:.2f}".format(*os.getloadavg()),
        "python": platform.python_version(),
    }
    for name in LIBRARIES:
        try:
            info[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            info[name] = "not installed"
    return info


def best_of(fn: Callable[[], object], repeat: int) -> float:
    """The least of ``repeat`` timed calls of ``fn``, after one untimed call (first touches of fresh memory and
    one-time starts are slow on virtual machines)."""
    fn()
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def print_machine() -> None:
    info = machine()
    print(f"machine: {info['cpu']}, {info['cores']} cores, load {info['load']} (1, 5, 15 min)")
    print("versions: " + ", ".join(f"{k} {v}" for k, v in info.items() if k not in ("cpu", "cores", "load")))


@dataclass(frozen=True)
class Figure:
    """One measured figure: ``value`` in ``unit`` against ``baseline`` (measured in the same run, or a fixed
    reference such as real time), ``ratio = value / baseline_value``, and the target it must reach (on the value
    when ``target_on == "value"``, else on the ratio)."""

    benchmark: str
    name: str
    value: float
    unit: str
    baseline: str
    baseline_value: float
    target: float | None = None
    target_on: str = "value"

    @property
    def ratio(self) -> float:
        return self.value / self.baseline_value if self.baseline_value else float("nan")

    @property
    def met(self) -> bool | None:
        if self.target is None:
            return None
        return bool((self.value if self.target_on == "value" else self.ratio) >= self.target)


class Figures:
    """The figures of one benchmark run: printed as they come, written as JSON for ``run_all.py`` (``--json``)."""

    def __init__(self, benchmark: str) -> None:
        self.benchmark, self.figures = benchmark, []

    def add(
        self,
        name: str,
        value: float,
        unit: str,
        baseline: str,
        baseline_value: float,
        target: float | None = None,
        target_on: str = "value",
    ) -> Figure:
        figure = Figure(self.benchmark, name, float(value), unit, baseline, float(baseline_value), target, target_on)
        self.figures.append(figure)
        verdict = "" if figure.met is None else f"  target {'x' if target_on == 'ratio' else '>= '}"
        if figure.met is not None:
            verdict += f"{target:g}{'' if target_on == 'ratio' else ' ' + unit}: {'met' if figure.met else 'NOT met'}"
        print(f"   {name}: {value:,.1f} {unit} ({baseline}: {baseline_value:,.1f}, ratio {figure.ratio:.2f}){verdict}")
        return figure

    def write(self, path: Path | None) -> None:
        if path is not None:
            rows = [{**asdict(f), "ratio": f.ratio, "met": f.met} for f in self.figures]
            path.write_text(json.dumps({"machine": machine(), "figures": rows}, indent=1))


def json_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", type=Path, help="also write the figures to this JSON file (for run_all.py)")
