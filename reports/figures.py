"""Matplotlib figures of the report (the paper's "Experimental Results" figures).

Every function takes plain tables or arrays that the report has already
written to CSV and returns a :class:`matplotlib.figure.Figure`; nothing here
reads a run folder (:mod:`reports.run`) or computes a statistic
(:mod:`reports.analysis`, :mod:`reports.stats`). :func:`save` writes a figure
as PNG and SVG side by side.

The Agg back end is chosen before pyplot is imported, so that the report draws
the same files with or without a display; the SVG writer gets a fixed hash salt
and no date so that its output is the same from run to run.

Conventions: counts in seeds, weights in grams, pose errors in millimetres,
αβ-MSE and αβ-SSIM unitless (lower MSE / higher SSIM = better match).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

VARIANT_LABELS = {
    "ours": "Our Method",
    "no-shift": "No Shift Maximize",
    "no-final-opt": "No Final Optimize",
    "full-cloud-icp": "Full-Cloud ICP",
    "arm-kinematics": "Arm Kinematics",
}
"""Paper names of the five pipeline variants, in the paper's order."""

METRIC_LABELS = {
    "ab_mse": "αβ-MSE (lower = better)",
    "ab_ssim": "αβ-SSIM (higher = better)",
    "psnr": "PSNR, dB",
    "lovo_ab_mse": "leave-one-view-out αβ-MSE",
    "lovo_ab_ssim": "leave-one-view-out αβ-SSIM",
    "rel_ab_mse": "relative αβ-MSE (÷ photo gradient energy)",
    "lovo_rel_ab_mse": "leave-one-view-out relative αβ-MSE",
    "trans_mm_median": "true pose error, mm (median)",
    "rot_deg_median": "true rotation error, deg (median)",
    "chamfer_mm": "Chamfer distance to GT, mm",
}
"""Axis labels of the per-panicle metrics."""

# The report's palette (matplotlib's tab10 and one light blue), for the figures here and the panels
# that reports.sections builds.
BLUE = "#1f77b4"
"""Our method's bars, the scores' lines of the noise figure, the visible 3D count, the 2D views."""
LIGHT_BLUE = "#9ecae1"
"""The other variants' bars."""
ORANGE = "#ff7f0e"
"""The true pose error, the completed 3D count."""
GREEN = "#2ca02c"
"""Seed weight."""
PURPLE = "#9467bd"
"""The single 2D view's count."""
GREY = "#7f7f7f"
"""The "n/a" and "not available" text."""
RED = "#d62728"
"""Counted seed sites, the 3D count's fitted value."""

_SVG_META = {"Date": None}
"""SVG metadata: no date, so that the same figure gives the same bytes."""


def _style() -> None:
    """The report's matplotlib style: small fonts, no top/right spines, fixed SVG ids, text as paths."""
    plt.rcParams.update(
        {
            "figure.dpi": 100,
            "savefig.dpi": 130,
            "font.size": 9,
            "axes.titlesize": 10,
            "axes.spines.top": False,
            "axes.spines.right": False,
            "svg.hashsalt": "panicle-bench",
            "svg.fonttype": "path",
        }
    )


_style()


def save(fig: Figure, out_dir: Path, stem: str) -> tuple[str, str]:
    """Write ``stem.png`` and ``stem.svg`` into ``out_dir``; returns the two file names. Closes the figure."""
    out_dir = Path(out_dir)
    png, svg = f"{stem}.png", f"{stem}.svg"
    fig.savefig(out_dir / png, bbox_inches="tight")
    fig.savefig(out_dir / svg, bbox_inches="tight", metadata=_SVG_META)
    plt.close(fig)
    return png, svg


