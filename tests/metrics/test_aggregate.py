"""Aggregation of per-seed scores (metrics.aggregate): Student-t intervals against scipy, panicle and
image means."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from metrics import aggregate as A


@pytest.mark.parametrize("values", [[0.1, 0.4, 0.35, 0.2], list(np.random.default_rng(0).normal(5, 2, 37))])
@pytest.mark.parametrize("confidence", [0.95, 0.9])
def test_mean_ci_matches_scipy(values, confidence):
    ci = A.mean_ci(values, confidence=confidence)
    v = np.asarray(values)
    lo, hi = stats.t.interval(confidence, len(v) - 1, loc=v.mean(), scale=stats.sem(v))
    assert ci.mean == pytest.approx(v.mean()) and ci.low == pytest.approx(lo) and ci.high == pytest.approx(hi)
    assert ci.n == len(v) and ci.std == pytest.approx(v.std(ddof=1)) and ci.confidence == confidence


def test_mean_ci_degenerate_cases():
    one = A.mean_ci([3.0])
    assert one.mean == 3.0 and math.isnan(one.low) and math.isnan(one.high)
    same = A.mean_ci([2.0, 2.0, 2.0])
    assert (same.low, same.high) == (2.0, 2.0)
    with pytest.raises(ValueError, match="at least one value"):
        A.mean_ci([])
    with pytest.raises(ValueError, match="NaN"):
        A.mean_ci([1.0, float("nan")])


def test_panicle_mean_is_over_all_seeds_not_image_means():
    image = np.array([0, 0, 0, 1, 2, 2])
    vals = np.array([1.0, 2.0, 3.0, 10.0, 4.0, 6.0])
    assert A.panicle_mean(vals) == pytest.approx(26 / 6)  # (1/IK) Σ_i Σ_k
    im = A.image_means(image, vals)
    assert (
        im.images.tolist() == [0, 1, 2]
        and im.means.tolist() == [2.0, 10.0, 5.0]
        and im.counts.tolist() == [3, 1, 2]
    )


def test_across_panicles_accepts_mappings_and_results():
    ci = A.across_panicles({"p1": 0.1, "p2": 0.3, "p3": 0.2})
    assert ci.mean == pytest.approx(0.2) and ci.n == 3

    class R:
        def __init__(self, m):
            self.ab_mse = m

    ci2 = A.across_panicles([R(0.1), R(0.3), R(0.2)], "ab_mse")
    assert ci2 == ci
    with pytest.raises(ValueError, match="no metric 'nope'"):
        A.across_panicles([R(0.1)], "nope")
