"""evsteer-reproduce TABLE [--force] [OVERRIDE ...]: run a paper table's sweep (Hydra multirun), then write the table.

    evsteer-reproduce table1                          # synthetic data, cpu preset: results/table1.md and figures
    evsteer-reproduce table3 preset=smoke seeds=3     # seeds=N runs seeds 0..N-1; seeds=0,4,7 runs those
    evsteer-reproduce table2 dataset=ddd17 preset=paper preparation=paper hydra/launcher=submitit_slurm
    evsteer-reproduce all

Every override goes to ``evsteer-train table=TABLE ...`` unchanged. Cells that already have a finished run with
the same resolved config are not trained again, so an interrupted table resumes where it stopped. It prints an
estimate before the sweep, and the table, the files written and the time taken after it. A table never replaces
one already there with more seeds or more finished cells (it goes into results/local/ beside it, with a
comparison) unless ``--force`` is given (anywhere on the command line; it is not passed to Hydra).
"""

from __future__ import annotations

import datetime as dt
import functools
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import HydraException

from evsteer.cli.table import build_table
from evsteer.common import die_with_parent
from evsteer.models.resnet import ImageNetWeightsError, load_imagenet_state_dict
from evsteer.tables.estimate import estimate, format_duration
from evsteer.tables.render import table_lines, title
from evsteer.tables.spec import compose_train, table_names

FORCE = "--force"


def seed_override(value: str) -> str:
    """``seeds=3`` -> ``seed=0,1,2``; ``seeds=0,4`` -> ``seed=0,4``."""
    seeds = value.split(",")
    if len(seeds) == 1 and seeds[0].isdigit():
        count = int(seeds[0])
        if count < 1:
            raise ValueError(f"seeds={value}: need at least one seed")
        seeds = [str(s) for s in range(count)]
    if not all(s.strip().isdigit() for s in seeds):
        raise ValueError(f"seeds={value}: give a count (seeds=3) or a list of seeds (seeds=0,4,7)")
    return "seed=" + ",".join(s.strip() for s in seeds)


class Interrupted(Exception):
    """This process was asked to stop (SIGTERM, e.g. from ``timeout`` or a batch scheduler)."""


def run_child(command: list[str], env: dict[str, str]) -> int:
    """Run ``command`` and return its exit code; if this process is interrupted meanwhile (Ctrl-C or SIGTERM) the
    child is stopped too before the interruption propagates, and if it is killed (SIGKILL: nothing runs here) the
    kernel kills the child, so no training is left running unowned (the child's own pool workers die with it)."""

    def stop(signum, frame):
        raise Interrupted(signal.Signals(signum).name)

    # The parent-death signal is set between fork and exec (Popen has no other way to set it) and fires when the
    # thread that started the child exits: run_child is called from the main thread (signal.signal below needs it),
    # which lives as long as this process.
    child = subprocess.Popen(command, env=env, preexec_fn=functools.partial(die_with_parent, os.getpid(), watch=False))
    previous = signal.signal(signal.SIGTERM, stop)
    try:
        return child.wait()
    except (Interrupted, KeyboardInterrupt):
        child.terminate()
        try:
            child.wait(timeout=30)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)


def store_and_results(table: str, overrides: list[str]) -> tuple[str, Path, Path]:
    """Tracking URI, results folder and project root of the sweep, as the train config composed with the
    non-sweep overrides says."""
    parsed = OverridesParser.create().parse_overrides(overrides)
    plain = [o.input_line for o in parsed if not o.is_sweep_override() and not o.key_or_group.startswith("hydra")]
    cfg = compose_train([f"table={table}", *plain])
    return cfg.logger.tracking_uri, Path(cfg.paths.results_dir), Path(cfg.paths.root_dir)


def weights_warnings(fallback_weights: dict[str, str | None]) -> list[str]:
    """One line per ResNet whose ImageNet weights the sweep's fallback jobs lack (``Estimate.fallback_weights``),
    printed once before the sweep (each affected run says it again)."""
    lines = []
    for arch, path in sorted(fallback_weights.items()):
        try:
            load_imagenet_state_dict(arch, path)
        except ImageNetWeightsError as exc:
            lines.append(f"evsteer-reproduce: WARNING: {exc.fallback_warning()}")
    return lines


def reproduce(table: str, overrides: list[str], command: str, force: bool) -> int:
    """Run one table's sweep under a new sweep id, then write its table from that sweep and print it; the sweep's
    exit code."""
    start = time.monotonic()
    uri, results_dir, root = store_and_results(table, overrides)
    sweep_id = f"{table}-{dt.datetime.now(dt.UTC):%Y%m%dT%H%M%S%f}"
    args = [
        f"table={table}",
        f"table.sweep_id={sweep_id}",
        f"hydra.sweep.dir={root}/multirun/{table}/{sweep_id}",
        *overrides,
    ]
    guess = estimate(uri, args)
    print(f"evsteer-reproduce: {table} estimate: {guess.describe()}", flush=True)
    for line in weights_warnings(guess.fallback_weights):
        print(line, file=sys.stderr, flush=True)
    print(f"evsteer-reproduce: sweep {sweep_id}: evsteer-train {shlex.join(args)}", flush=True)
    env = {**os.environ, "EVSTEER_COMMAND": command}
    code = run_child([sys.executable, "-m", "evsteer.training.train", *args], env)
    if code != 0:
        print(
            f"evsteer-reproduce: the sweep of {table} failed (exit {code}); finished cells are kept, re-run the "
            f"same command to resume",
            file=sys.stderr,
        )
    try:
        built = build_table(table, uri, results_dir, sweep_id, command, force)
    except ValueError as exc:  # no finished run in this sweep at all
        print(f"evsteer-reproduce: {exc}", file=sys.stderr)
        return code or 1
    print("", title(built.result), "", *table_lines(built.result), "", *built.report(), sep="\n")
    took = format_duration(time.monotonic() - start)
    print(f"evsteer-reproduce: {table} took {took} (estimated: {guess.duration()})", flush=True)
    return code


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    command = "evsteer-reproduce " + shlex.join(argv)
    force = FORCE in argv
    argv = [a for a in argv if a != FORCE]
    tables = table_names()
    if not argv or argv[0] not in tables + ("all",):
        print(__doc__.strip(), file=sys.stderr)
        print(f"\nevsteer-reproduce: first argument must be one of {', '.join(tables + ('all',))}", file=sys.stderr)
        return 2
    try:
        overrides = [seed_override(a.split("=", 1)[1]) if a.startswith("seeds=") else a for a in argv[1:]]
    except ValueError as exc:
        print(f"evsteer-reproduce: {exc}", file=sys.stderr)
        return 2
    try:
        codes = [reproduce(t, overrides, command, force) for t in (tables if argv[0] == "all" else argv[:1])]
    except (Interrupted, KeyboardInterrupt):
        print(
            "evsteer-reproduce: interrupted; the sweep was stopped, finished cells are kept, re-run the same "
            "command to resume",
            file=sys.stderr,
        )
        return 130
    except HydraException as exc:  # an override that composes no config: nothing was started
        print(f"evsteer-reproduce: {exc}", file=sys.stderr)
        return 2
    return max(codes)


if __name__ == "__main__":
    sys.exit(main())
