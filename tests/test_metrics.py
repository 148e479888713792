import numpy as np
import pytest
from sklearn.metrics import explained_variance_score, mean_squared_error

from evsteer.metrics import explained_variance, rmse


@pytest.mark.parametrize("seed", range(5))
def test_metrics_equal_sklearn(seed):
    rng = np.random.default_rng(seed)
    truth = rng.normal(0, 20, 500)
    pred = truth * rng.uniform(0.2, 1.2) + rng.normal(rng.uniform(-3, 3), 5, 500)
    assert rmse(truth, pred) == pytest.approx(np.sqrt(mean_squared_error(truth, pred)), rel=1e-12)
    assert explained_variance(truth, pred) == pytest.approx(explained_variance_score(truth, pred), rel=1e-10)


def test_eva_ignores_a_constant_offset_but_rmse_does_not():
    truth = np.linspace(-10, 10, 50)
    assert explained_variance(truth, truth + 4.0) == pytest.approx(1.0)
    assert rmse(truth, truth + 4.0) == pytest.approx(4.0)


@pytest.mark.parametrize("pred", [np.full(10, 3.0), np.arange(10.0)])
def test_eva_constant_truth_follows_sklearn(pred):
    truth = np.full(10, 3.0)
    assert explained_variance(truth, pred) == explained_variance_score(truth, pred)


def test_metrics_refuse_mismatched_or_empty_input():
    with pytest.raises(ValueError, match="10 values but y_pred has 9"):
        rmse(np.zeros(10), np.zeros(9))
    with pytest.raises(ValueError, match="empty"):
        explained_variance([], [])
