"""TODO: module docstring."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from bench.experiments.scoring import SCORE_FIELDS
from bench.experiments.tables import table_csv

ABLATION_COLUMNS = (
    ("panicle", "variant")
    + SCORE_FIELDS
    + (
        "count",
        "clusters",
        "gt_seed_count",
        "trans_mm_median",
        "trans_mm_p90",
        "rot_deg_median",
        "rot_deg_p90",
        "chamfer_mm",
    )
)
SUMMARY_METRICS = (
    "ab_mse",
    "ab_ssim",
    "psnr",
    "lovo_ab_mse",
    "lovo_ab_ssim",
    "rel_ab_mse",
    "lovo_rel_ab_mse",
    "trans_mm_median",
    "rot_deg_median",
    "chamfer_mm",
    "count_error",
    "count_total_error",
)


def ablation_tables(rows: list[dict], variants: Sequence[str], gt_counts: dict[str, int]) -> tuple[str, str]:
    """``ablation.csv`` and ``ablation_summary.csv`` (mean and 95 % Student-t CI over panicles per variant)."""
    from reports.stats import mean_ci

    for r in rows:
        if r["panicle"] in gt_counts:
            r["gt_seed_count"] = gt_counts[r["panicle"]]
            r["count_error"] = r["count"] - gt_counts[r["panicle"]]
            if r.get("count_total") is not None:
                r["count_total_error"] = round(r["count_total"] - gt_counts[r["panicle"]], 1)
    summary = []
    for v in variants:
        sel = [r for r in rows if r["variant"] == v]
        out: dict[str, Any] = {"variant": v, "n_panicles": len(sel)}
        for m in SUMMARY_METRICS:
            vals = [r.get(m) for r in sel if r.get(m) is not None]
            ci = mean_ci(np.array(vals, dtype=np.float64)) if vals else None
            out[f"{m}_mean"] = ci.mean if ci else None
            out[f"{m}_ci_low"] = ci.low if ci else None
            out[f"{m}_ci_high"] = ci.high if ci else None
        summary.append(out)
    cols = ["variant", "n_panicles"] + [
        f"{m}_{s}" for m in SUMMARY_METRICS for s in ("mean", "ci_low", "ci_high")
    ]
    return table_csv(rows, ABLATION_COLUMNS + ("count_error", "count_total", "count_total_error")), table_csv(
        summary, cols
    )
