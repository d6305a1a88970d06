"""Aggregation of per-seed scores: per image, per panicle, across panicles with a 95 % CI.

The paper's αβ-MSE and αβ-SSIM average ``(1/P) Σ_p (1/IK) Σ_i Σ_k score_ik``:
per panicle, the mean over every sampled seed of every image (an image with
fewer than K candidates contributes the seeds it has, so this is the plain
mean over the panicle's seeds, not a mean of image means); then the mean over
panicles, reported with a Student-t confidence interval of that mean (the
vertical bars of the paper's figures).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from reconstruct.check import InputError

CONFIDENCE = 0.95
"""Default confidence level of the interval around the across-panicle mean."""


class MeanCI(NamedTuple):
    """A mean with its Student-t confidence interval.

    mean : sample mean.  low, high : interval bounds (NaN when n < 2).
    n : number of values.  std : sample standard deviation (ddof 1; NaN when n < 2).
    confidence : the level, e.g. 0.95.
    """

    mean: float
    low: float
    high: float
    n: int
    std: float
    confidence: float


class ImageMeans(NamedTuple):
    """Per-image means of a per-seed column.

    images : (i,) the distinct image ids, ascending.
    means : (i,) float64.
    counts : (i,) int64 seeds per image.
    """

    images: np.ndarray
    means: np.ndarray
    counts: np.ndarray


def _values(values: Any, what: str = "values") -> np.ndarray:
    """Flatten to float64 and refuse NaN (a NaN score is a bug upstream, not a value to average)."""
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if np.isnan(v).any():
        raise InputError(f"{what} contain NaN ({int(np.isnan(v).sum())} of {v.size})")
    return v


def mean_ci(values: Iterable[float], *, confidence: float = CONFIDENCE) -> MeanCI:
    """Mean and two-sided Student-t interval ``mean ± t_{(1+c)/2, n-1} s / sqrt(n)``.

    Equals ``scipy.stats.t.interval(confidence, n - 1, loc=mean, scale=s / sqrt(n))``;
    the bounds are NaN for fewer than two values (no spread to estimate), and equal the
    mean when all values are equal.  Raises InputError for no values or NaN values.
    """
    if not 0.0 < confidence < 1.0:
        raise InputError(f"confidence must be in (0, 1); got {confidence!r}")
    v = _values(values if isinstance(values, np.ndarray) else list(values))
    n = int(v.size)
    if n == 0:
        raise InputError("mean_ci needs at least one value")
    m = float(v.mean())
    if n < 2:
        return MeanCI(m, math.nan, math.nan, n, math.nan, confidence)
    s = float(v.std(ddof=1))
    if s == 0.0:
        return MeanCI(m, m, m, n, 0.0, confidence)
    from scipy import stats  # here, not above: importing it costs `panicle score` (no interval) ~0.4 s

    lo, hi = stats.t.interval(confidence, n - 1, loc=m, scale=s / math.sqrt(n))
    return MeanCI(m, float(lo), float(hi), n, s, confidence)


def mean_ci_finite(values: Iterable[float], *, confidence: float = CONFIDENCE) -> MeanCI:
    """:func:`mean_ci` of the finite ``values``: a table column's gaps (NaN, ±inf) are left out first.

    Parameters
    ----------
    values : (n,) float, any shape (flattened); may hold NaN and ±inf.
    confidence : float, level of the interval, in (0, 1).

    Returns
    -------
    The :class:`MeanCI` of the finite values, ``n`` their number. With none left
    (an empty ``values`` included) ``MeanCI(nan, nan, nan, 0, nan, confidence)``
    rather than :func:`mean_ci`'s InputError, so that a table's group without
    values is a row of NaN.
    """
    if not 0.0 < confidence < 1.0:
        raise InputError(f"confidence must be in (0, 1); got {confidence!r}")
    v = np.asarray(values if isinstance(values, np.ndarray) else list(values), dtype=np.float64).reshape(-1)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return MeanCI(math.nan, math.nan, math.nan, 0, math.nan, confidence)
    return mean_ci(v, confidence=confidence)


def image_means(image_ids: Sequence, values: Sequence[float]) -> ImageMeans:
    """Mean of ``values`` per distinct image id (ids of any sortable type, e.g. frame indices)."""
    ids = np.asarray(image_ids)
    v = _values(values)
    if ids.shape != v.shape:
        raise InputError(f"image_ids and values must have the same length; got {ids.shape} and {v.shape}")
    uniq, inv = np.unique(ids, return_inverse=True)
    counts = np.bincount(inv, minlength=uniq.size)
    sums = np.bincount(inv, weights=v, minlength=uniq.size)
    return ImageMeans(uniq, sums / np.maximum(counts, 1), counts.astype(np.int64))


def panicle_mean(values: Sequence[float]) -> float:
    """``(1/IK) Σ_i Σ_k score_ik``: the mean over every sampled seed of the panicle (NaN for none)."""
    v = _values(values)
    return float(v.mean()) if v.size else math.nan


def across_panicles(
    per_panicle: Mapping[str, float] | Sequence[float] | Sequence[Any],
    metric: str | None = None,
    *,
    confidence: float = CONFIDENCE,
) -> MeanCI:
    """``(1/P) Σ_p`` with a confidence interval.

    ``per_panicle`` is a mapping panicle id -> score, a sequence of scores, or a sequence
    of result objects (e.g. :class:`metrics.panicle_score.PanicleScore`) with ``metric`` naming
    the attribute to take (``"ab_mse"``, ``"ab_ssim"``, ...).
    """
    items = list(per_panicle.values()) if isinstance(per_panicle, Mapping) else list(per_panicle)
    if metric is not None:
        try:
            items = [getattr(x, metric) for x in items]
        except AttributeError:
            raise InputError(f"results have no metric {metric!r}") from None
    if any(x is None for x in items):
        raise InputError(f"some panicles have no {metric or 'score'} (None)")
    return mean_ci(np.asarray(items, dtype=np.float64), confidence=confidence)
