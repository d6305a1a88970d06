"""Statistics of the paper's results section.

* :func:`linear_fit` — least-squares line ``y = slope * x + intercept`` with R².
* :func:`split_rmse` — the paper's "10-fold RMSE using a 75/25 train/test
  split": ``n_splits`` random 75/25 splits (seeded), a line fitted on each
  training part, RMSE on its test part, averaged over the splits.
* :func:`spearman` — Spearman rank correlation of the finite pairs.

The mean with its Student-t confidence interval (the paper's error bars,
"95 % confidence intervals for the mean of the per-panicle scores") is
:func:`metrics.aggregate.mean_ci`, and :func:`metrics.aggregate.mean_ci_finite`
for table columns with gaps (what :func:`reports.analysis.ci_rows` applies).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

from reconstruct.check import InputError


@dataclass(frozen=True)
class LinearFit:
    """Least-squares line and its coefficient of determination."""

    slope: float
    """Change of y per unit of x."""
    intercept: float
    """y at x = 0."""
    r2: float
    """1 - SS_res / SS_tot on the fitted data."""
    n: int
    """Finite (x, y) pairs fitted."""

    def predict(self, x) -> np.ndarray:
        """``slope * x + intercept`` as float64, the shape of ``x``."""
        return self.slope * np.asarray(x, dtype=np.float64) + self.intercept


def _xy(x, y) -> tuple[np.ndarray, np.ndarray]:
    """``x`` and ``y`` as flat float64 arrays of equal length, the pairs with a non-finite member dropped."""
    x = np.asarray(x, dtype=np.float64).ravel()
    y = np.asarray(y, dtype=np.float64).ravel()
    if x.shape != y.shape:
        raise InputError(f"x and y must have the same length; got {len(x)} and {len(y)}")
    ok = np.isfinite(x) & np.isfinite(y)
    return x[ok], y[ok]


def linear_fit(x, y) -> LinearFit:
    """Fit ``y ≈ slope * x + intercept`` (non-finite pairs dropped; needs 2 distinct x)."""
    x, y = _xy(x, y)
    if len(x) < 2 or np.ptp(x) == 0:
        raise InputError(f"a linear fit needs at least 2 distinct x values; got {len(x)} points")
    slope, intercept = np.polyfit(x, y, 1)
    resid = y - (slope * x + intercept)
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - float(np.sum(resid**2)) / ss_tot if ss_tot > 0 else float("nan")
    return LinearFit(float(slope), float(intercept), r2, len(x))


def split_rmse(x, y, *, n_splits: int = 10, test_fraction: float = 0.25, seed: int = 0) -> float:
    """Mean test RMSE of a line fitted on random train/test splits (the paper's "10-fold RMSE").

    Each split draws ``round(test_fraction * n)`` (at least 1) test points
    without replacement from ``np.random.default_rng(seed)``; the rest (at least
    2) train the line. A split whose training part has a single distinct x is
    skipped (no line through it).
    """
    x, y = _xy(x, y)
    n = len(x)
    n_test = max(1, int(round(test_fraction * n)))
    if n - n_test < 2:
        raise InputError(
            f"split_rmse needs at least {n_test + 2} points for a {test_fraction:.0%} test split; got {n}"
        )
    rng = np.random.default_rng(seed)
    rmses = []
    for _ in range(n_splits):
        perm = rng.permutation(n)
        test, train = perm[:n_test], perm[n_test:]
        if np.ptp(x[train]) == 0:
            continue
        fit = linear_fit(x[train], y[train])
        rmses.append(float(np.sqrt(np.mean((fit.predict(x[test]) - y[test]) ** 2))))
    if not rmses:
        raise InputError("every training split had a single distinct x value")
    return float(np.mean(rmses))


def spearman(x, y) -> float:
    """Spearman rank correlation of the finite pairs (nan with fewer than 3, or a constant side)."""
    x, y = _xy(x, y)
    if len(x) < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return float("nan")
    return float(stats.spearmanr(x, y).statistic)
