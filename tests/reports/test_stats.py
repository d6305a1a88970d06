"""reports.stats (and metrics.aggregate.mean_ci, which the report applies through mean_ci_finite) against
scikit-learn and scipy."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats
from sklearn.linear_model import LinearRegression
from sklearn.metrics import mean_squared_error, r2_score
from sklearn.model_selection import ShuffleSplit

from metrics.aggregate import mean_ci
from reports.stats import linear_fit, spearman, split_rmse


@pytest.fixture()
def xy():
    rng = np.random.default_rng(3)
    x = rng.uniform(1000, 4000, 40)
    return x, 0.8 * x + 150 + rng.normal(0, 120, 40)


def test_linear_fit_matches_sklearn(xy):
    x, y = xy
    fit = linear_fit(x, y)
    lr = LinearRegression().fit(x[:, None], y)
    assert fit.slope == pytest.approx(lr.coef_[0], rel=1e-9)
    assert fit.intercept == pytest.approx(lr.intercept_, rel=1e-9)
    assert fit.r2 == pytest.approx(r2_score(y, lr.predict(x[:, None])), rel=1e-9)


def test_split_rmse_is_mean_of_test_rmses(xy):
    """Same as fitting on each of 10 random 75/25 splits, the way sklearn would."""
    x, y = xy
    got = split_rmse(x, y, n_splits=10, seed=5)
    rng = np.random.default_rng(5)
    want = []
    for _ in range(10):
        perm = rng.permutation(len(x))
        te, tr = perm[:10], perm[10:]
        lr = LinearRegression().fit(x[tr, None], y[tr])
        want.append(np.sqrt(mean_squared_error(y[te], lr.predict(x[te, None]))))
    assert got == pytest.approx(np.mean(want), rel=1e-9)
    # and a ShuffleSplit of the same sizes gives a figure of the same size
    ss = [
        np.sqrt(mean_squared_error(y[te], LinearRegression().fit(x[tr, None], y[tr]).predict(x[te, None])))
        for tr, te in ShuffleSplit(10, test_size=0.25, random_state=0).split(x)
    ]
    assert got == pytest.approx(np.mean(ss), rel=0.3)
    assert split_rmse(x, y, seed=5) == got  # seeded: identical


def test_mean_ci_matches_scipy():
    v = np.array([0.31, 0.35, 0.29, 0.4, 0.33, 0.37])
    ci = mean_ci(v)
    lo, hi = stats.t.interval(0.95, len(v) - 1, loc=v.mean(), scale=stats.sem(v))
    assert (ci.low, ci.high) == pytest.approx((lo, hi), rel=1e-12)
    assert np.isnan(mean_ci([1.0]).low) and mean_ci([1.0]).mean == 1.0


def test_spearman_matches_scipy(xy):
    x, y = xy
    assert spearman(x, y) == pytest.approx(stats.spearmanr(x, y).statistic, rel=1e-12)
    assert spearman([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)


def test_bad_input():
    with pytest.raises(ValueError, match="same length"):
        linear_fit([1, 2], [1])
    with pytest.raises(ValueError, match="distinct x"):
        linear_fit([1, 1, 1], [1, 2, 3])
    with pytest.raises(ValueError, match="at least"):
        split_rmse([1, 2], [1, 2])
