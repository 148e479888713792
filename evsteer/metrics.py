"""Steering metrics of the paper (Section 4.3), in degrees: RMSE and explained variance (EVA)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def _pair(y_true: ArrayLike, y_pred: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(y_true, dtype=np.float64).ravel()
    p = np.asarray(y_pred, dtype=np.float64).ravel()
    if t.shape != p.shape:
        raise ValueError(f"y_true has {t.size} values but y_pred has {p.size}")
    if t.size == 0:
        raise ValueError("metrics of an empty set of predictions are undefined")
    return t, p


def rmse(y_true: ArrayLike, y_pred: ArrayLike) -> float:
    """Root-mean-squared error, eq. (5)."""
    t, p = _pair(y_true, y_pred)
    return float(np.sqrt(np.mean((p - t) ** 2)))


def explained_variance(y_true: ArrayLike, y_pred: ArrayLike) -> float:
    """EVA = 1 - Var(pred - true) / Var(true), eq. (6).

    Equal to sklearn's ``explained_variance_score`` for 1-D input, including its convention for a constant
    ``y_true``: 1.0 when the residuals are constant too, else 0.0.
    """
    t, p = _pair(y_true, y_pred)
    residual_var = np.var(t - p)
    true_var = np.var(t)
    if true_var == 0.0:
        return 1.0 if residual_var == 0.0 else 0.0
    return float(1.0 - residual_var / true_var)


def steering_metrics(y_true: ArrayLike, y_pred: ArrayLike) -> dict[str, float]:
    """The metrics every evaluation reports, by the names they are logged under: ``rmse_deg`` and ``eva``."""
    return {"rmse_deg": rmse(y_true, y_pred), "eva": explained_variance(y_true, y_pred)}
