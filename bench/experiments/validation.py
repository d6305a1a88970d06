"""Metric validation: how well each score ranks reconstructions by their true error (Spearman).

Over all panicles x scales (noise, per-trial means) and over all panicles x variants (ablation); for
noise also between the scale and each metric's per-panicle means (the paper's "response to
introduced noise").  A good metric has positive correlation where lower is better (the MSEs) and
negative where higher is better (SSIM, PSNR).  Sources ``noise`` / ``ablation`` pool all panicles;
``noise-within`` / ``ablation-within`` are the mean over panicles of each panicle's own correlation
(n = panicles with at least three rows), which leaves out the differences between panicles'
baseline scores.  ``ablation-ceiling`` is the pooled correlation a metric would reach if it ranked
every panicle's rows perfectly while keeping each panicle's own set of scores (its values
re-assigned in the order of the true error, increasing where lower is better, decreasing where
higher is): what the panicles' differing baselines leave attainable.
"""

from __future__ import annotations

import numpy as np

from bench.experiments.tables import TRUE_ERRORS
from metrics.score_fields import LOWER_IS_BETTER
from reports.stats import spearman

VALIDATION_METRICS = (
    "ab_mse",
    "ab_ssim",
    "lovo_ab_mse",
    "lovo_ab_ssim",
    "psnr",
    "rel_ab_mse",
    "lovo_rel_ab_mse",
)
"""The scores validated, in the row order of ``validation.csv`` (the same set as
:data:`bench.experiments.scoring.SCORES`, in an order of their own)."""
VALIDATION_COLUMNS = ("source", "metric", "against", "n", "spearman")
"""The columns of ``validation.csv``."""


def rho(rows: list[dict], m: str, against: str) -> float | None:
    """Spearman correlation of ``m`` with ``against`` over ``rows``; None where a row lacks either,
    NaN with fewer than three rows."""
    x = [r.get(against) for r in rows]
    y = [r.get(m) for r in rows]
    if any(v is None for v in x + y):
        return None
    return spearman(np.array(x, float), np.array(y, float))  # nan with fewer than 3 pairs


def _row(source: str, m: str, against: str, n: int, value: float | None) -> dict:
    return {"source": source, "metric": m, "against": against, "n": n, "spearman": value}


def by_panicle(rows: list[dict]) -> dict[str, list[dict]]:
    """The rows of each panicle, panicles in the order they first appear."""
    by: dict[str, list[dict]] = {}
    for r in rows:
        by.setdefault(str(r["panicle"]), []).append(r)
    return by


def pooled(source: str, rows: list[dict], against: str) -> list[dict]:
    """One row per metric: its correlation over all ``rows``."""
    out = []
    for m in VALIDATION_METRICS:
        value = rho(rows, m, against)
        if value is not None:
            out.append(_row(source, m, against, len(rows), value))
    return out


def within(source: str, by: dict[str, list[dict]], against: str) -> list[dict]:
    """One row per metric: each panicle's own correlation, averaged over the panicles that have one.

    by : the rows of each panicle (:func:`by_panicle`).
    """
    out = []
    for m in VALIDATION_METRICS:
        rhos = [v for rs in by.values() if (v := rho(rs, m, against)) is not None and np.isfinite(v)]
        if rhos:
            out.append(_row(f"{source}-within", m, against, len(rhos), float(np.mean(rhos))))
    return out


def ideal_rows(by: dict[str, list[dict]], m: str, against: str) -> list[dict] | None:
    """Each panicle's values of ``m`` re-assigned to its rows in the order of ``against`` (best value
    to the smallest error); None where a row lacks either."""
    ideal: list[dict] = []
    for rs in by.values():
        if any(r.get(m) is None or r.get(against) is None for r in rs):
            return None
        vals = sorted(float(r[m]) for r in rs)
        if not LOWER_IS_BETTER[m]:
            vals = vals[::-1]
        order = sorted(range(len(rs)), key=lambda i: float(rs[i][against]))
        ideal += [{against: rs[i][against], m: v} for i, v in zip(order, vals)]
    return ideal


def ceiling(by: dict[str, list[dict]], against: str) -> list[dict]:
    """One row per metric: the pooled correlation of :func:`ideal_rows` (``ablation-ceiling``).

    by : the rows of each panicle (:func:`by_panicle`).
    """
    out = []
    for m in VALIDATION_METRICS:
        ideal = ideal_rows(by, m, against)
        if ideal:
            out.append(_row("ablation-ceiling", m, against, len(ideal), rho(ideal, m, against)))
    return out


def noise_means(noise_rows: list[dict]) -> list[dict]:
    """One row per (panicle, scale), sorted: the mean over trials of every metric and true error."""
    groups: dict[tuple, list[dict]] = {}
    for r in noise_rows:
        groups.setdefault((r["panicle"], float(r["scale"])), []).append(r)
    means = []
    for (pid, scale), rs in sorted(groups.items()):
        row = {"panicle": pid, "scale": scale}
        for k in VALIDATION_METRICS + TRUE_ERRORS:
            vals = [r.get(k) for r in rs if r.get(k) not in (None, "")]
            row[k] = float(np.mean(np.array(vals, float))) if vals else None
        means.append(row)
    return means


def correlations(source: str, rows: list[dict], against: str) -> list[dict]:
    """Pooled and within-panicle rows of one source against one quantity (and the ablation's ceiling)."""
    by = by_panicle(rows)
    out = pooled(source, rows, against) + within(source, by, against)
    if source == "ablation":
        out += ceiling(by, against)
    return out


def validation(noise_rows: list[dict] | None, ablation_rows: list[dict] | None) -> list[dict]:
    """Spearman correlations between each αβ metric and the true errors (see the module docstring).

    Returns the rows of ``validation.csv`` (:data:`VALIDATION_COLUMNS`): noise against the scale and
    each true error, then ablation against each true error.
    """
    out = []
    if noise_rows:
        means = noise_means(noise_rows)
        for against in ("scale",) + TRUE_ERRORS:
            out += correlations("noise", means, against)
    if ablation_rows:
        for e in TRUE_ERRORS:
            out += correlations("ablation", ablation_rows, e)
    return out
