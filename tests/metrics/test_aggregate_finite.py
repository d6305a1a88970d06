"""metrics.aggregate.mean_ci_finite: mean_ci of a table column's finite values, NaN rows for none."""

from __future__ import annotations

import math

import numpy as np
import pytest

from metrics.aggregate import MeanCI, mean_ci, mean_ci_finite
from reconstruct.check import InputError


def _is_all_nan(ci: MeanCI) -> bool:
    """Whether mean, bounds and std of ``ci`` are all NaN."""
    return all(math.isnan(x) for x in (ci.mean, ci.low, ci.high, ci.std))


def test_is_mean_ci_of_the_finite_values():
    """NaN and ±inf are left out; the result is mean_ci's on the rest, exactly."""
    v = np.array([0.31, np.nan, 0.35, np.inf, 0.29, -np.inf, 0.4])
    got = mean_ci_finite(v)
    assert got == mean_ci([0.31, 0.35, 0.29, 0.4]) and got.n == 4
    assert mean_ci_finite(v, confidence=0.9) == mean_ci([0.31, 0.35, 0.29, 0.4], confidence=0.9)


def test_without_gaps_equals_mean_ci():
    v = np.random.default_rng(0).normal(5, 2, 37)
    assert mean_ci_finite(v) == mean_ci(v)
    assert mean_ci_finite(list(v)) == mean_ci(v)  # a list as well as an array
    assert mean_ci_finite(v.reshape(37, 1)) == mean_ci(v)  # any shape, flattened


@pytest.mark.parametrize(
    "values", [[], np.array([], dtype=np.float64), [np.nan], [np.nan, np.inf, -np.inf]], ids=repr
)
def test_no_finite_value_is_an_all_nan_result_with_n_0(values):
    """Where mean_ci raises (no value), the result is a row of NaN with n = 0 and the level asked for."""
    ci = mean_ci_finite(values, confidence=0.9)
    assert ci.n == 0 and _is_all_nan(ci) and ci.confidence == 0.9
    assert mean_ci_finite(values).confidence == 0.95


def test_one_finite_value_has_nan_bounds():
    ci = mean_ci_finite([np.nan, 2.5])
    assert (ci.mean, ci.n) == (2.5, 1) and math.isnan(ci.low) and math.isnan(ci.high) and math.isnan(ci.std)


@pytest.mark.parametrize("confidence", [0.0, 1.0, 95.0])
def test_bad_confidence_raises_even_without_values(confidence):
    for values in ([1.0, 2.0], []):
        with pytest.raises(InputError, match=r"confidence must be in \(0, 1\)"):
            mean_ci_finite(values, confidence=confidence)
