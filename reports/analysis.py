"""The report's computations: confidence intervals, count fits, the 2D view pick, picture geometry.

Pure functions over the tables and arrays that :mod:`reports.run` read; the
sections (:mod:`reports.sections`) turn their results into CSV files, figures
and HTML. Every statistic is one of :mod:`reports.stats` or
:func:`metrics.aggregate.mean_ci_finite`:

* means over panicles with 95 % Student-t CIs (:func:`ci_rows`);
* count fits (:func:`fit_row`): :func:`~reports.stats.linear_fit` (R²) and
  :func:`~reports.stats.split_rmse` (the paper's "10-fold RMSE using a 75/25
  train/test split"); the response is the ground truth, so the RMSE is in seeds
  (or grams) of ground truth;
* 2D vs 3D (the paper's "Benefits of 3D Data over 2D"): only panicles whose
  ``count2d.json`` says ``all_fully_visible`` (the panicle lies wholly inside
  all four 90° views) take part (:func:`eligible_2d`). The single 2D view of
  each is one of its four views, drawn by
  ``numpy.random.default_rng(view_seed).integers(4)`` once per panicle in
  sorted panicle-id order (:func:`pick_views`). The view spread refits ground
  truth on all four views of every such panicle and extrapolates each view's
  count with that line (:func:`extrapolate`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np
import pandas as pd

from metrics.aggregate import mean_ci_finite
from reports.config import ReportConfig
from reports.stats import linear_fit, split_rmse

N_VIEWS_90 = 4
"""Views 90° apart per panicle in count2d.json (the paper's four side views)."""

CLOUD_SUBSET_SEED = 0
"""Seed of the random subset of points drawn in the cloud picture (:func:`subsample_cloud`)."""


# ------------------------------------------------------------------ means with confidence intervals


def ci_rows(df: pd.DataFrame, by: str, metrics: Sequence[str], order: Sequence) -> pd.DataFrame:
    """Mean and 95 % CI of each metric over the rows of each ``by`` group.

    Parameters
    ----------
    df : pandas.DataFrame, one row per panicle (x group); the metric columns may hold gaps (NaN, text).
    by : str, the group column (``variant``, ``scale``).
    metrics : sequence of str, the metric columns, in output order.
    order : sequence, the groups (values of ``by``), in output order.

    Returns
    -------
    pandas.DataFrame, rows ``by, metric, n, mean, ci_low, ci_high``, one per group x metric: the
    :func:`metrics.aggregate.mean_ci_finite` of the group's values (the finite
    ones; all NaN with n = 0 where it has none; NaN bounds for one value).
    """
    out = []
    for g in order:
        sel = df[df[by] == g]
        for m in metrics:
            ci = mean_ci_finite(pd.to_numeric(sel[m], errors="coerce").to_numpy(float))
            out.append({by: g, "metric": m, "n": ci.n, "mean": ci.mean, "ci_low": ci.low, "ci_high": ci.high})
    return pd.DataFrame(out, columns=[by, "metric", "n", "mean", "ci_low", "ci_high"])


# ------------------------------------------------------------------ count fits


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


def fit_row(name: str, xname: str, yname: str, x, y, unit: str, cfg: ReportConfig) -> dict:
    """One row of ``fits.csv``: the line of ``y`` on ``x`` with R² and its split RMSE.

    Parameters
    ----------
    name : str, the fit's id (a key of :data:`FIT_LABELS`).
    xname, yname : str, the predictor and response column names, recorded in the row.
    x, y : (n,) float, the values (seeds, grams); pairs with a non-finite member are left out.
    unit : str, the unit of ``y`` and so of the RMSE (``seeds``, ``g``).
    cfg : ReportConfig, the splits of :func:`~reports.stats.split_rmse`.

    Returns
    -------
    dict, keys ``fit, what, x, y, n, slope, intercept, r2, split_rmse, unit, n_splits,
    test_fraction, split_seed, note``. Where the fit or the splits are impossible
    (too few or equal x) the numbers after it are NaN and ``note`` says why, so
    that the page shows the reason instead of failing.
    """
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


def fit_columns(
    df: pd.DataFrame, name: str, xcol: str, ycol: str, unit: str, cfg: ReportConfig, rows=None
) -> dict:
    """:func:`fit_row` of column ``ycol`` on column ``xcol`` of ``df`` (only ``rows``, a mask, if given)."""
    if rows is None:
        return fit_row(name, xcol, ycol, df[xcol], df[ycol], unit, cfg)
    return fit_row(name, xcol, ycol, df.loc[rows, xcol], df.loc[rows, ycol], unit, cfg)


def completed_count_fit(df: pd.DataFrame, name: str, cfg: ReportConfig) -> tuple[dict | None, pd.Series]:
    """The GT count fitted on the completed count (``count_3d_total``) over the rows that have one.

    Returns the :func:`fit_row` (None with fewer than two such rows) and the
    boolean mask of those rows.
    """
    has_t = np.isfinite(df["count_3d_total"])
    if has_t.sum() < 2:
        return None, has_t
    return fit_columns(df, name, "count_3d_total", "gt_seed_count", "seeds", cfg, rows=has_t), has_t


def count_fit_table(
    c3: Mapping[str, float],
    total: Mapping[str, float],
    gt: Mapping[str, float],
    weight: Mapping[str, float],
    pids: Sequence[str],
    variety: Sequence[str],
) -> pd.DataFrame:
    """The inputs of the count fits (``count_fit.csv``), one row per panicle of ``pids``.

    ``c3``, ``total``: visible and completed 3D count per panicle; ``gt``,
    ``weight``: ground-truth count and seed weight (g); ``variety``: one text
    per panicle. A missing completed count or weight is NaN.
    """
    return pd.DataFrame(
        {
            "panicle": pids,
            "variety": variety,
            "count_3d": [c3[p] for p in pids],
            "count_3d_total": [total.get(p, math.nan) for p in pids],
            "gt_seed_count": [gt[p] for p in pids],
            "gt_seed_weight_g": [weight.get(p, math.nan) for p in pids],
        }
    )


class CountFits(NamedTuple):
    """The fits of the count section, each a :func:`fit_row`."""

    count: dict
    """GT count on the visible 3D count."""
    total: dict | None
    """GT count on the completed count (None with fewer than two panicles that have one)."""
    has_total: pd.Series
    """Boolean mask of the rows with a completed count."""
    weight: dict | None
    """Seed weight on the completed count (the visible one without ``total``); None without weights."""
    weight_x: str
    """The predictor column of ``weight``."""

    @property
    def rows(self) -> list[dict]:
        """The fits that exist, in page order (count, total, weight)."""
        return [r for r in (self.count, self.total, self.weight) if r is not None]


def count_fits(df: pd.DataFrame, cfg: ReportConfig) -> CountFits:
    """Fit GT count and seed weight on the 3D counts of :func:`count_fit_table`'s rows."""
    r_count = fit_columns(df, "count_3d_vs_gt", "count_3d", "gt_seed_count", "seeds", cfg)
    r_total, has_t = completed_count_fit(df, "count_3d_total_vs_gt", cfg)
    weight_x = "count_3d_total" if r_total is not None else "count_3d"
    r_w = None
    if np.isfinite(df["gt_seed_weight_g"]).any():
        r_w = fit_columns(df, "count_3d_vs_weight", weight_x, "gt_seed_weight_g", "g", cfg)
    return CountFits(r_count, r_total, has_t, r_w, weight_x)


# ------------------------------------------------------------------ 2D single-view counts vs 3D counts


class Eligible2D(NamedTuple):
    """Which panicles of count2d.json take part in the 2D/3D comparison (sorted ids)."""

    visible: list[str]
    """Wholly inside all four 90° views (``all_fully_visible``)."""
    cut: list[str]
    """Cut by the frame in at least one view."""
    eligible: list[str]
    """Visible, with a ground-truth count and four view counts."""


def eligible_2d(count2d: Mapping[str, dict], gt: Mapping[str, float]) -> Eligible2D:
    """Split the panicles of ``count2d`` (id -> parsed count2d.json) by :class:`Eligible2D`."""
    visible = sorted(p for p, d in count2d.items() if d.get("all_fully_visible"))
    cut = sorted(p for p in count2d if p not in visible)
    elig = [p for p in visible if p in gt and len(count2d[p].get("counts_90", [])) == N_VIEWS_90]
    return Eligible2D(visible, cut, elig)


def pick_views(
    count2d: Mapping[str, dict],
    eligible: Sequence[str],
    gt: Mapping[str, float],
    c3: Mapping[str, float],
    total: Mapping[str, float],
    seed: int,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Draw the single 2D view of each eligible panicle and tabulate all four.

    One ``default_rng(seed).integers(4)`` draw per panicle, in the order of
    ``eligible`` (sorted ids), so that the pick is reproducible from the seed.

    Returns
    -------
    picked : pandas.DataFrame, one row per panicle: ``panicle, gt_seed_count, count_3d,
        count_3d_total, view_pick, frame_id, azimuth_deg, count_2d`` (the picked view).
    views : pandas.DataFrame, four rows per panicle: ``panicle, gt_seed_count, view, frame_id,
        azimuth_deg, count_2d``.
    """
    rng = np.random.default_rng(seed)
    rows, views = [], []
    for p in eligible:
        d = count2d[p]
        k = int(rng.integers(N_VIEWS_90))
        ids, az = d.get("views_90", [""] * N_VIEWS_90), d.get("azimuth_deg", [math.nan] * N_VIEWS_90)
        rows.append(
            {
                "panicle": p,
                "gt_seed_count": gt[p],
                "count_3d": c3.get(p, math.nan),
                "count_3d_total": total.get(p, math.nan),
                "view_pick": k,
                "frame_id": str(ids[k]),
                "azimuth_deg": az[k],
                "count_2d": float(d["counts_90"][k]),
            }
        )
        for j in range(N_VIEWS_90):
            views.append(
                {
                    "panicle": p,
                    "gt_seed_count": gt[p],
                    "view": j,
                    "frame_id": str(ids[j]),
                    "azimuth_deg": az[j],
                    "count_2d": float(d["counts_90"][j]),
                }
            )
    return pd.DataFrame(rows), pd.DataFrame(views)


class Fits2D(NamedTuple):
    """The fits of the 2D/3D section, each a :func:`fit_row`."""

    single: dict
    """GT count on the picked view's 2D count."""
    three_d: dict
    """GT count on the visible 3D count of the same panicles."""
    has_3d: pd.Series
    """Boolean mask of the picked rows with a 3D count."""
    total: dict | None
    """GT count on the completed 3D count (None with fewer than two panicles that have one)."""
    has_total: pd.Series
    """Boolean mask of the picked rows with a completed count."""
    all_views: dict
    """GT count on the 2D count of all four views of every panicle."""

    @property
    def rows(self) -> list[dict]:
        """The fits that exist, in page order."""
        return [self.single, self.three_d] + ([self.total] if self.total else []) + [self.all_views]

    @property
    def predictor(self) -> tuple[dict, str, pd.Series]:
        """The 3D fit marked in the spread figure, its predictor column and rows.

        The completed count's fit where there is one, else the visible count's.
        """
        if self.total:
            return self.total, "count_3d_total", self.has_total
        return self.three_d, "count_3d", self.has_3d


def fits_2d3d(picked: pd.DataFrame, views: pd.DataFrame, cfg: ReportConfig) -> Fits2D:
    """Fit GT count on the 2D and 3D counts of :func:`pick_views`'s tables."""
    r2d = fit_columns(picked, "count_2d_single_vs_gt", "count_2d", "gt_seed_count", "seeds", cfg)
    has3 = np.isfinite(picked["count_3d"])
    r3d = fit_columns(
        picked, "count_3d_vs_gt_2d_subset", "count_3d", "gt_seed_count", "seeds", cfg, rows=has3
    )
    rtot, has_t = completed_count_fit(picked, "count_3d_total_vs_gt_2d_subset", cfg)
    rall = fit_columns(views, "count_2d_all_views_vs_gt", "count_2d", "gt_seed_count", "seeds", cfg)
    return Fits2D(r2d, r3d, has3, rtot, has_t, rall)


class Extrapolation(NamedTuple):
    """Counts predicted by the fitted lines, relative to ground truth."""

    picked: pd.DataFrame
    """:func:`pick_views`'s ``picked`` plus ``count_3d_predicted`` and ``count_3d_predicted_pct_of_gt``."""
    views: pd.DataFrame
    """:func:`pick_views`'s ``views`` plus ``extrapolated`` and ``extrapolated_pct_of_gt``."""
    spread: pd.DataFrame
    """Per panicle over its four views: ``panicle, gt_seed_count, min_pct_of_gt, max_pct_of_gt,
    range_pct_of_gt``."""


def extrapolate(picked: pd.DataFrame, views: pd.DataFrame, fits: Fits2D) -> Extrapolation:
    """Predict each panicle's count from its 3D count and each view's from its 2D count (% of GT)."""
    best, bx, _ = fits.predictor
    picked = picked.copy()
    picked["count_3d_predicted"] = best["slope"] * picked[bx] + best["intercept"]
    picked["count_3d_predicted_pct_of_gt"] = 100.0 * picked["count_3d_predicted"] / picked["gt_seed_count"]
    views = views.copy()
    rall = fits.all_views
    views["extrapolated"] = rall["slope"] * views["count_2d"] + rall["intercept"]
    views["extrapolated_pct_of_gt"] = 100.0 * views["extrapolated"] / views["gt_seed_count"]
    spread = (
        views.groupby("panicle", sort=True)
        .agg(
            gt_seed_count=("gt_seed_count", "first"),
            min_pct_of_gt=("extrapolated_pct_of_gt", "min"),
            max_pct_of_gt=("extrapolated_pct_of_gt", "max"),
        )
        .reset_index()
    )
    spread["range_pct_of_gt"] = spread["max_pct_of_gt"] - spread["min_pct_of_gt"]
    return Extrapolation(picked, views, spread)


def predicted_pct(ex: Extrapolation, fits: Fits2D) -> pd.DataFrame:
    """Rows ``panicle, predicted_pct_of_gt`` of the panicles with the count the 3D prediction came from."""
    shown = fits.predictor[2]
    return ex.picked.loc[shown, ["panicle"]].assign(
        predicted_pct_of_gt=ex.picked.loc[shown, "count_3d_predicted_pct_of_gt"]
    )


def spread_summary(spread: pd.DataFrame) -> tuple[float, float]:
    """Median and largest ``range_pct_of_gt`` of :attr:`Extrapolation.spread` (% of ground truth)."""
    rng_pct = spread["range_pct_of_gt"].to_numpy(float)
    return float(np.median(rng_pct)), float(np.max(rng_pct))


# ------------------------------------------------------------------ the qualitative figures


def median_panicle(cands: Sequence[tuple[str, float]]) -> str | None:
    """The panicle with the median score of ``(panicle, score)`` pairs (the lower median; ties by id).

    Pairs with a NaN score are left out; with none left the first pair's panicle,
    with no pairs None.
    """
    if not cands:
        return None
    ok = sorted([c for c in cands if math.isfinite(c[1])], key=lambda c: (c[1], c[0]))
    return ok[(len(ok) - 1) // 2][0] if ok else cands[0][0]


def pick_seed_patches(seeds: pd.DataFrame, n: int) -> tuple[pd.DataFrame, int]:
    """The ``n`` best and ``n`` worst seeds by patch SSIM (rows of score_seeds.csv).

    Seeds with a NaN SSIM are left out; ties go by frame id, then u. With fewer
    than ``2 n`` seeds, half of them each (at least one); a single seed is shown
    once. Returns the rows (column ``which``: best, worst or only; best first,
    worst from the very worst up) and the number per side.
    """
    seeds = seeds[np.isfinite(seeds["ssim"])].sort_values(
        ["ssim", "frame_id", "u"], ascending=[False, True, True], kind="stable"
    )
    k = min(n, len(seeds) // 2) or min(1, len(seeds))
    pick = (
        pd.concat([seeds.head(k).assign(which="best"), seeds.tail(k).iloc[::-1].assign(which="worst")])
        if len(seeds) > 1
        else seeds.assign(which="only")
    )
    return pick, k


def subsample_cloud(points: np.ndarray, colors: np.ndarray, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """At most ``max_points`` of a cloud's (n, 3) points and colours (a seeded subset, in file order)."""
    n_all = len(points)
    if n_all <= max_points:
        return points, colors
    sel = np.sort(np.random.default_rng(CLOUD_SUBSET_SEED).choice(n_all, max_points, replace=False))
    return points[sel], colors[sel]


class SideViewAxes(NamedTuple):
    """An orthonormal frame of a panicle for side views, all (3,) float64 in the world frame."""

    centre: np.ndarray
    """The cloud's per-axis median point, metres."""
    up: np.ndarray
    """The panicle axis (unit)."""
    toward: np.ndarray
    """Horizontal direction toward the first camera (unit, normal to ``up``)."""
    right: np.ndarray
    """``up x toward``."""


def side_view_axes(points: np.ndarray, poses: Mapping[str, np.ndarray]) -> SideViewAxes:
    """The :class:`SideViewAxes` of a (n, 3) cloud seen by cameras ``poses`` (id -> (4, 4) T_world_cam).

    The cameras' mean up direction (minus their y axis, OpenCV) is the panicle axis
    and the first camera gives the front; without poses the cloud's principal axis
    is the panicle axis and its least axis the front.
    """
    centre = np.median(points, axis=0)
    T = np.stack(list(poses.values())) if poses else None
    if T is not None:
        up = -T[:, :3, 1].mean(axis=0)
        toward = T[0, :3, 3] - centre
    else:
        _, _, vt = np.linalg.svd(points - centre, full_matrices=False)
        up, toward = vt[0], vt[2]
    up = up / np.linalg.norm(up)
    toward = toward - up * (toward @ up)
    toward = toward / np.linalg.norm(toward)
    return SideViewAxes(centre, up, toward, np.cross(up, toward))


def project_side(
    points: np.ndarray, axes: SideViewAxes, depth_dir: np.ndarray, right_dir: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Orthographic view of (n, 3) points: (n, 2) (right, up) coordinates and (n,) depth along ``depth_dir``.

    All in metres from ``axes.centre``; a larger depth is nearer a viewer looking back along ``depth_dir``.
    """
    q = points - axes.centre
    return np.stack([q @ right_dir, q @ axes.up], axis=1), q @ depth_dir
