"""Paper tables: grids, aggregation from a tracking store, table files and figures."""

from __future__ import annotations

import csv
import time

import numpy as np
import pytest
from mlflow.tracking import MlflowClient

from evsteer.cli.reproduce import seed_override
from evsteer.tables.aggregate import collect
from evsteer.tables.estimate import MEASURED_CPU_SECONDS, estimate, job_tags, trained
from evsteer.tables.estimate import sweep_jobs as estimate_jobs
from evsteer.tables.figures import figure6, figure7, figure8, learning_curve, relative_error_by_angle
from evsteer.tables.render import render_markdown, write_table
from evsteer.tables.spec import compose_train, load_table_spec, table_names

EXPECTED = {
    "table1": {(t, "events") for t in ("10", "25", "50", "100", "200")},
    **{
        f"table{n}": {(m, x) for m in ("resnet18", "resnet50") for x in ("grayscale", "diff", "events")}
        for n in range(2, 6)
    },
    "table6": {(a, "all") for a in ("bojarski", "cnn_lstm", "resnet18", "resnet50_imagenet", "resnet50_random")},
    "learning_curve": {(k, m) for k in ("2", "4", "6", "8") for m in ("events", "grayscale")},
    "fusion": {("resnet18", f"fusion_{arm}") for arm in ("grayscale", "events", "early", "late")},
}
SUBSETS = {
    "table1": "day_sun",
    "table2": "day",
    "table3": "day_sun",
    "table4": "evening",
    "table5": "night",
    "table6": "all",
    "learning_curve": "day_sun",
    "fusion": "all",
}


def sweep_jobs(table: str, extra: tuple[str, ...] = ()) -> list:
    """Compose every job of a table's multirun as the estimate of evsteer-reproduce sees it: its grid
    (hydra.sweeper.params), where ``extra`` replaces or adds keys, as on the command line."""
    return [compose_train(job) for job in estimate_jobs([f"table={table}", *extra])]


@pytest.mark.parametrize("table", table_names())
def test_each_table_sweeps_exactly_its_cells(table):
    jobs = sweep_jobs(table)
    cells = [(str(j.table.row), str(j.table.column)) for j in jobs]
    assert len(cells) == len(EXPECTED[table]) and set(cells) == EXPECTED[table]
    assert {j.subset.name for j in jobs} == {SUBSETS[table]}
    spec = load_table_spec(table)
    assert set(spec.cells) == EXPECTED[table] and set(spec.paper) == (set() if spec.is_study else EXPECTED[table])


def test_the_tables_are_the_table_files_without_their_bases():
    assert table_names() == tuple(sorted(EXPECTED))
    with pytest.raises(
        ValueError, match=r"table9: no such table \(tables: fusion, learning_curve, table1, table2, .*table6\)"
    ):
        load_table_spec("table9")
    with pytest.raises(ValueError, match="_subset_grid: no such table"):
        load_table_spec("_subset_grid")


def test_table_contents_match_the_paper_protocol():
    t1 = sweep_jobs("table1")
    assert {j.model.name for j in t1} == {"resnet50"} and {j.modality.name for j in t1} == {"events"}
    assert sorted(j.modality.window_ms for j in t1) == [10, 25, 50, 100, 200]
    t3 = sweep_jobs("table3")
    assert {j.modality.window_ms for j in t3} == {50}
    t6 = {j.table.row: j for j in sweep_jobs("table6")}
    assert (t6["bojarski"].model.name, t6["bojarski"].modality.name) == ("pilotnet", "grayscale")
    assert (t6["cnn_lstm"].model.name, t6["cnn_lstm"].modality.name) == ("cnn_lstm", "grayscale")
    assert (t6["resnet50_imagenet"].init.name, t6["resnet50_random"].init.name) == ("imagenet", "random")
    assert all(j.modality.name == "events" for k, j in t6.items() if k.startswith("resnet"))
    assert t6["resnet50_imagenet"].init.fallback is None  # its row must say the weights were unavailable
    assert t6["resnet18"].init.fallback == "random" and {j.init.fallback for j in t1} == {"random"}


