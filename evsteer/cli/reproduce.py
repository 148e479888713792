"""evsteer-reproduce TABLE [--force] [OVERRIDE ...]: run a paper table's sweep (Hydra multirun), then write the table.

    evsteer-reproduce table1                          # synthetic data, cpu preset: results/table1.md and figures
    evsteer-reproduce table3 preset=smoke seeds=3     # seeds=N runs seeds 0..N-1; seeds=0,4,7 runs those
    evsteer-reproduce table2 dataset=ddd17 preset=paper preparation=paper hydra/launcher=submitit_slurm
    evsteer-reproduce all

Every override goes to ``evsteer-train table=TABLE ...`` unchanged. Cells that already have a finished run with
the same resolved config are not trained again, so an interrupted table resumes where it stopped. It prints an
estimate before the sweep, and the table, the files written and the time taken after it. A table never replaces
one already there with more seeds or more finished cells (it goes into results/local/ beside it, with a
comparison) unless ``--force`` is given (anywhere on the command line; it is not passed to Hydra). It does not start
where the disk lacks the bytes the sweep will write (checkpoints, sample caches, synthetic recordings still to make),
unless ``--no-space-check`` is given.
"""

from __future__ import annotations

import datetime as dt
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import HydraException
from hydra.utils import get_class, instantiate
from omegaconf import DictConfig

from evsteer.cli.table import build_table
from evsteer.common import NO_SPACE_CHECK, DiskSpaceError, check_free_space, launch_dying_with_me
from evsteer.data.synthetic import SyntheticDataset
from evsteer.errors import one_line
from evsteer.models.resnet import ImageNetWeightsError, load_imagenet_state_dict
from evsteer.tables.estimate import Estimate, estimate, format_duration
from evsteer.tables.render import table_lines, title
from evsteer.tables.spec import compose_train, table_names

FORCE = "--force"
NO_SPACE_CHECK_FLAG = "--no-space-check"
# While a run trains it holds a best and a last checkpoint, each its weights and Adam's two moments of them; once
# it has finished, the best one weights-only (evsteer.training.checkpoints).
CHECKPOINTS_WHILE_TRAINING = 6
# Sample-cache bytes per second of recording: the largest in data/cache (24.3 MB for a 120-s day_sun recording,
# 50 ms frames of preparation cpu); one cache per recording and distinct modality and preparation.
CACHE_BYTES_PER_S = 0.21e6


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

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def run_child(command: list[str], env: dict[str, str]) -> int:
    """Run ``command`` and return its exit code; if this process is interrupted meanwhile (Ctrl-C or SIGTERM) the
    child is stopped too before the interruption propagates, and if it is killed (SIGKILL: nothing runs here) the
    kernel kills the child, so no training is left running unowned (the child's own pool workers die with it)."""

    def stop(signum: int, frame: object) -> None:
        raise Interrupted(signum)

    # The child sets its parent-death signal itself (die_with_launcher), which fires when the thread that started it
    # exits: run_child is called from the main thread (signal.signal below needs it), which lives as long as this
    # process.
    child = subprocess.Popen(command, env=launch_dying_with_me(env))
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


def weights_bytes(cfg: DictConfig) -> int:
    """Bytes of the network's weights (a weights-only checkpoint), for two input channels at the prepared size."""
    net = instantiate(cfg.model.net, _partial_=True)(input_shape=(2, *cfg.preparation.output_size))
    return sum(t.numel() * t.element_size() for t in net.state_dict().values())


def synthetic_bytes(cfgs: list[DictConfig]) -> dict[str, int]:
    """Folder -> bytes of the synthetic recordings the jobs still need made and of their sample caches (as if none
    were there yet); nothing for other datasets, whose size is not known before they are read."""
    needs: dict[str, int] = {}
    recordings, caches = set(), set()
    for cfg in cfgs:
        if not issubclass(get_class(cfg.dataset._target_), SyntheticDataset):
            continue
        dataset = instantiate(cfg.dataset)
        subsets = None if cfg.subset.name == "all" else [cfg.subset.name]
        if (dataset.root, cfg.subset.name) not in recordings:
            recordings.add((dataset.root, cfg.subset.name))
            needs[str(dataset.root)] = needs.get(str(dataset.root), 0) + dataset.estimated_bytes(
                dataset.missing(subsets)
            )
        if (dataset.root, cfg.subset.name, str(cfg.modality), str(cfg.preparation)) not in caches:
            caches.add((dataset.root, cfg.subset.name, str(cfg.modality), str(cfg.preparation)))
            seconds = sum(job.seconds for job in dataset.plan(subsets))
            folder = str(cfg.preparation.cache_dir)
            needs[folder] = needs.get(folder, 0) + int(seconds * CACHE_BYTES_PER_S)
    return needs


def sweep_needs(guess: Estimate, sweep_dir: Path) -> dict[str, int]:
    """Folder -> about how many bytes the sweep that ``guess`` estimates writes there: the kept checkpoints of the
    runs to train (twice with ``logger.log_model``), the checkpoints of the largest while it trains, and for
    synthetic data the recordings still to make and the sample caches."""
    if not guess.to_train:
        return {}
    weights = {}
    for cfg in guess.configs:
        if cfg.model.name not in weights:
            weights[cfg.model.name] = weights_bytes(cfg)
    copies = 2 if guess.configs[0].logger.log_model else 1
    kept = sum(n * weights[model] * copies for (model, _), n in guess.to_train.items())
    largest = max(weights[model] for model, _ in guess.to_train)
    return {str(sweep_dir): kept + (CHECKPOINTS_WHILE_TRAINING - 1) * largest, **synthetic_bytes(guess.configs)}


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
    check_free_space(sweep_needs(guess, root / "multirun"), f"the sweep of {table}", NO_SPACE_CHECK_FLAG)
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
    if NO_SPACE_CHECK_FLAG in argv:  # the training child's generation too
        os.environ[NO_SPACE_CHECK] = "1"
    argv = [a for a in argv if a not in (FORCE, NO_SPACE_CHECK_FLAG)]
    tables = table_names()
    if not argv or argv[0] not in tables + ("all",):
        print(__doc__.strip(), file=sys.stderr)
        print(f"\nevsteer-reproduce: first argument must be one of {', '.join(tables + ('all',))}", file=sys.stderr)
        return 2
    try:
        overrides = [seed_override(a.split("=", 1)[1]) if a.startswith("seeds=") else a for a in argv[1:]]
    except ValueError as exc:
        print(f"evsteer-reproduce: {one_line(exc)}", file=sys.stderr)
        return 2
    try:
        codes = [reproduce(t, overrides, command, force) for t in (tables if argv[0] == "all" else argv[:1])]
    except (Interrupted, KeyboardInterrupt) as exc:
        print(
            "evsteer-reproduce: interrupted; the sweep was stopped, finished cells are kept, re-run the same "
            "command to resume",
            file=sys.stderr,
        )
        return 128 + (exc.signum if isinstance(exc, Interrupted) else signal.SIGINT)  # as evsteer-train exits
    except HydraException as exc:  # an override that composes no config: nothing was started
        print(f"evsteer-reproduce: {one_line(exc)}", file=sys.stderr)
        return 2
    except DiskSpaceError as exc:  # nothing was started
        print(f"evsteer-reproduce: {exc}", file=sys.stderr)
        return 2
    return max(codes)


if __name__ == "__main__":
    sys.exit(main())
