"""The linear probe: pooling, ridge regression against scikit-learn, the choice of alpha, and evsteer-probe."""

from __future__ import annotations

import re
import subprocess
import sys

import numpy as np
import pytest
import torch
from sklearn.linear_model import Ridge
from sklearn.preprocessing import StandardScaler
from steering_fakes import FakePreparedData

from evsteer.metrics import rmse
from evsteer.probe import fit_ridge, linear_probe, pool, pooled_features, select_alpha

ALPHAS = [1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0, 1e3, 1e4]


def test_pool_averages_each_channel_over_the_grid_channel_major():
    image = np.arange(16, dtype=np.float32).reshape(4, 4)
    inputs = np.stack([image, -image])[None]  # (1, 2, 4, 4)
    np.testing.assert_array_equal(pool(inputs, (2, 2)), [[2.5, 4.5, 10.5, 12.5, -2.5, -4.5, -10.5, -12.5]])
    np.testing.assert_array_equal(pool(inputs, (1, 1)), [[7.5, -7.5]])
    np.testing.assert_array_equal(pool(inputs, (4, 4)), inputs.reshape(1, -1))


def test_pool_overlaps_its_cells_where_the_size_does_not_divide_as_adaptive_average_pooling():
    row = np.array([[[[0.0, 1.0, 2.0]]]])  # 1 x 3 pixels into 1 x 2 cells: pixels 0-1 and 1-2
    np.testing.assert_array_equal(pool(row, (1, 2)), [[0.5, 1.5]])
    inputs = np.random.default_rng(0).random((3, 2, 64, 86), dtype=np.float32)
    expected = torch.nn.functional.adaptive_avg_pool2d(torch.from_numpy(inputs), (4, 4)).numpy().reshape(3, -1)
    np.testing.assert_allclose(pool(inputs, (4, 4)), expected, rtol=1e-6)
    with pytest.raises(ValueError, match="cannot pool 3 pixels into 4 cells"):
        pool(row, (1, 4))


def regression_problem(seed: int = 0, n: int = 60, features: int = 20):
    """Few noisy samples of many correlated features: the best penalty on held-out data lies inside the grid."""
    rng = np.random.default_rng(seed)
    mixing = rng.normal(size=(features, features))
    x = rng.normal(size=(3 * n, features)) @ mixing + rng.normal(3.0, 1.0, features)
    y = x @ rng.normal(size=features) * 0.1 + rng.normal(0, 4.0, 3 * n) + 2.0
    return x[:n], y[:n], x[n:], y[n:]


@pytest.mark.parametrize("alpha", [1e-3, 1.0, 250.0])
def test_fit_ridge_equals_scikit_learn_ridge(alpha):
    x, y, x_new, _ = regression_problem()
    ours = fit_ridge(x, y, alpha)
    theirs = Ridge(alpha=alpha).fit(x, y)
    np.testing.assert_allclose(ours.coef, theirs.coef_, rtol=1e-7, atol=1e-10)
    assert ours.intercept == pytest.approx(theirs.intercept_, rel=1e-7)
    np.testing.assert_allclose(ours.predict(x_new), theirs.predict(x_new), rtol=1e-7, atol=1e-9)


def test_select_alpha_is_the_brute_force_validation_choice():
    x, y, x_val, y_val = regression_problem()
    errors = [rmse(y_val, Ridge(alpha=a).fit(x, y).predict(x_val)) for a in ALPHAS]
    expected = ALPHAS[int(np.argmin(errors))]
    assert expected not in (ALPHAS[0], ALPHAS[-1])  # an inner choice: the test tells the penalties apart
    chosen = select_alpha(x, y, x_val, lambda p: rmse(y_val, p), list(reversed(ALPHAS)))
    assert chosen.alpha == expected
    np.testing.assert_allclose(chosen.coef, Ridge(alpha=expected).fit(x, y).coef_, rtol=1e-7, atol=1e-10)
    with pytest.raises(ValueError, match="probe.alphas is empty"):
        select_alpha(x, y, x_val, lambda p: rmse(y_val, p), [])


def test_linear_probe_fits_the_training_split_and_equals_a_scikit_learn_pipeline():
    data = FakePreparedData(channels=2, n={"train": 200, "val": 60, "test": 80})  # label: left minus right half
    result = linear_probe(data, (4, 4), ALPHAS)
    assert result.n_features == 32 and result.n_samples == {"train": 200, "val": 60, "test": 80}
    assert result.scores["test"]["eva"] > 0.9  # linear in the pooled halves: the probe gets it
    features = {s: pooled_features(data.split(s), (4, 4)) for s in ("train", "val", "test")}
    scaler = StandardScaler().fit(features["train"])
    ridge = Ridge(alpha=result.alpha).fit(scaler.transform(features["train"]), data.split("train").labels_norm)
    test_deg = data.denormalize(ridge.predict(scaler.transform(features["test"])))
    assert result.scores["test"]["rmse_deg"] == pytest.approx(rmse(data.split("test").labels_deg, test_deg), rel=1e-6)
    metrics = result.metrics()
    assert metrics["probe/test/eva"] == result.scores["test"]["eva"] and metrics["probe/alpha"] == result.alpha
    assert {f"probe/{s}/{m}" for s in ("train", "val", "test") for m in ("eva", "rmse_deg")} < set(metrics)


def test_evsteer_probe_prints_train_val_and_test_eva_on_the_smoke_dataset(tmp_path):
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "evsteer.cli.probe",
            "subset=day_sun",
            "modality=events",
            "preset=smoke",
            "probe.grid=[2,3]",
            f"paths.root_dir={tmp_path}",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert "synthetic / day_sun / events 50 ms / preparation cpu / preset smoke" in out.stdout
    assert "average-pooled to 2 x 3 (12 features)" in out.stdout  # events: 2 channels
    for split in ("train", "val", "test"):
        assert re.search(rf"^  {split} +\d+ +-?\d+\.\d{{3}} +\d+\.\d{{2}}°$", out.stdout, re.M), out.stdout
