"""The ablation tables: every variant on every panicle (``ablation.csv``) and its summary per variant
(``ablation_summary.csv``: mean and 95 % Student-t confidence interval over the panicles)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from bench.experiments.scoring import SCORES
from bench.experiments.tables import GT_ERROR_COLUMNS, TRUE_ERRORS, table_csv
from metrics.aggregate import mean_ci_finite
from metrics.score_fields import TABLE_FIELDS

ABLATION_COLUMNS = (
    ("panicle", "variant") + TABLE_FIELDS + ("count", "clusters", "gt_seed_count") + GT_ERROR_COLUMNS
)
"""The columns of ``ablation.csv`` before the count errors (:data:`COUNT_ERROR_COLUMNS`)."""
COUNT_ERROR_COLUMNS = ("count_error", "count_total", "count_total_error")
"""The count columns :func:`ablation_tables` adds where the ground-truth count is known."""
SUMMARY_METRICS = SCORES + TRUE_ERRORS + ("count_error", "count_total_error")
"""The columns the summary averages per variant."""


def with_count_errors(rows: list[dict], gt_counts: dict[str, int]) -> None:
    """Add ``gt_seed_count``, ``count_error`` and ``count_total_error`` to the rows of panicles with a
    ground-truth count (in place)."""
    for r in rows:
        if r["panicle"] in gt_counts:
            r["gt_seed_count"] = gt_counts[r["panicle"]]
            r["count_error"] = r["count"] - gt_counts[r["panicle"]]
            if r.get("count_total") is not None:
                r["count_total_error"] = round(r["count_total"] - gt_counts[r["panicle"]], 1)


def summary_row(variant: str, rows: list[dict]) -> dict[str, Any]:
    """Mean and 95 % CI of each :data:`SUMMARY_METRICS` over one variant's rows (None where no row has it)."""
    out: dict[str, Any] = {"variant": variant, "n_panicles": len(rows)}
    for m in SUMMARY_METRICS:
        vals = [r.get(m) for r in rows if r.get(m) is not None]
        ci = mean_ci_finite(np.array(vals, dtype=np.float64)) if vals else None
        out[f"{m}_mean"] = ci.mean if ci else None
        out[f"{m}_ci_low"] = ci.low if ci else None
        out[f"{m}_ci_high"] = ci.high if ci else None
    return out


def ablation_tables(rows: list[dict], variants: Sequence[str], gt_counts: dict[str, int]) -> tuple[str, str]:
    """``ablation.csv`` and ``ablation_summary.csv`` (mean and 95 % Student-t CI over panicles per variant).

    rows : one per panicle x variant (:func:`bench.experiments.reconstruct_run`); the count errors
        are added to them in place.
    gt_counts : ground-truth seed count per panicle id (panicles without one get no count error).
    """
    with_count_errors(rows, gt_counts)
    summary = [summary_row(v, [r for r in rows if r["variant"] == v]) for v in variants]
    cols = ["variant", "n_panicles"] + [
        f"{m}_{s}" for m in SUMMARY_METRICS for s in ("mean", "ci_low", "ci_high")
    ]
    return table_csv(rows, ABLATION_COLUMNS + COUNT_ERROR_COLUMNS), table_csv(summary, cols)