def _yerr(mean: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """(2, n) error-bar lengths; 0 where the interval is undefined (one panicle)."""
    lo = np.where(np.isfinite(low), mean - low, 0.0)
    hi = np.where(np.isfinite(high), high - mean, 0.0)
    return np.vstack([np.nan_to_num(lo), np.nan_to_num(hi)])


def noise_response(ci: pd.DataFrame, metrics: Sequence[str]) -> Figure:
    """Metric vs injected pose-noise scale, mean over panicles with 95 % CI bars.

    Parameters
    ----------
    ci : pandas.DataFrame, rows ``scale, metric, n, mean, ci_low, ci_high`` (one per scale x metric;
        :func:`reports.analysis.ci_rows`).
    metrics : sequence of str, the metrics to draw, one panel each, in order.
    """
    fig, axes = plt.subplots(1, len(metrics), figsize=(3.6 * len(metrics), 3.0), squeeze=False)
    for ax, m in zip(axes[0], metrics):
        t = ci[ci["metric"] == m].sort_values("scale")
        x, mean = t["scale"].to_numpy(float), t["mean"].to_numpy(float)
        ax.errorbar(
            x,
            mean,
            yerr=_yerr(mean, t["ci_low"].to_numpy(float), t["ci_high"].to_numpy(float)),
            fmt="o-",
            color=ORANGE if m.startswith("trans") else BLUE,
            capsize=3,
            lw=1.2,
            ms=4,
        )
        ax.set_xlabel("noise scale (σ = scale × 0.4 mm, × 0.0005 rad)")
        ax.set_ylabel(METRIC_LABELS.get(m, m))
        ax.set_xticks(x)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def ablation_bars(ci: pd.DataFrame, variants: Sequence[str], metrics: Sequence[str]) -> Figure:
    """Bars of the per-variant mean with 95 % CI, one panel per metric.

    Parameters
    ----------
    ci : pandas.DataFrame, rows ``variant, metric, n, mean, ci_low, ci_high``
        (:func:`reports.analysis.ci_rows`).
    variants : sequence of str, bar order (the paper's: ours, no-shift, no-final-opt, full-cloud-icp,
        arm-kinematics).
    metrics : sequence of str, the metrics to draw, one panel each, in order.
    """
    fig, axes = plt.subplots(1, len(metrics), figsize=(3.4 * len(metrics), 3.4), squeeze=False)
    for ax, m in zip(axes[0], metrics):
        t = ci[ci["metric"] == m].set_index("variant").reindex(list(variants))
        mean = t["mean"].to_numpy(float)
        x = np.arange(len(variants))
        colors = [
            ORANGE if m.startswith("trans") else (BLUE if v == "ours" else LIGHT_BLUE) for v in variants
        ]
        ax.bar(x, np.nan_to_num(mean), color=colors, edgecolor="black", lw=0.5)
        ax.errorbar(
            x,
            np.nan_to_num(mean),
            yerr=_yerr(mean, t["ci_low"].to_numpy(float), t["ci_high"].to_numpy(float)),
            fmt="none",
            ecolor="black",
            capsize=3,
            lw=1,
        )
        for xi, mi in zip(x, mean):
            if not np.isfinite(mi):
                ax.text(xi, 0, "n/a", ha="center", va="bottom", fontsize=7, color=GREY)
        ax.set_xticks(x, [VARIANT_LABELS.get(v, v) for v in variants], rotation=35, ha="right")
        ax.set_ylabel(METRIC_LABELS.get(m, m))
        ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return fig


def _fit_panel(
    ax,
    x,
    y,
    slope: float,
    intercept: float,
    r2: float,
    rmse: float,
    unit: str,
    *,
    xlabel: str,
    ylabel: str,
    title: str,
    color: str = BLUE,
) -> None:
    """Scatter ``x, y`` and the fitted line over the x range; R² and RMSE (``unit``) in the title."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ax.scatter(x, y, s=16, color=color, edgecolor="white", lw=0.4, zorder=3)
    if np.isfinite(slope) and len(x):
        xs = np.linspace(x.min(), x.max(), 50)
        ax.plot(xs, slope * xs + intercept, color="black", lw=1)
    rmse_txt = f"{rmse:.3g} {unit}" if np.isfinite(rmse) else "n/a (too few panicles)"
    r2_txt = f"{r2:.3f}" if np.isfinite(r2) else "n/a"
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(f"{title}\nn = {len(x)}, R² = {r2_txt}, 10-split RMSE = {rmse_txt}", fontsize=9)
    ax.grid(alpha=0.3)


def fit_panels(panels: Sequence[dict]) -> Figure:
    """Scatter + fitted line per panel.

    Each panel: ``x, y`` arrays and ``slope, intercept, r2, rmse, unit, xlabel, ylabel, title``
    (and optional ``color``); the numbers come from the report's ``fits.csv``.
    """
    fig, axes = plt.subplots(1, len(panels), figsize=(3.9 * len(panels), 3.5), squeeze=False)
    for ax, p in zip(axes[0], panels):
        _fit_panel(
            ax,
            p["x"],
            p["y"],
            p["slope"],
            p["intercept"],
            p["r2"],
            p["rmse"],
            p["unit"],
            xlabel=p["xlabel"],
            ylabel=p["ylabel"],
            title=p["title"],
            color=p.get("color", BLUE),
        )
    fig.tight_layout()
    return fig


def view_spread(views: pd.DataFrame, three_d: pd.DataFrame | None = None) -> Figure:
    """Per-panicle spread of the 2D-extrapolated counts over the four 90° views, relative to GT.

    Panicles are ordered by ground-truth count.

    Parameters
    ----------
    views : pandas.DataFrame, rows ``panicle, gt_seed_count, extrapolated_pct_of_gt`` (four per panicle;
        counts in seeds, the extrapolation in % of ground truth).
    three_d : pandas.DataFrame or None, rows ``panicle, predicted_pct_of_gt`` (the 3D count's
        prediction, % of ground truth) to mark.
    """
    order = views.groupby("panicle")["gt_seed_count"].first().sort_values(kind="stable").index.tolist()
    fig, ax = plt.subplots(figsize=(max(4.5, 0.28 * len(order) + 2.0), 3.4))
    for k, pid in enumerate(order):
        v = views.loc[views["panicle"] == pid, "extrapolated_pct_of_gt"].to_numpy(float)
        ax.plot([k, k], [v.min(), v.max()], color=BLUE, lw=2, alpha=0.5, solid_capstyle="round")
        ax.scatter(
            np.full(len(v), k),
            v,
            s=14,
            color=BLUE,
            zorder=3,
            label="2D view, extrapolated" if k == 0 else None,
        )
    if three_d is not None and len(three_d):
        t = three_d.set_index("panicle").reindex(order)["predicted_pct_of_gt"].to_numpy(float)
        ax.scatter(np.arange(len(order)), t, marker="x", s=26, color=RED, zorder=4, label="3D count, fitted")
    ax.axhline(100, color="black", lw=0.8)
    ax.set_xticks(np.arange(len(order)), order, rotation=90, fontsize=7)
    ax.set_xlabel("panicle (ordered by ground-truth count)")
    ax.set_ylabel("extrapolated count, % of ground truth")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(loc="best", fontsize=8, frameon=False)
    fig.tight_layout()
    return fig


def seed_patches(rows: Sequence[dict]) -> Figure:
    """Photo patch next to rendered patch for a few seeds.

    Each row: ``title`` (str, e.g. the seed's scores), ``photo`` (h, w, 3) uint8 and
    ``render`` (h, w, 3) uint8 or None, ``alpha`` / ``beta`` (h, w) float normalised luma
    (or None), ``radius`` (px) and ``centre`` (col, row) of the seed in the crop.
    """
    cols = ["photo", "render", "alpha", "beta"]
    heads = ["photo", "render (cloud.ply)", "α (normalised luma)", "β (normalised luma)"]
    fig, axes = plt.subplots(
        len(rows), len(cols), figsize=(1.45 * len(cols) + 1.8, 1.5 * len(rows)), squeeze=False
    )
    for i, r in enumerate(rows):
        for j, c in enumerate(cols):
            ax = axes[i][j]
            ax.set_xticks([])
            ax.set_yticks([])
            for s in ax.spines.values():
                s.set_visible(True)
                s.set_color("0.7")
            img = r.get(c)
            if img is None:
                ax.text(
                    0.5,
                    0.5,
                    "not\navailable",
                    ha="center",
                    va="center",
                    fontsize=7,
                    color=GREY,
                    transform=ax.transAxes,
                )
            elif img.ndim == 2:
                ax.imshow(np.clip(img, 0, 1), cmap="gray", vmin=0, vmax=1, interpolation="nearest")
            else:
                ax.imshow(img, interpolation="nearest")
            if img is not None:
                ax.add_patch(plt.Circle(r["centre"], r["radius"], fill=False, color="yellow", lw=0.8))
            if i == 0:
                ax.set_title(heads[j], fontsize=8)
        axes[i][0].set_ylabel(r["title"], rotation=0, ha="right", va="center", fontsize=7.5, labelpad=6)
    fig.tight_layout()
    return fig


def cloud_views(views: Sequence[dict]) -> Figure:
    """Orthographic projections of a fused cloud, optionally with counted seed sites.

    Each view: ``xy`` (n, 2) projected point coordinates (m), ``depth`` (n,) (larger = nearer),
    ``colors`` (n, 3) uint8 or None (then light grey), ``sites`` (k, 2) or None, ``title``.
    """
    fig, axes = plt.subplots(1, len(views), figsize=(3.3 * len(views), 4.6), squeeze=False)
    for ax, v in zip(axes[0], views):
        order = np.argsort(v["depth"], kind="stable")
        xy = np.asarray(v["xy"])[order] * 1000.0
        col = (np.asarray(v["colors"])[order] / 255.0) if v.get("colors") is not None else "0.8"
        ax.scatter(xy[:, 0], xy[:, 1], s=0.6, c=col, marker=".", lw=0, rasterized=True)
        if v.get("sites") is not None and len(v["sites"]):
            s = np.asarray(v["sites"]) * 1000.0
            ax.scatter(
                s[:, 0],
                s[:, 1],
                s=7,
                facecolor="none",
                edgecolor=RED,
                lw=0.6,
                rasterized=True,
                label=f"{len(s)} counted seed sites",
            )
            ax.legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), fontsize=7.5, frameon=False)
        ax.set_aspect("equal")
        ax.set_xlabel("mm")
        ax.set_ylabel("mm (panicle axis up)")
        ax.set_title(v["title"], fontsize=9, pad=18 if v.get("sites") is not None else 6)
    fig.tight_layout()
    return fig


def _heatmap(
    ax,
    values: np.ndarray,
    colour: np.ndarray,
    rows: Sequence[str],
    cols: Sequence[str],
    spec: str,
    outline: Sequence[int] = (),
) -> None:
    """Draw one heatmap panel: ``colour`` (in [-1, 1], NaN grey) as RdYlGn, ``values`` printed in the cells.

    values, colour : (len(rows), len(cols)) float. spec : the cells' number format. outline : row
    indices framed in black (the paper's choices).
    """
    cmap = plt.get_cmap("RdYlGn").with_extremes(bad="0.92")
    ax.imshow(
        np.ma.masked_invalid(colour), cmap=cmap, vmin=-1, vmax=1, aspect="auto", interpolation="nearest"
    )
    for i in range(values.shape[0]):
        for j in range(values.shape[1]):
            v = values[i, j]
            text = format(v, spec) if np.isfinite(v) else "n/a"
            dark = np.isfinite(colour[i, j]) and abs(colour[i, j]) > 0.75
            ax.text(j, i, text, ha="center", va="center", fontsize=6.5, color="white" if dark else "black")
    for i in outline:
        ax.add_patch(
            plt.Rectangle(
                (-0.5, i - 0.5), values.shape[1], 1, fill=False, edgecolor="black", lw=1.6, clip_on=False
            )
        )
    ax.set_xticks(range(len(cols)), cols, rotation=35, ha="right", fontsize=7)
    ax.set_yticks(range(len(rows)), rows, fontsize=7)
    ax.tick_params(length=0)
    for s in ax.spines.values():
        s.set_visible(False)


def validation_heatmaps(panels: Sequence[dict]) -> Figure:
    """The validation table as heatmaps, one panel per source.

    Each panel: ``title`` (the source), ``rows`` (score labels), ``cols`` (error measures), ``values``
    (len(rows), len(cols)) raw Spearman correlations and ``agreement`` the same signed so that +1 is a
    score that ranks exactly like the error (the cell colour: green agrees, red disagrees).
    """
    n_cols = sum(max(len(p["cols"]), 1) for p in panels)
    fig, axes = plt.subplots(
        1,
        len(panels),
        figsize=(1.7 + 0.5 * n_cols + 0.15 * len(panels), 0.3 * max(len(p["rows"]) for p in panels) + 1.5),
        squeeze=False,
        gridspec_kw={"width_ratios": [max(len(p["cols"]), 1) for p in panels]},
    )
    for k, (ax, p) in enumerate(zip(axes[0], panels)):
        _heatmap(
            ax, p["values"], p["agreement"], p["rows"] if k == 0 else [""] * len(p["rows"]), p["cols"], "+.2f"
        )
        ax.set_title(p["title"], fontsize=8.5)
    fig.tight_layout()
    return fig


def sweep_heatmap(
    rows: Sequence[str], cols: Sequence[str], values: np.ndarray, colour: np.ndarray, outline: Sequence[int]
) -> Figure:
    """The metric sweep as one heatmap: a row per measure, a column per statistic and smoothing.

    values : (len(rows), len(cols)) the statistics (signed so that higher is better); colour : the same
    scaled to [-1, 1] per column (the cell colour); outline : the rows of the paper's two choices.
    """
    fig, ax = plt.subplots(figsize=(1.9 + 0.62 * len(cols), 0.17 * len(rows) + 1.4))
    _heatmap(ax, values, colour, rows, cols, ".2f", outline)
    ax.xaxis.tick_top()
    ax.set_xticks(range(len(cols)), cols, rotation=35, ha="left", fontsize=7)
    fig.tight_layout()
    return fig


def pose_error_ring(lines: Sequence[dict], n_panicles: int) -> Figure:
    """True pose error per camera around the ring, one line per variant.

    Each line: ``variant``, ``azimuth`` (k,) degrees of the camera around the panicle axis (from the
    first camera), ``trans_mm`` (k,) mean over panicles of the camera's translation error (mm),
    ``rot_deg`` (k,) the same for rotation (degrees).
    """
    fig, axes = plt.subplots(1, 2, figsize=(10.0, 3.4), squeeze=False)
    colours = plt.get_cmap("tab10")
    for j, (key, label) in enumerate(
        (("trans_mm", "translation error, mm"), ("rot_deg", "rotation error, deg"))
    ):
        ax = axes[0][j]
        for k, line in enumerate(lines):
            ax.plot(
                line["azimuth"],
                np.maximum(line[key], 1e-4),
                "o-",
                ms=2.5,
                lw=1.1,
                color=colours(k),
                label=VARIANT_LABELS.get(line["variant"], line["variant"]),
            )
        ax.set_yscale("log")
        ax.set_xlabel("camera azimuth around the panicle, degrees from the first camera")
        ax.set_ylabel(f"true {label}" + (f" (mean of {n_panicles})" if n_panicles > 1 else ""))
        ax.set_xlim(0, 360)
        ax.set_xticks(range(0, 361, 45))
        ax.grid(alpha=0.3, which="both")
    axes[0][1].legend(fontsize=7, frameon=False, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    return fig