def test_learning_curve_sweeps_nested_sizes_of_the_default():
    jobs = sweep_jobs("learning_curve")
    assert {j.dataset.size for j in jobs} == {"default"} and {j.model.name for j in jobs} == {"resnet18"}
    assert sorted({j.dataset.sizes.default.recordings_per_subset for j in jobs}) == [2, 4, 6, 8]
    assert {j.modality.window_ms for j in jobs if j.modality.name == "events"} == {50}


def test_a_study_has_no_paper_columns_and_its_figure_plots_the_minutes(store):
    client, experiment, tmp_path = store
    for k, minutes in (("2", 4), ("4", 8), ("6", 12), ("8", 16)):
        for column in ("events", "grayscale"):
            for seed in (0, 1):
                eva = minutes / 20 + 0.05 * seed + (0.1 if column == "events" else 0.0)
                add_run(
                    client, experiment, "learning_curve", k, column, seed, "curve", eva=eva, rmse=10.0, probe=(0.2, 12)
                )
    result = collect(client, load_table_spec("learning_curve"))
    md = render_markdown(result, "evsteer-table learning_curve")
    assert md.startswith("# Study learning_curve: ResNet18 on day_sun against minutes of driving")
    assert "(paper)" not in md and "the paper has no such table" in md
    assert "| 16 min | 0.925 ± 0.035 |" in md  # 16/20 + 0.1 + mean of 0 and 0.05
    _, csv_path = write_table(result, tmp_path, "evsteer-table learning_curve")
    with open(csv_path, newline="") as f:
        rows = list(csv.DictReader(f))
    assert {r["paper"] for r in rows} == {""} and len(rows) == 16
    figure = learning_curve(result, tmp_path / "curve.png")
    assert figure.stat().st_size > 10_000


def test_seeds_and_overrides_multiply_and_replace_the_grid():
    jobs = sweep_jobs("table1", ("seed=0,1,2", "modality.window_ms=10,50"))
    assert len(jobs) == 6
    assert {(j.modality.window_ms, j.seed) for j in jobs} == {(t, s) for t in (10, 50) for s in range(3)}
    assert seed_override("3") == "seed=0,1,2" and seed_override("0,4") == "seed=0,4"
    with pytest.raises(ValueError, match="seeds=x"):
        seed_override("x")


def test_paper_numbers_are_the_published_ones():
    assert load_table_spec("table1").paper[("50", "events")] == (0.805, 9.47)
    assert load_table_spec("table2").paper[("resnet18", "grayscale")] == (0.047, 4.57)
    assert load_table_spec("table5").paper[("resnet50", "events")] == (0.753, 3.82)
    assert load_table_spec("table6").paper[("resnet50_imagenet", "all")] == (0.826, 4.10)


# ------------------------------------------------------------------ a store with known runs
@pytest.fixture
def store(tmp_path):
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/mlflow.db")
    experiment = client.create_experiment("synthetic", artifact_location=str(tmp_path / "artifacts"))
    return client, experiment, tmp_path


def add_run(
    client,
    experiment,
    table,
    row,
    column,
    seed,
    sweep,
    eva=None,
    rmse=None,
    status="FINISHED",
    train=None,
    probe=None,
    **tags,
):
    """A run of one cell; ``train`` and ``probe`` are (EVA, RMSE) of the model on its training split and of the
    linear probe on the test split."""
    run = client.create_run(
        experiment,
        tags={
            "table": table,
            "row": row,
            "column": column,
            "seed": str(seed),
            "sweep_id": sweep,
            "dataset": "synthetic",
            "dataset_kind": "synthetic",
            "preset": "cpu",
            "init": "random",
            **tags,
        },
    )
    if eva is not None:
        client.log_metric(run.info.run_id, "test/eva", eva)
        client.log_metric(run.info.run_id, "test/rmse_deg", rmse)
    for prefix, metrics in (("train/", train), ("probe/test/", probe)):
        if metrics is not None:
            client.log_metric(run.info.run_id, prefix + "eva", metrics[0])
            client.log_metric(run.info.run_id, prefix + "rmse_deg", metrics[1])
    client.set_terminated(run.info.run_id, status)
    time.sleep(0.002)  # distinct start times
    return run.info.run_id


