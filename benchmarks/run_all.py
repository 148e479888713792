"""Run every benchmark, each in a fresh process, and write one Markdown table of every figure against its target.

    python benchmarks/run_all.py [--out results/benchmarks.md] [--only bench_prepare ...] [--quick]

Each benchmark measures its baselines in the same process and writes its figures as JSON (``--json``); this
script runs them one after another (never in parallel: they would share the cores), keeps their full output beside
the table (``<out>.log``), and writes the table with the machine, the load before each benchmark, the library
versions and the commit. ``--quick`` runs shorter measurements (for a check, not for the committed table).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import textwrap
import time
from datetime import UTC, datetime
from pathlib import Path

from report import machine

from evsteer.training.tracking import code_version

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
WIDTH = 118  # the project's Markdown line length

BENCHMARKS = {  # script: (arguments, --quick arguments)
    "bench_prepare": ([], ["--repeat", "2", "--recordings", "1"]),
    "bench_decode": (["--seconds", "30"], ["--seconds", "5"]),
    "bench_synth": (["--seconds", "20"], ["--seconds", "2"]),
    "bench_train": ([], ["--steps", "4", "--repeats", "2"]),
    "bench_store": ([], ["--writers", "1", "2", "--runs", "1", "--steps", "10", "--modes", "delete"]),
}


def run(name: str, arguments: list[str], log) -> dict:
    """The figures of one benchmark, run as a fresh ``python benchmarks/<name>.py`` process."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "figures.json"
        command = [sys.executable, str(HERE / f"{name}.py"), *arguments, "--json", str(out)]
        log.write(f"\n$ {' '.join(command[1:])}\n")
        log.flush()
        start = time.perf_counter()
        done = subprocess.run(command, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
        if done.returncode != 0 or not out.is_file():
            raise SystemExit(f"{name} failed (exit {done.returncode}): see {log.name}")
        result = json.loads(out.read_text())
        result["seconds"] = time.perf_counter() - start
        return result


def cell(value: float) -> str:
    return f"{value:,.0f}" if abs(value) >= 100 else f"{value:,.2f}" if abs(value) < 10 else f"{value:,.1f}"


def table(results: dict[str, dict]) -> list[str]:
    lines = [
        "| benchmark | figure | measured | baseline (same run) | ratio | target | met |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, result in results.items():
        for f in result["figures"]:
            if f["target"] is None:
                target = ""
            elif f["target_on"] == "ratio":
                target = f"ratio >= {f['target']:g}"
            else:
                target = f">= {f['target']:g} {f['unit']}"
            met = {True: "yes", False: "**no**", None: ""}[f["met"]]
            lines.append(
                f"| {name} | {f['name']} | {cell(f['value'])} {f['unit']} | {f['baseline']}: "
                f"{cell(f['baseline_value'])} | {f['ratio']:.2f} | {target} | {met} |"
            )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "benchmarks.md")
    parser.add_argument("--only", nargs="*", choices=sorted(BENCHMARKS), help="run only these benchmarks")
    parser.add_argument("--quick", action="store_true", help="shorter measurements (not for the committed table)")
    args = parser.parse_args()
    names = args.only or list(BENCHMARKS)
    info, started = machine(), datetime.now(UTC)
    code = code_version(("evsteer", "benchmarks", "conf"))
    results = {}
    log_path = args.out.with_suffix(".log")
    with log_path.open("w") as log:
        for name in names:
            print(f"running {name} ...", flush=True)
            results[name] = run(name, BENCHMARKS[name][1 if args.quick else 0], log)
    versions = ", ".join(f"{k} {v}" for k, v in info.items() if k not in ("cpu", "cores", "load"))
    loads = "; ".join(f"{n} {r['machine']['load']}" for n, r in results.items())
    intro = (
        f"Written by `python benchmarks/run_all.py{' --quick' if args.quick else ''}` at commit {code} on "
        f"{started:%Y-%m-%d %H:%M} UTC, in {sum(r['seconds'] for r in results.values()) / 60:.1f} min. Each "
        "benchmark ran in a fresh process, alone, and measured its baselines in the same process; the full output "
        f"is in `{log_path.name}` beside this file (not committed)."
    )
    bullets = [
        f"Machine: {info['cpu']}, {info['cores']} cores.",
        f"Load average (1, 5, 15 min) when each benchmark started: {loads}.",
        f"Versions: {versions}.",
        "Figures from another machine are not comparable: rerun this script there.",
    ]
    lines = [
        "# Benchmarks",
        "",
        textwrap.fill(intro, WIDTH),
        "",
        *(textwrap.fill(b, WIDTH, initial_indent="- ", subsequent_indent="  ") for b in bullets),
        "",
        *table(results),
        "",
    ]
    args.out.write_text("\n".join(lines))
    missed = [f["name"] for r in results.values() for f in r["figures"] if f["met"] is False]
    print(f"wrote {args.out}: {sum(len(r['figures']) for r in results.values())} figures, {len(missed)} below target")
    for name in missed:
        print(f"  below target: {name}")


if __name__ == "__main__":
    main()
