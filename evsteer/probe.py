"""A linear probe: ridge regression on the prepared inputs average-pooled to a small grid, a floor for the CNNs.

It fits on the training split of the same prepared samples the CNN trains on (labels normalised as the CNN's,
predictions de-normalised to degrees), standardises the pooled features on the training split, chooses the ridge
penalty by the validation RMSE (as the CNN's best checkpoint is chosen; never on test) and reports each split's
RMSE and EVA with the project's metrics. Closed form in NumPy: seconds, no GPU.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from evsteer.metrics import rmse, steering_metrics

if TYPE_CHECKING:
    from evsteer.data.samples import PreparedData, SampleSet

SPLITS = ("train", "val", "test")
READ_BATCH = 256  # samples read from the cache at once


def grid_bounds(size: int, cells: int) -> list[tuple[int, int]]:
    """Pixel ranges of ``cells`` bins over ``size`` pixels: bin i spans floor(i * size / cells) to
    ceil((i + 1) * size / cells), as adaptive average pooling does; bins overlap by a pixel where size does not
    divide."""
    if not 1 <= cells <= size:
        raise ValueError(f"cannot pool {size} pixels into {cells} cells")
    return [((i * size) // cells, -(-((i + 1) * size) // cells)) for i in range(cells)]


def pool(inputs: np.ndarray, grid: Sequence[int]) -> np.ndarray:
    """(n, C, H, W) inputs -> (n, C * rows * columns) features: each channel's mean over each cell of a rows x
    columns grid, channel-major then row-major."""
    rows, columns = grid
    _, _, height, width = inputs.shape
    cells = [
        inputs[:, :, top:bottom, left:right].mean(axis=(2, 3), dtype=np.float64)
        for top, bottom in grid_bounds(height, rows)
        for left, right in grid_bounds(width, columns)
    ]
    return np.stack(cells, axis=2).reshape(len(inputs), -1)


def pooled_features(samples: SampleSet, grid: Sequence[int]) -> np.ndarray:
    """The pooled inputs of every sample of a split, read from the cache a batch at a time."""
    index = np.arange(len(samples))
    return np.concatenate([pool(samples.inputs(index[at : at + READ_BATCH]), grid) for at in index[::READ_BATCH]])


@dataclass(frozen=True)
class Standardizer:
    """Feature-wise centring and scaling fitted on one set (the training split); constant features keep scale 1."""

    mean: np.ndarray
    scale: np.ndarray

    @classmethod
    def fit(cls, x: np.ndarray) -> Standardizer:
        scale = x.std(axis=0)
        return cls(x.mean(axis=0), np.where(scale > 0, scale, 1.0))

    def transform(self, x: np.ndarray) -> np.ndarray:
        return (x - self.mean) / self.scale


@dataclass(frozen=True)
class RidgeFit:
    """A fitted ridge regression: ``y = x @ coef + intercept``."""

    coef: np.ndarray
    intercept: float
    alpha: float

    def predict(self, x: np.ndarray) -> np.ndarray:
        return x @ self.coef + self.intercept


def fit_ridge(x: np.ndarray, y: np.ndarray, alpha: float) -> RidgeFit:
    """Minimise ||y - x w - b||^2 + alpha ||w||^2 in closed form, the intercept b unpenalised (scikit-learn's
    ``Ridge(alpha)``)."""
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    x_mean, y_mean = x.mean(axis=0), y.mean()
    centred = x - x_mean
    gram = centred.T @ centred + alpha * np.eye(x.shape[1])
    coef = np.linalg.solve(gram, centred.T @ (y - y_mean))
    return RidgeFit(coef, float(y_mean - x_mean @ coef), float(alpha))


def select_alpha(
    x_train: np.ndarray,
    y_train: np.ndarray,
    x_val: np.ndarray,
    val_error: Callable[[np.ndarray], float],
    alphas: Sequence[float],
) -> RidgeFit:
    """The fit on the training set whose predictions on ``x_val`` have the least ``val_error``; the smallest such
    alpha among equals."""
    if not alphas:
        raise ValueError("no ridge penalties to choose from (probe.alphas is empty)")
    fits = [fit_ridge(x_train, y_train, alpha) for alpha in sorted(alphas)]
    errors = [val_error(fit.predict(x_val)) for fit in fits]
    return fits[int(np.argmin(errors))]


@dataclass(frozen=True)
class ProbeResult:
    """What the probe found: the grid, the chosen penalty, and per split its sample count, RMSE and EVA."""

    grid: tuple[int, int]
    alpha: float
    n_features: int
    n_samples: dict[str, int]
    scores: dict[str, dict[str, float]]  # split -> {"rmse_deg": ..., "eva": ...}

    def metrics(self) -> dict[str, float]:
        """As logged to MLflow: ``probe/<split>/<metric>`` (the CNN's names under ``probe/``) and ``probe/alpha``."""
        found = {
            f"probe/{split}/{name}": value for split, scores in self.scores.items() for name, value in scores.items()
        }
        return {**found, "probe/alpha": self.alpha}

    def report(self) -> list[str]:
        """A few readable lines: what was fitted, then one line per split."""
        rows, columns = self.grid
        lines = [
            f"linear probe: ridge regression on the inputs average-pooled to {rows} x {columns} "
            f"({self.n_features} features), alpha {self.alpha:g} (least validation RMSE)",
            f"  {'split':<6} {'samples':>8} {'EVA':>7} {'RMSE':>8}",
        ]
        for split, scores in self.scores.items():
            lines.append(f"  {split:<6} {self.n_samples[split]:>8} {scores['eva']:>7.3f} {scores['rmse_deg']:>7.2f}°")
        return lines


def linear_probe(data: PreparedData, grid: Sequence[int], alphas: Sequence[float]) -> ProbeResult:
    """Fit the probe on ``data``'s training split, choose alpha on its validation split, score every split."""
    for split in SPLITS:
        if len(data.split(split)) == 0:
            raise ValueError(f"the {split} split has no samples (see the preparation config and the dataset)")
    raw = {split: pooled_features(data.split(split), grid) for split in SPLITS}
    standardizer = Standardizer.fit(raw["train"])
    features = {split: standardizer.transform(x) for split, x in raw.items()}
    truth = {split: np.asarray(data.split(split).labels_deg, np.float64) for split in SPLITS}

    def degrees(predictions: np.ndarray) -> np.ndarray:
        return np.asarray(data.denormalize(predictions), np.float64)

    fit = select_alpha(
        features["train"],
        data.split("train").labels_norm,
        features["val"],
        lambda predictions: rmse(truth["val"], degrees(predictions)),
        alphas,
    )
    scores = {split: steering_metrics(truth[split], degrees(fit.predict(features[split]))) for split in SPLITS}
    rows, columns = grid
    return ProbeResult(
        grid=(int(rows), int(columns)),
        alpha=fit.alpha,
        n_features=features["train"].shape[1],
        n_samples={split: len(data.split(split)) for split in SPLITS},
        scores=scores,
    )