def fill_table1(client, experiment, sweep, seeds=(0,), skip=()):
    """Test EVA 0.5 + 0.01 i + 0.1 seed at the i-th integration time, training-split EVA 0.3 above it, and a probe
    of test EVA 0.565 (RMSE 9.5) that the cells of 10 and 25 ms fall below over seeds 0 and 1."""
    for i, t in enumerate(("10", "25", "50", "100", "200")):
        for s in seeds:
            if (t, s) not in skip:
                eva = 0.5 + 0.01 * i + 0.1 * s
                add_run(
                    client,
                    experiment,
                    "table1",
                    t,
                    "events",
                    s,
                    sweep,
                    eva=eva,
                    rmse=10 - i,
                    train=(eva + 0.3, 5 - i),
                    probe=(0.565, 9.5),
                )


def test_aggregation_takes_the_latest_complete_sweep_and_ignores_failed_and_duplicate_runs(store):
    client, experiment, _ = store
    fill_table1(client, experiment, "old", seeds=(0, 1))
    add_run(client, experiment, "table1", "50", "events", 0, "old", eva=-5.0, rmse=99.0, status="FAILED")
    add_run(client, experiment, "table1", "50", "events", 1, "old", eva=0.9, rmse=1.0)  # re-run of a cell: latest wins
    fill_table1(client, experiment, "newer-incomplete", skip={("200", 0)})
    add_run(client, experiment, "table2", "resnet18", "events", 0, "other", eva=0.1, rmse=1.0)
    result = collect(client, load_table_spec("table1"))
    assert result.sweep_id == "old" and result.complete
    cell = result.cells[("50", "events")]
    assert cell.seeds == ["0", "1"]  # one run per seed, never duplicated
    assert cell.mean("eva") == pytest.approx((0.52 + 0.9) / 2)
    assert cell.std("eva") == pytest.approx(np.std([0.52, 0.9], ddof=1))
    assert result.cells[("10", "events")].mean("rmse_deg") == pytest.approx(10.0)
    chosen = collect(client, load_table_spec("table1"), sweep_id="newer-incomplete")
    assert not chosen.complete and not chosen.cells[("200", "events")].runs
    with pytest.raises(ValueError, match="no finished runs of table1 in sweep 'nope'"):
        collect(client, load_table_spec("table1"), sweep_id="nope")


def test_a_finished_run_with_non_finite_metrics_is_no_result(store):
    """A NaN run that a store holds from before runs failed on NaN, the latest of its cell, neither shows as the
    cell's number nor hides the cell's earlier result; nor does it count as trained for the estimate."""
    client, experiment, _ = store
    fill_table1(client, experiment, "s", skip={("200", 0)})
    add_run(client, experiment, "table1", "50", "events", 0, "s", eva=float("nan"), rmse=float("nan"))
    add_run(client, experiment, "table1", "200", "events", 0, "s", eva=float("inf"), rmse=1.0, config_hash="h200")
    result = collect(client, load_table_spec("table1"))
    assert result.cells[("50", "events")].values("eva") == [pytest.approx(0.52)]
    assert not result.cells[("200", "events")].runs and not result.complete
    assert not trained(client, [experiment], "h200")


def test_a_resumed_sweep_adopts_the_runs_it_skipped(store):
    client, experiment, _ = store
    fill_table1(client, experiment, "first", skip={("100", 0), ("200", 0)})
    for t in ("10", "25", "50"):  # the resumed sweep skips these cells and records itself on their runs
        run = [r for r in collect(client, load_table_spec("table1"), "first").cells[(t, "events")].runs][0]
        client.set_tag(run.info.run_id, "sweeps", "first,second")
    for i, t in ((3, "100"), (4, "200")):
        add_run(client, experiment, "table1", t, "events", 0, "second", eva=0.5 + 0.01 * i, rmse=10 - i)
    result = collect(client, load_table_spec("table1"))
    assert result.sweep_id == "second" and result.complete and len(result.runs) == 5


