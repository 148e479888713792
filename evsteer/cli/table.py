"""evsteer-table TABLE [--sweep ID]: rebuild a paper table (and its figures) from the MLflow store, no training.

evsteer-table table1                       # the latest complete sweep of Table 1 -> results/table1.{md,csv}
evsteer-table table6 --sweep table6-20261212T101500123456
evsteer-table all --tracking-uri http://mlflow.example:5000
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from mlflow.tracking import MlflowClient

from evsteer.tables.aggregate import TableResult, collect
from evsteer.tables.figures import figure6, figure7, figure8
from evsteer.tables.render import write_table
from evsteer.tables.spec import compose_train, load_table_spec, table_names


def build_table(name: str, tracking_uri: str, results_dir: Path, sweep_id: str | None, command: str) -> TableResult:
    """Write ``<results>/<name>.md/.csv`` and the figures that come from this table; returns what was shown."""
    client = MlflowClient(tracking_uri=tracking_uri)
    result = collect(client, load_table_spec(name), sweep_id)
    md, csv_path = write_table(result, results_dir, command)
    print(
        f"wrote {md} and {csv_path} (sweep {result.sweep_id}, {len(result.runs)} runs"
        f"{'' if result.complete else ', incomplete'})"
    )
    if result.runs and name == "table1":
        print(f"wrote {figure6(client, result, results_dir / 'fig6_relative_error.png')}")
        print(f"wrote {figure7(result, results_dir / 'fig7_rmse_vs_integration_time.png')}")
    if result.runs and name == "table6":
        print(f"wrote {figure8(client, result, results_dir / 'fig8_training_loss_init.png')}")
    return result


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
    args = parser.parse_args(argv)
    command = "evsteer-table " + shlex.join(sys.argv[1:] if argv is None else argv)
    train = compose_train()  # where the store and the results are unless given
    tracking_uri = args.tracking_uri or train.logger.tracking_uri
    results_dir = args.results_dir or Path(train.paths.results_dir)
    try:
        for name in tables if args.table == "all" else (args.table,):
            build_table(name, tracking_uri, results_dir, args.sweep, command)
    except ValueError as exc:
        print(f"evsteer-table: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
