"""TODO: module docstring."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pandas as pd

from reports import figures
from reports.config import ReportConfig
from reports.html import esc, fmt, num
from reports.run import Run, is_number, optional_json
from reports.stats import linear_fit, mean_ci, split_rmse


def ci_rows(df: pd.DataFrame, by: str, metrics: Sequence[str], order: Sequence) -> pd.DataFrame:
    """Mean and 95 % CI of each metric over the rows of each ``by`` group (:func:`mean_ci`)."""
    out = []
    for g in order:
        sel = df[df[by] == g]
        for m in metrics:
            ci = mean_ci(pd.to_numeric(sel[m], errors="coerce").to_numpy(float))
            out.append({by: g, "metric": m, "n": ci.n, "mean": ci.mean, "ci_low": ci.low, "ci_high": ci.high})
    return pd.DataFrame(out, columns=[by, "metric", "n", "mean", "ci_low", "ci_high"])


def ci_wide(
    ci: pd.DataFrame, by: str, metrics: Sequence[str], order: Sequence, label: Callable[[Any], str]
) -> str:
    head = "".join(
        f"<th>{esc(figures.METRIC_LABELS.get(m, m))}<br><small>mean [95 % CI]</small></th>" for m in metrics
    )
    rows = []
    for g in order:
        cells = [f"<td>{esc(label(g))}</td>"]
        n = ci[(ci[by] == g)]["n"].max()
        cells.append(f'<td class="n">{fmt(n, "d") if is_number(n) else "0"}</td>')
        for m in metrics:
            r = ci[(ci[by] == g) & (ci["metric"] == m)].iloc[0]
            k = f"{by}.{g:g}" if is_number(g) else f"{by}.{g}"
            cells.append(
                f'<td class="n">{num(r["mean"], f"{k}.{m}.mean")} '
                f"<small>[{num(r['ci_low'], f'{k}.{m}.ci_low')}, {num(r['ci_high'], f'{k}.{m}.ci_high')}]</small></td>"
            )
        rows.append("<tr>" + "".join(cells) + "</tr>")
    return (
        f"<table><thead><tr><th>{esc(by)}</th><th>panicles</th>{head}</tr></thead>"
        f"<tbody>{''.join(rows)}</tbody></table>"
    )


# ---- counting


FIT_LABELS = {
    "count_3d_vs_gt": "ground-truth count on 3D count (ours)",
    "count_3d_vs_weight": "seed weight on 3D count (ours; completed with hidden seeds where the run has it)",
    "count_3d_total_vs_gt": "ground-truth count on 3D count completed with hidden seeds (ours)",
    "count_3d_total_vs_gt_2d_subset": "ground-truth count on completed 3D count, same panicles as the 2D fit",
    "count_2d_single_vs_gt": "ground-truth count on one 2D view's count",
    "count_3d_vs_gt_2d_subset": "ground-truth count on 3D count, same panicles as the 2D fit",
    "count_2d_all_views_vs_gt": "ground-truth count on 2D count, all four views per panicle",
}
"""What each fit in ``fits.csv`` is (response on predictor)."""


def total_fit(df: pd.DataFrame, name: str, cfg: ReportConfig) -> tuple[dict | None, pd.Series]:
    """The GT count fitted on the completed count over the rows that have one (None below two), and those rows."""
    has_t = np.isfinite(df["count_3d_total"])
    if has_t.sum() < 2:
        return None, has_t
    return fit_row(
        name,
        "count_3d_total",
        "gt_seed_count",
        df.loc[has_t, "count_3d_total"],
        df.loc[has_t, "gt_seed_count"],
        "seeds",
        cfg,
    ), has_t


def fit_row(name: str, xname: str, yname: str, x, y, unit: str, cfg: ReportConfig) -> dict:
    x, y = np.asarray(x, float), np.asarray(y, float)
    row = {
        "fit": name,
        "what": FIT_LABELS.get(name, ""),
        "x": xname,
        "y": yname,
        "n": int(np.sum(np.isfinite(x) & np.isfinite(y))),
        "slope": math.nan,
        "intercept": math.nan,
        "r2": math.nan,
        "split_rmse": math.nan,
        "unit": unit,
        "n_splits": cfg.n_splits,
        "test_fraction": cfg.test_fraction,
        "split_seed": cfg.split_seed,
        "note": "",
    }
    try:
        f = linear_fit(x, y)
        row.update(slope=f.slope, intercept=f.intercept, r2=f.r2)
        row["split_rmse"] = split_rmse(
            x, y, n_splits=cfg.n_splits, test_fraction=cfg.test_fraction, seed=cfg.split_seed
        )
    except ValueError as exc:
        row["note"] = str(exc)
    return row


def gt_column(run: Run, col: str) -> dict[str, float]:
    out: dict[str, float] = {}
    if run.gt is not None and col in run.gt.columns:
        for pid, v in pd.to_numeric(run.gt[col], errors="coerce").items():
            if np.isfinite(v):
                out[str(pid)] = float(v)
    if (
        col == "gt_seed_count"
        and not out
        and "ablation" in run.tables
        and col in run.tables["ablation"].columns
    ):
        t = run.tables["ablation"].dropna(subset=[col])
        out = {str(p): float(v) for p, v in zip(t["panicle"], t[col])}
    return out


# ---- qualitative


def pick_panicle(run: Run, variant: str) -> str | None:
    """The panicle of ``variant`` with the median ab_ssim (first in id order on ties), else the first with seeds."""
    cand = []
    for pid in run.panicles:
        f = run.folder(pid, variant)
        if f and (f / "score_seeds.csv").is_file():
            s = optional_json(f / "score.json") or {}
            v = s.get("ab_ssim")
            cand.append((pid, float(v) if is_number(v) else math.nan))
    if not cand:
        return None
    ok = sorted([c for c in cand if math.isfinite(c[1])], key=lambda c: (c[1], c[0]))
    return ok[(len(ok) - 1) // 2][0] if ok else cand[0][0]