def test_table_files_show_ours_beside_the_paper_and_mark_missing_cells(store):
    client, experiment, tmp = store
    fill_table1(client, experiment, "s", seeds=(0, 1), skip={("200", 0), ("200", 1)})
    result = collect(client, load_table_spec("table1"), "s")
    md, csv_path = write_table(result, tmp / "results", command="evsteer-table table1")
    text = md.read_text()
    assert text.startswith("# Table 1: ResNet50 on the day_sun subset")
    for needed in (
        "Dataset: synthetic (synthetic recordings",
        "Training preset: cpu",
        "Seeds: 0, 1",
        "Commit:",
        "Sweep: s",
        "`evsteer-table table1`",
        "not, and do not estimate, the paper's numbers",
    ):
        assert needed in text, needed
    lines = text.splitlines()
    assert lines[lines.index(next(line for line in lines if line.startswith("| Integration"))) + 1].count("|") == 7
    line_50 = next(line for line in lines if line.startswith("| 50 ms"))
    assert "0.805" in line_50 and "9.47°" in line_50 and "±" in line_50
    assert "| 0.570 ± 0.071 | 0.870 ± 0.071 / 0.565 |" in line_50  # test EVA, then train / probe, not below it
    line_10 = next(line for line in lines if line.startswith("| 10 ms"))
    assert "| 0.550 ± 0.071 † | 0.850 ± 0.071 / 0.565 |" in line_10  # below the probe: marked
    assert "† marks a test EVA below the probe's (2 of 4 cells)" in text
    line_200 = next(line for line in lines if line.startswith("| 200 ms"))
    assert line_200.count("missing") == 2 and "0.457" in line_200
    rows = list(csv.DictReader(open(csv_path)))
    assert len(rows) == 10
    missing = [r for r in rows if r["row"] == "200"]
    assert all(r["status"] == "missing" and r["ours_mean"] == r["train_mean"] == r["probe_mean"] == "" for r in missing)
    ok = next(r for r in rows if r["row"] == "10" and r["metric"] == "eva")
    assert float(ok["ours_mean"]) == pytest.approx(0.55) and ok["n_seeds"] == "2" and float(ok["paper"]) == 0.79
    assert float(ok["train_mean"]) == pytest.approx(0.85) and float(ok["train_std"]) == pytest.approx(0.0707107)
    assert float(ok["probe_mean"]) == pytest.approx(0.565) and float(ok["probe_std"]) == 0
    rmse_10 = next(r for r in rows if r["row"] == "10" and r["metric"] == "rmse_deg")
    assert (float(rmse_10["train_mean"]), float(rmse_10["probe_mean"])) == (5.0, 9.5)


def test_unavailable_imagenet_row_says_so_instead_of_a_number(store):
    client, experiment, _ = store
    for key in ("bojarski", "cnn_lstm", "resnet18", "resnet50_random"):
        add_run(client, experiment, "table6", key, "all", 0, "s6", eva=0.3, rmse=5.0)
    add_run(
        client, experiment, "table6", "resnet50_imagenet", "all", 0, "s6", unavailable="ImageNet weights unavailable"
    )
    result = collect(client, load_table_spec("table6"))
    assert result.complete
    text = render_markdown(result, "evsteer-table table6")
    row = next(line for line in text.splitlines() if "ImageNet init" in line)
    assert "n/a (ImageNet weights unavailable)" in row and "0.826" in row
    assert (
        "| Input |" in text
        or "Input"
        in text.splitlines()[
            text.splitlines().index(next(line for line in text.splitlines() if line.startswith("| Architecture")))
        ]
    )


