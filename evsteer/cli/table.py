"""evsteer-table TABLE [--sweep ID] [--force]: rebuild a paper table and its figures from the MLflow store, no training.

evsteer-table table1                       # the latest complete sweep of Table 1 -> results/table1.{md,csv}
evsteer-table table6 --sweep table6-20261212T101500123456
evsteer-table all --tracking-uri http://mlflow.example:5000

A table never replaces one already there that has more seeds or more finished cells: it goes beside it, into
results/local/, with a comparison; --force replaces it. A table with no finished run at all is never written (exit
2), --force or not, and neither is anything read from a SQLite store whose file does not exist (a typo in the URI).
"""

from __future__ import annotations

import argparse
import shlex
import sys
from dataclasses import dataclass
from pathlib import Path

from mlflow.tracking import MlflowClient

from evsteer.tables.aggregate import TableResult, collect
from evsteer.tables.figures import figure6, figure7, figure8, learning_curve
from evsteer.tables.guard import LOCAL, Committed, comparison, coverage, keeps, read_committed, require_numbers
from evsteer.tables.render import write_table
from evsteer.tables.spec import compose_train, load_table_spec, table_names
from evsteer.training.store import require_store


@dataclass
class Built:
    """A table written: what it shows, its files, and the fuller table it was written beside (if it was)."""

    result: TableResult
    files: list[Path]
    kept: Committed | None

    def report(self) -> list[str]:
        """What was written where, and, beside a fuller table, how the two compare and how to replace it."""
        result = self.result
        state = "" if result.complete else ", incomplete"
        lines = [f"{result.spec.name}: sweep {result.sweep_id}, {len(result.runs)} runs{state}"]
        if self.kept is not None:
            compared = comparison(result, self.kept)
            lines += [
                f"{self.kept.path} has {self.kept.coverage}, this table {coverage(result)}: kept it and wrote "
                f"this table beside it, in {self.files[0].parent}/",
                *(["this table's numbers against the kept mean ± std:", *compared] if compared else []),
                f"to replace {self.kept.path}, run again with --force, or rebuild it from the store without training: "
                f"evsteer-table {result.spec.name}{f' --sweep {result.sweep_id}' if result.sweep_id else ''} --force",
            ]
        return lines + [f"wrote {path}" for path in self.files]


def build_table(
    name: str, tracking_uri: str, results_dir: Path, sweep_id: str | None, command: str, force: bool
) -> Built:
    """Write ``<results>/<name>.md/.csv`` and the figures that come from this table, or, unless ``force``, write
    them into ``<results>/local/`` where the table there has more seeds or more finished cells; nothing where no
    cell has a number (``guard.NothingToWrite``)."""
    client = MlflowClient(tracking_uri=tracking_uri)
    result = collect(client, load_table_spec(name), sweep_id)
    require_numbers(result, tracking_uri)
    committed = None if force else read_committed(results_dir / f"{name}.csv")
    kept = committed if keeps(committed, result) else None
    out = results_dir / LOCAL if kept else results_dir
    files = list(write_table(result, out, command))
    if result.runs and name == "table1":
        files.append(figure6(client, result, out / "fig6_relative_error.png"))
        files.append(figure7(result, out / "fig7_rmse_vs_integration_time.png"))
    if result.runs and name == "table6":
        files.append(figure8(client, result, out / "fig8_training_loss_init.png"))
    if result.runs and name == "learning_curve":
        files.append(learning_curve(result, out / "fig_learning_curve.png"))
    return Built(result, files, kept)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="evsteer-table", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    tables = table_names()
    parser.add_argument("table", choices=tables + ("all",))
    parser.add_argument("--sweep", help="sweep id (default: the latest complete sweep)")
    parser.add_argument("--tracking-uri", help="MLflow store (default: the train config's logger.tracking_uri)")
    parser.add_argument(
        "--results-dir", type=Path, help="where tables and figures go (default: the train config's paths.results_dir)"
    )
    parser.add_argument(
        "--force", action="store_true", help="replace a table there even if it has more seeds or finished cells"
    )
    args = parser.parse_args(argv)
    command = "evsteer-table " + shlex.join(sys.argv[1:] if argv is None else argv)
    train = compose_train()  # where the store and the results are unless given
    tracking_uri = args.tracking_uri or train.logger.tracking_uri
    results_dir = args.results_dir or Path(train.paths.results_dir)
    try:
        require_store(tracking_uri)
    except ValueError as exc:
        print(f"evsteer-table: {exc}", file=sys.stderr)
        return 2
    refused = 0
    for name in tables if args.table == "all" else (args.table,):
        try:
            print("\n".join(build_table(name, tracking_uri, results_dir, args.sweep, command, args.force).report()))
        except ValueError as exc:  # this table only: the others of ``all`` are still written
            print(f"evsteer-table: {exc}", file=sys.stderr)
            refused += 1
    return 2 if refused else 0


if __name__ == "__main__":
    sys.exit(main())
