"""The paper's figures from the tracked runs: Fig. 6 and 7 from Table 1's sweep, Fig. 8 from Table 6's; and the
learning curve of our own study of the default's size."""

from __future__ import annotations

import csv
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mlflow.tracking import MlflowClient  # noqa: E402

from evsteer.tables.aggregate import TableResult  # noqa: E402

PREDICTIONS = "test_predictions.csv"
ANGLE_BINS = np.array([0, 2, 5, 10, 20, 40, 80, 180, 720], float)


def predictions(client: MlflowClient, run_id: str) -> tuple[np.ndarray, np.ndarray]:
    """(truth, prediction) in degrees from a run's test predictions artifact."""
    with tempfile.TemporaryDirectory() as tmp:
        path = client.download_artifacts(run_id, PREDICTIONS, tmp)
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
    return (np.array([float(r["truth_deg"]) for r in rows]), np.array([float(r["prediction_deg"]) for r in rows]))


def relative_error_by_angle(truth: np.ndarray, prediction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Median |prediction - truth| / |truth| per bin of |truth| (bins without samples are NaN)."""
    magnitude = np.abs(truth)
    nonzero = magnitude > 0
    relative = np.abs(prediction - truth)[nonzero] / magnitude[nonzero]
    which = np.digitize(magnitude[nonzero], ANGLE_BINS) - 1
    medians = np.array(
        [np.median(relative[which == b]) if np.any(which == b) else np.nan for b in range(len(ANGLE_BINS) - 1)]
    )
    return np.sqrt(ANGLE_BINS[:-1].clip(min=0.5) * ANGLE_BINS[1:]), medians


def _save(fig, result: TableResult, path: Path) -> Path:
    """Label the figure with where our numbers come from, write it as PNG and free it."""
    data = ", ".join(result.tag_values("dataset")) or "unknown data"
    fig.text(
        0.01,
        0.01,
        f"ours: {data}, preset {', '.join(result.tag_values('preset'))}, sweep {result.sweep_id}",
        fontsize=7,
        color="gray",
    )
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def figure6(client: MlflowClient, table1: TableResult, path: Path) -> Path:
    """Relative error against ground-truth steering angle, one line per integration time."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for row in table1.spec.rows:
        cell = table1.cells[(row.key, table1.spec.columns[0].key)]
        if not cell.runs:
            continue
        truth, pred = zip(*(predictions(client, r.info.run_id) for r in cell.runs))
        centres, medians = relative_error_by_angle(np.concatenate(truth), np.concatenate(pred))
        ax.plot(centres, medians, marker="o", label=f"T = {row.label}")
    ax.set(
        xscale="log",
        xlabel="|ground-truth steering angle| (deg)",
        ylabel="median relative error",
        title="Fig. 6: relative error vs ground-truth angle (ours)",
    )
    ax.legend()
    return _save(fig, table1, path)


def figure7(table1: TableResult, path: Path) -> Path:
    """RMSE against integration time, ours (mean ± std over seeds) and the paper's."""
    spec = table1.spec
    column = spec.columns[0].key
    times = np.array([float(r.key) for r in spec.rows])
    ours = [table1.cells[(r.key, column)] for r in spec.rows]
    mean = np.array([np.nan if c.mean("rmse_deg") is None else c.mean("rmse_deg") for c in ours])
    std = np.array([0.0 if c.std("rmse_deg") is None else c.std("rmse_deg") for c in ours])
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(times, [spec.paper[(r.key, column)][1] for r in spec.rows], "s--", label="paper (DDD17)")
    ax.errorbar(times, mean, yerr=std, fmt="o-", capsize=3, label="ours")
    ax.set(
        xscale="log", xlabel="integration time T (ms)", ylabel="RMSE (deg)", title="Fig. 7: RMSE vs integration time"
    )
    ax.set_xticks(times, [f"{t:g}" for t in times])
    ax.legend()
    return _save(fig, table1, path)


def figure8(client: MlflowClient, table6: TableResult, path: Path) -> Path:
    """Training loss per epoch of ResNet50 with and without ImageNet init."""
    fig, ax = plt.subplots(figsize=(6, 4))
    column = table6.spec.columns[0].key
    for key, label in (("resnet50_imagenet", "ImageNet init"), ("resnet50_random", "random init")):
        cell = table6.cells[(key, column)]
        if cell.unavailable:
            ax.plot([], [], " ", label=f"{label}: {cell.unavailable}")
        for run in cell.runs:
            history = sorted(client.get_metric_history(run.info.run_id, "train/loss"), key=lambda m: m.step)
            ax.plot(
                [m.step for m in history],
                [m.value for m in history],
                marker=".",
                label=f"{label} (seed {run.data.tags.get('seed')})",
            )
    ax.set(
        xlabel="training step",
        ylabel="training loss (normalised MSE)",
        title="Fig. 8: ResNet50 training loss, ImageNet vs random init",
    )
    ax.legend()
    return _save(fig, table6, path)


def learning_curve(study: TableResult, path: Path) -> Path:
    """Test EVA (mean ± std over seeds) and the linear probe's against minutes of driving, one line per input; the
    minutes are the number each row label starts with."""
    spec = study.spec
    minutes = np.array([float(r.label.split()[0]) for r in spec.rows])
    fig, ax = plt.subplots(figsize=(6, 4))
    for col in spec.columns:
        cells = [study.cells[(r.key, col.key)] for r in spec.rows]
        mean = np.array([np.nan if c.mean("eva") is None else c.mean("eva") for c in cells])
        std = np.array([0.0 if c.std("eva") is None else c.std("eva") for c in cells])
        line = ax.errorbar(minutes, mean, yerr=std, fmt="o-", capsize=3, label=f"{col.label} (ResNet18)")
        probe = np.array([np.nan if c.mean("eva", "probe") is None else c.mean("eva", "probe") for c in cells])
        ax.plot(minutes, probe, "x:", color=line[0].get_color(), label=f"{col.label} (linear probe)")
    ax.set(xlabel="minutes of driving per subset", ylabel="test EVA", title=spec.title)
    ax.set_xticks(minutes, [f"{m:g}" for m in minutes])
    ax.legend()
    return _save(fig, study, path)