def test_figures_are_written_from_predictions_and_loss_curves(store):
    client, experiment, tmp = store
    rng = np.random.default_rng(0)
    for i, t in enumerate(("10", "25", "50", "100", "200")):
        run_id = add_run(client, experiment, "table1", t, "events", 0, "f", eva=0.5, rmse=5.0 + i)
        truth = rng.normal(0, 20, 400)
        path = tmp / "test_predictions.csv"
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["t_us", "truth_deg", "prediction_deg", "speed_kmh"])
            w.writerows((k, a, a + rng.normal(0, 2 + i), 30.0) for k, a in enumerate(truth))
        client.log_artifact(run_id, str(path))
    for key in ("resnet50_random", "resnet50_imagenet"):
        run_id = add_run(client, experiment, "table6", key, "all", 0, "f6", eva=0.5, rmse=5.0)
        for step in range(5):
            client.log_metric(run_id, "train/loss", 1.0 / (step + 1), step=step)
    table1 = collect(client, load_table_spec("table1"))
    table6 = collect(client, load_table_spec("table6"), "f6")
    out = tmp / "figs"
    out.mkdir()
    for path in (
        figure6(client, table1, out / "f6.png"),
        figure7(table1, out / "f7.png"),
        figure8(client, table6, out / "f8.png"),
    ):
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000


def test_relative_error_bins():
    truth = np.array([1.0, 3.0, 30.0, -30.0, 0.0])
    centres, medians = relative_error_by_angle(truth, truth * 1.5)
    assert np.nanmax(medians) == pytest.approx(0.5) and np.isnan(medians[-1])
    assert len(centres) == len(medians)


def test_a_random_init_fallback_never_stands_in_for_imagenet_weights(store):
    from evsteer.training.tracking import finished_run

    client, experiment, _ = store
    run_id = add_run(
        client,
        experiment,
        "table1",
        "50",
        "events",
        0,
        "s",
        eva=0.1,
        rmse=5.0,
        config_hash="abc",
        init_effective="random (ImageNet weights unavailable)",
    )
    fallback = {"config_hash": "abc", "init_effective": "random (ImageNet weights unavailable)"}
    assert finished_run(client, experiment, fallback).info.run_id == run_id
    assert finished_run(client, experiment, {"config_hash": "abc"}) is None  # weights available now: train again
    assert finished_run(client, experiment, {"config_hash": "other"}) is None


def test_the_estimate_counts_the_jobs_without_a_finished_run_and_times_them_from_the_store(store):
    client, experiment, tmp = store
    uri = f"sqlite:///{tmp}/mlflow.db"
    args = ["table=table1", "modality.window_ms=10,50", "seed=0,1"]
    done = job_tags(estimate_jobs(args)[0])  # this job has a finished run, which took 2 minutes
    run_id = client.create_run(experiment, start_time=1_000_000, tags=done).info.run_id
    client.log_metric(run_id, "test/rmse_deg", 5.0)
    client.set_terminated(run_id, "FINISHED", end_time=1_120_000)
    failed = client.create_run(experiment, start_time=0, tags=job_tags(estimate_jobs(args)[1])).info.run_id
    client.set_terminated(failed, "FAILED", end_time=3_600_000)  # neither done nor timed

    guess = estimate(uri, args)
    assert guess.jobs == 4 and dict(guess.to_train) == {("resnet50", "cpu"): 3}
    assert guess.duration() == "about 6.0 min"
    assert "4 runs in the grid, 3 to train, 1 already finished (a run of the same config)" in guess.describe()
    assert "3 x resnet50, 2.0 min each (mean of 1 finished resnet50 cpu runs in the store)" in guess.describe()
    measured = estimate(uri, ["table=table2", "model=resnet18", "modality=events"])  # no resnet18 run in the store
    assert measured.duration() == f"about {MEASURED_CPU_SECONDS['resnet18']:.0f} s"
    assert "measured cpu-preset time" in measured.describe()
    assert estimate(uri, ["table=table1", "preset=smoke", "modality.window_ms=10"]).duration() == "unknown"
