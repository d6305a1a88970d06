"""The report's verdict: which pipeline variant is best by the true error, and whether each score agrees.

Pure functions over the run's ``ablation.csv`` (one row per panicle x variant),
``ablation_summary.csv`` (each variant's mean and 95 % CI over panicles) and
``validation.csv`` (Spearman correlations); :mod:`reports.sections.verdict`
turns the result into the top of the page.

* The best variant is the one with the lowest mean true error in
  ``ablation_summary.csv``. A variant is *not distinguishable* from it when the
  95 % Student-t CI of its paired per-panicle difference to the best includes 0
  (panicles are the replicates; :func:`metrics.aggregate.mean_ci_finite`).
* For each score, its ranking of the variants is by its mean in
  ``ablation_summary.csv`` (best first: lowest for the MSEs, highest for SSIM and
  PSNR). Its agreement with the true error is the within-panicle Spearman
  correlation of ``validation.csv`` (row ``ablation-within``), signed so that
  +1 means "ranks the variants of a panicle exactly as the true error does";
  its 95 % CI is the Student-t interval over the panicles' own correlations
  (their mean is the ``validation.csv`` value), cut to [-1, 1].
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import pandas as pd

from metrics.aggregate import mean_ci_finite
from metrics.score_fields import LOWER_IS_BETTER
from reports.stats import spearman

VERDICT_ERROR = "trans_mm_median"
"""The true error the verdict ranks the variants by: each panicle's median camera translation error (mm)."""

VERDICT_SCORES = ("ab_mse", "ab_ssim", "psnr", "lovo_ab_mse", "lovo_ab_ssim", "rel_ab_mse", "lovo_rel_ab_mse")
"""The scores the verdict table judges, in its row order (those with values in the run)."""

VERDICT_COLUMNS = (
    "score",
    "best_variant",
    "same_best",
    "same_ranking",
    "rank_rho",
    "within_rho",
    "within_ci_low",
    "within_ci_high",
    "n_panicles",
    "noise_within_rho",
    "trust",
)
"""The columns of ``verdict.csv``: per score its best variant, whether it is the true error's best, whether
its whole ranking of the variant means is the true error's, the Spearman correlation of the variant means
with the true error's (signed, +1 = same order), the within-panicle correlation with its 95 % CI over
panicles and their number, the noise harness's within-panicle correlation with the true error (signed; NaN
without noise), and the trust rule's word (:func:`trust_word`)."""


def agreement_sign(metric: str) -> float:
    """+1 for a score where lower is better, -1 where higher is: its raw correlation with an error times
    this is +1 when it ranks exactly like the error."""
    return 1.0 if LOWER_IS_BETTER[metric] else -1.0


def ranking(means: pd.Series, metric: str | None = None) -> list[str]:
    """The variants (index of ``means``) best first: ascending means for an error or a lower-is-better
    score (``metric`` None or :data:`LOWER_IS_BETTER`), descending otherwise; NaN means left out, ties
    in the given order."""
    m = pd.to_numeric(means, errors="coerce").dropna()
    if metric is not None and not LOWER_IS_BETTER[metric]:
        m = -m
    return list(m.sort_values(kind="stable").index)


def trust_word(rho: float, low: float) -> str:
    """``yes`` when the signed within-panicle correlation's CI lies above 0, ``weak`` when only its mean
    does (or there is no CI), ``no`` when the mean is at or below 0, ``n/a`` without a value."""
    if not math.isfinite(rho):
        return "n/a"
    if rho <= 0:
        return "no"
    return "yes" if math.isfinite(low) and low > 0 else "weak"


class BestVariant(NamedTuple):
    """The variant with the lowest mean true error, and the variants tied with it."""

    variant: str
    """Lowest mean true error in ``ablation_summary.csv``."""
    mean: float
    """Its mean true error over panicles (the error's unit)."""
    ci_low: float
    """Lower bound of its 95 % CI."""
    ci_high: float
    """Upper bound of its 95 % CI."""
    tied: list[str]
    """The other variants whose paired difference to it has a 95 % CI that includes 0."""
    order: list[str]
    """Every variant, best first by mean true error."""


def summary_means(summary: pd.DataFrame, metric: str) -> pd.Series:
    """Variant -> mean of ``metric`` (``<metric>_mean`` of ``ablation_summary.csv``; NaN where absent)."""
    col = f"{metric}_mean"
    s = summary.set_index("variant")
    return pd.to_numeric(s[col], errors="coerce") if col in s.columns else pd.Series(np.nan, index=s.index)


def best_variant(
    ablation: pd.DataFrame, summary: pd.DataFrame, error: str = VERDICT_ERROR
) -> BestVariant | None:
    """The :class:`BestVariant` by ``error``; None where no variant has a finite mean error.

    Parameters
    ----------
    ablation : pandas.DataFrame, ``ablation.csv`` (``panicle``, ``variant``, ``error`` columns).
    summary : pandas.DataFrame, ``ablation_summary.csv`` (``variant``, ``<error>_mean``, ``_ci_low``,
        ``_ci_high``).
    error : str, the true-error column.
    """
    order = ranking(summary_means(summary, error))
    if not order:
        return None
    best = order[0]
    row = summary.set_index("variant").loc[best]
    wide = ablation.pivot_table(index="panicle", columns="variant", values=error, aggfunc="mean")
    tied = []
    for v in order[1:]:
        if v in wide.columns and best in wide.columns:
            ci = mean_ci_finite((wide[v] - wide[best]).to_numpy(float))
            if ci.n >= 2 and math.isfinite(ci.low) and ci.low <= 0:
                tied.append(v)
    return BestVariant(
        best,
        float(row[f"{error}_mean"]),
        float(row.get(f"{error}_ci_low", math.nan)),
        float(row.get(f"{error}_ci_high", math.nan)),
        tied,
        order,
    )


def within_rhos(ablation: pd.DataFrame, metric: str, error: str) -> np.ndarray:
    """Each panicle's Spearman correlation of ``metric`` with ``error`` over its variants (finite ones,
    panicles in order of first appearance; :func:`reports.stats.spearman`, as ``panicle validate``)."""
    out = []
    for _, g in ablation.groupby("panicle", sort=False):
        r = spearman(
            pd.to_numeric(g[error], errors="coerce").to_numpy(float),
            pd.to_numeric(g[metric], errors="coerce").to_numpy(float),
        )
        if math.isfinite(r):
            out.append(r)
    return np.array(out, dtype=np.float64)


def _validation_value(validation: pd.DataFrame | None, source: str, metric: str, against: str) -> float:
    """The ``spearman`` of one row of ``validation.csv`` (NaN where the table or the row is absent)."""
    if validation is None:
        return math.nan
    sel = validation[
        (validation["source"] == source)
        & (validation["metric"] == metric)
        & (validation["against"] == against)
    ]
    return float(sel["spearman"].iloc[0]) if len(sel) else math.nan


def verdict_rows(
    ablation: pd.DataFrame,
    summary: pd.DataFrame,
    validation: pd.DataFrame | None,
    best: BestVariant | None,
    error: str = VERDICT_ERROR,
    scores: Sequence[str] = VERDICT_SCORES,
) -> pd.DataFrame:
    """One row per score with values (:data:`VERDICT_COLUMNS`).

    Parameters
    ----------
    ablation, summary : pandas.DataFrame, ``ablation.csv`` and ``ablation_summary.csv``.
    validation : pandas.DataFrame or None, ``validation.csv``; the within-panicle correlation is taken
        from its ``ablation-within`` row where it has one (else recomputed from ``ablation``, the same
        number), the noise column from ``noise-within``.
    best : BestVariant or None, :func:`best_variant`; None (no true error) leaves the agreement
        columns NaN or empty.
    error : str, the true-error column.
    scores : sequence of str, the scores to judge, in row order.
    """
    rows = []
    err_means = summary_means(summary, error)
    for m in scores:
        means = summary_means(summary, m)
        order = ranking(means, m)
        if not order:
            continue
        row: dict = {c: math.nan for c in VERDICT_COLUMNS}
        row.update(score=m, best_variant=order[0], same_best="", same_ranking="", trust="n/a")
        if best is not None:
            sign = agreement_sign(m)
            both = err_means.notna() & means.notna()
            row["same_best"] = "yes" if order[0] == best.variant else "no"
            row["same_ranking"] = (
                "yes" if [v for v in order if both[v]] == [v for v in best.order if both[v]] else "no"
            )
            row["rank_rho"] = spearman(err_means[both].to_numpy(float), sign * means[both].to_numpy(float))
            rhos = sign * within_rhos(ablation, m, error)
            ci = mean_ci_finite(rhos)
            recorded = _validation_value(validation, "ablation-within", m, error)
            row["within_rho"] = sign * recorded if math.isfinite(recorded) else ci.mean
            row["within_ci_low"], row["within_ci_high"] = max(ci.low, -1.0), min(ci.high, 1.0)
            row["n_panicles"] = ci.n
            row["noise_within_rho"] = sign * _validation_value(validation, "noise-within", m, error)
            row["trust"] = trust_word(row["within_rho"], row["within_ci_low"])
        rows.append(row)
    return pd.DataFrame(rows, columns=list(VERDICT_COLUMNS))
