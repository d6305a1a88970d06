"""The counting sections: 3D seed count vs ground truth and seed weight, and 2D single-view counts vs 3D.

The fits come from :mod:`reports.analysis` (:func:`~reports.analysis.count_fits`,
:func:`~reports.analysis.fits_2d3d`); here they become ``count_fit.csv``,
``count2d_*.csv``, the scatter figures and the text around them. Each fit is
also appended to the page's ``fits.csv`` rows.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from reports import figures
from reports.analysis import (
    CountFits,
    Eligible2D,
    Extrapolation,
    Fits2D,
    count_fit_table,
    count_fits,
    eligible_2d,
    extrapolate,
    fits_2d3d,
    pick_views,
    predicted_pct,
    spread_summary,
)
from reports.config import ReportConfig
from reports.html import Section, Writer, esc, figure_html, file_link, note, num, table_html
from reports.run import Run, counts_3d, gt_by_panicle, gt_text

_FIT_NUMBERS = ("n", "slope", "intercept", "r2", "split_rmse")
"""The numeric columns of the fit tables on the page (keyed ``fit.<fit>.<column>``)."""


def _panel(row: dict, x, y, xlabel: str, ylabel: str, title: str, color: str = figures.BLUE) -> dict:
    """A panel of :func:`reports.figures.fit_panels`: the points ``x, y`` and the line of the fit ``row``."""
    return {
        "x": x,
        "y": y,
        "slope": row["slope"],
        "intercept": row["intercept"],
        "r2": row["r2"],
        "rmse": row["split_rmse"],
        "unit": row["unit"],
        "xlabel": xlabel,
        "ylabel": ylabel,
        "title": title,
        "color": color,
    }


def _gt_panel(
    row: dict, df: pd.DataFrame, xcol: str, xlabel: str, title: str, color: str = figures.BLUE
) -> dict:
    """The panel of GT count on the column ``xcol`` of ``df``, over all its rows."""
    return _panel(row, df[xcol], df["gt_seed_count"], xlabel, "ground-truth count", title, color)


def _completed_panel(row: dict, df: pd.DataFrame, has_t: pd.Series, xlabel: str, title: str) -> dict:
    """The panel of GT count on the completed count, over the rows ``has_t`` that have one."""
    return _panel(
        row,
        df.loc[has_t, "count_3d_total"],
        df.loc[has_t, "gt_seed_count"],
        xlabel,
        "ground-truth count",
        title,
        figures.ORANGE,
    )


def _fits_table(rows: list[dict], keyprefix: str = "fit") -> str:
    """The fit rows as a table on the page, numbers keyed ``<keyprefix>.<fit>.<column>``."""
    df = pd.DataFrame(rows)[["fit", "what", "n", "slope", "intercept", "r2", "split_rmse", "unit"]]
    return table_html(
        df,
        {"n": "d", "slope": ".4g", "intercept": ".4g", "r2": ".3f", "split_rmse": ".4g"},
        key=lambda r, c: f"{keyprefix}.{r['fit']}.{c}" if c in _FIT_NUMBERS else None,
        labels={"r2": "R²", "split_rmse": "10-split RMSE"},
    )


def _fit_notes(rows: list[dict]) -> list[str]:
    """A note for each fit that could not be made, saying why."""
    return [note(f"{esc(r['fit'])}: {esc(r['note'])}") for r in rows if r["note"]]


def _no_gt_note(run: Run) -> str:
    """The note of a section that needs the ground-truth count and has none."""
    return note("No ground-truth count: " + esc(run.dataset_note or "panicles.csv has no gt_seed_count"))


# ------------------------------------------------------------------ 3D count vs ground truth


def section_counts(run: Run, w: Writer, cfg: ReportConfig, fits: list[dict]) -> Section:
    """Our method's 3D count against the ground-truth count and seed weight (``count_fit.*``).

    Parameters
    ----------
    run : Run, the scanned run folder; variant ``ours``'s count.json files (ablation.csv where a
        folder lacks one) and the dataset's panicles.csv.
    w : Writer, writes ``count_fit.csv`` and the ``count_fit`` figure.
    cfg : ReportConfig, the splits of the held-out RMSE.
    fits : list of dict, the page's ``fits.csv`` rows; the section appends its
        :func:`reports.analysis.fit_row` rows (in place).

    Returns
    -------
    Section, the fits' figure, text and table (a note where the run has no count or no ground truth).
    """
    sec = Section("count", "Seed count vs ground truth and seed weight")
    c3 = counts_3d(run)
    gt, wt = gt_by_panicle(run, "gt_seed_count"), gt_by_panicle(run, "gt_seed_weight_g")
    if not c3:
        sec.body.append(
            note(
                "No 3D count of variant <code>ours</code> (<code>&lt;panicle&gt;/ours/count.json</code>). "
                "Run <code>panicle reconstruct DATASET --out RUN</code>."
            )
        )
        return sec
    if not gt:
        sec.body.append(_no_gt_note(run))
        return sec
    pids = [p for p in sorted(c3) if p in gt]
    tot = counts_3d(run, key="total")
    df = count_fit_table(c3, tot, gt, wt, pids, gt_text(run, pids, "variety"))
    w.csv(
        df,
        "count_fit.csv",
        "3D count (variant ours; visible seeds and completed with hidden seeds) with ground-truth "
        "count and seed weight per panicle (input)",
    )
    res = count_fits(df, cfg)
    fits.extend(res.rows)
    files = w.figure(figures.fit_panels(_count_panels(df, res)), "count_fit", "count fits")
    sec.body.append(_count_text(res, len(pids), cfg))
    sec.body.append(
        figure_html(
            files,
            "count vs ground truth scatter",
            f"Count fits; inputs {file_link('count_fit.csv')}, fit values {file_link('fits.csv')}.",
        )
    )
    sec.body.append(_fits_table(res.rows))
    sec.body += _fit_notes(res.rows)
    missing = sorted(set(c3) - set(gt))
    if missing:
        sec.body.append(note(f"No ground truth for {esc(', '.join(missing))}: left out."))
    return sec


def _count_panels(df: pd.DataFrame, res: CountFits) -> list[dict]:
    """The count figure's panels: visible count, completed count, seed weight (those that exist)."""
    panels = [
        _gt_panel(res.count, df, "count_3d", "3D count, visible seeds (ours)", "visible count → ground truth")
    ]
    if res.total is not None:
        panels.append(
            _completed_panel(
                res.total,
                df,
                res.has_total,
                "3D count with hidden seeds (ours)",
                "completed count → ground truth",
            )
        )
    if res.weight is not None:
        panels.append(
            _panel(
                res.weight,
                df[res.weight_x],
                df["gt_seed_weight_g"],
                "3D count (ours)",
                "seed weight, g",
                "count → seed weight",
                figures.GREEN,
            )
        )
    return panels


def _count_text(res: CountFits, n_panicles: int, cfg: ReportConfig) -> str:
    """The paragraph on the count fits: R² and held-out RMSE of each."""
    r_count, r_total, r_w = res.count, res.total, res.weight
    text = (
        f"<p>Least-squares line of the ground truth on our method's 3D count over {n_panicles} panicles. "
        "Visible seeds (the paper's count: local maxima of the seed density): R² = "
        f"{num(r_count['r2'], 'count.r2', '.3f')}; "
        "predicting the ground-truth count from it misses by "
        f"{num(r_count['split_rmse'], 'count.split_rmse', '.4g')} seeds "
        f"on average (RMSE on held-out panicles, {cfg.n_splits} random "
        f"{1 - cfg.test_fraction:.0%}/{cfg.test_fraction:.0%} splits). "
        "Hidden interior seeds are never seen, and their share varies with the panicle's size and "
        "compactness, so the "
        "visible count tracks the total only loosely. "
    )
    if r_total is not None:
        text += (
            "Completed with the hidden seeds (the counted seeds as the outer layer, the envelope inside it "
            "filled "
            "at one seed per spacing cubed, "
            "<code>reconstruct.count.estimate_total</code>): R² = "
            f"{num(r_total['r2'], 'count.total.r2', '.3f')}, RMSE "
            f"{num(r_total['split_rmse'], 'count.total.split_rmse', '.4g')} seeds. "
        )
    text += (
        f"For seed weight: R² = {num(r_w['r2'], 'weight.r2', '.3f')}, RMSE "
        f"{num(r_w['split_rmse'], 'weight.split_rmse', '.3g')} g per panicle.</p>"
        if r_w is not None
        else "No seed weight in panicles.csv.</p>"
    )
    return text


# ------------------------------------------------------------------ 2D single-view counts vs 3D counts


def section_2d3d(run: Run, w: Writer, cfg: ReportConfig, fits: list[dict]) -> Section:
    """One random 2D view's count against the 3D count, and how much the view matters (``count2d_*``).

    Parameters
    ----------
    run : Run, the scanned run folder; its ``<panicle>/count2d.json`` files, variant ``ours``'s 3D
        counts and the dataset's panicles.csv.
    w : Writer, writes ``count2d_vs_3d.csv``, ``count2d_views.csv``, ``count2d_spread.csv`` and the
        ``count2d_vs_3d`` and ``count2d_spread`` figures.
    cfg : ReportConfig, the seed of the view pick and the splits of the held-out RMSE.
    fits : list of dict, the page's ``fits.csv`` rows; the section appends its
        :func:`reports.analysis.fit_row` rows (in place).

    Returns
    -------
    Section, the fits' figure, text and table and the view spread (notes where the run lacks
    count2d.json, ground truth or two eligible panicles).
    """
    sec = Section("count2d", "2D single-view counts vs 3D counts")
    if not run.count2d:
        sec.body.append(
            note(
                "No <code>&lt;panicle&gt;/count2d.json</code> in this run (written by <code>panicle "
                "reconstruct</code>)."
            )
        )
        return sec
    gt, c3, ct = gt_by_panicle(run, "gt_seed_count"), counts_3d(run), counts_3d(run, key="total")
    if not gt:
        sec.body.append(_no_gt_note(run))
        return sec
    sel = eligible_2d(run.count2d, gt)
    if len(sel.eligible) < len(sel.visible):
        left_out = ", ".join(sorted(set(sel.visible) - set(sel.eligible)))
        sec.body.append(note(f"Left out (no ground truth or not four views): {esc(left_out)}."))
    sec.body.append(_view_pick_text(sel, len(run.count2d), cfg))
    if len(sel.eligible) < 2:
        sec.body.append(note("Fewer than two eligible panicles: no 2D/3D comparison."))
        return sec
    picked, views = pick_views(run.count2d, sel.eligible, gt, c3, ct, cfg.view_seed)
    res = fits_2d3d(picked, views, cfg)
    fits.extend(res.rows)
    ex = extrapolate(picked, views, res)
    _write_2d3d_tables(w, ex)
    f1 = w.figure(figures.fit_panels(_2d3d_panels(ex.picked, res)), "count2d_vs_3d", "2D vs 3D fits")
    sec.body.append(_2d3d_text(res))
    sec.body.append(
        figure_html(
            f1,
            "2D and 3D count fits",
            f"2D vs 3D; inputs {file_link('count2d_vs_3d.csv')}, fits {file_link('fits.csv')}.",
        )
    )
    sec.body.append(_fits_table(res.rows))
    if not np.isfinite(res.all_views["slope"]):
        sec.body.append(note(f"No view-spread figure: {esc(res.all_views['note'])}"))
        return sec
    sec.body += _spread_block(w, ex, res)
    return sec


def _view_pick_text(sel: Eligible2D, n_count2d: int, cfg: ReportConfig) -> str:
    """The paragraph on which panicles take part and how their single view is drawn."""
    return (
        f"<p>Following the paper, only panicles lying wholly inside all four views 90° apart are used: "
        f"{len(sel.eligible)} of {n_count2d}"
        + (f" (cut by the frame: {esc(', '.join(sel.cut))})" if sel.cut else "")
        + ". "
        "For each, one of its four views is drawn at random (numpy "
        f"<code>default_rng({cfg.view_seed})</code>, one draw per "
        "panicle in sorted id order) as the single 2D image; its count is the number of segmented seed "
        "instances.</p>"
    )


def _write_2d3d_tables(w: Writer, ex: Extrapolation) -> None:
    """``count2d_vs_3d.csv``, ``count2d_views.csv`` and ``count2d_spread.csv``."""
    w.csv(
        ex.picked,
        "count2d_vs_3d.csv",
        "eligible panicles: GT, 3D counts (visible, completed), the picked 2D view and its count "
        "(input), 3D prediction",
    )
    w.csv(
        ex.views,
        "count2d_views.csv",
        "all four 90° views per eligible panicle: 2D count and its extrapolation (fit on all views)",
    )
    w.csv(ex.spread, "count2d_spread.csv", "per panicle range of the four extrapolated counts, % of GT")


def _2d3d_panels(df: pd.DataFrame, res: Fits2D) -> list[dict]:
    """The 2D/3D figure's panels: single view, visible 3D count, completed 3D count (where fitted)."""
    panels = [
        _gt_panel(res.single, df, "count_2d", "2D count (one view)", "single 2D view → GT", figures.PURPLE),
        _gt_panel(res.three_d, df, "count_3d", "3D count, visible (ours)", "3D visible → GT"),
    ]
    if res.total:
        panels.append(
            _completed_panel(res.total, df, res.has_total, "3D count with hidden (ours)", "3D completed → GT")
        )
    return panels


def _2d3d_text(res: Fits2D) -> str:
    """The paragraph comparing the single view's fit with the 3D fits on the same panicles."""
    r2d, r3d, rtot = res.single, res.three_d, res.total
    text = (
        f"<p>Single 2D view: R² = {num(r2d['r2'], 'count2d.single.r2', '.3f')}, RMSE "
        f"{num(r2d['split_rmse'], 'count2d.single.split_rmse', '.4g')} seeds; 3D count of the visible seeds "
        "on the same panicles: "
        f"R² = {num(r3d['r2'], 'count2d.3d.r2', '.3f')}, RMSE "
        f"{num(r3d['split_rmse'], 'count2d.3d.split_rmse', '.4g')} seeds"
    )
    if rtot:
        text += (
            f"; completed with the hidden seeds: R² = {num(rtot['r2'], 'count2d.3d_total.r2', '.3f')}, RMSE "
            f"{num(rtot['split_rmse'], 'count2d.3d_total.split_rmse', '.4g')} seeds"
        )
    return text + ".</p>"


def _spread_block(w: Writer, ex: Extrapolation, res: Fits2D) -> list[str]:
    """The view-spread figure and its paragraph: how far apart the four views' extrapolated counts lie."""
    f2 = w.figure(figures.view_spread(ex.views, predicted_pct(ex, res)), "count2d_spread", "2D view spread")
    rall = res.all_views
    median_pct, max_pct = spread_summary(ex.spread)
    text = (
        "<p>How much the answer depends on which side of the panicle the camera sees: the line of GT on 2D "
        "count refitted on "
        f"all four views of every panicle (R² = {num(rall['r2'], 'count2d.all.r2', '.3f')}, {rall['n']} "
        "images) extrapolates each "
        "view to a full count. The four views of one panicle span a median of "
        f"{num(median_pct, 'count2d.spread.median_pct', '.3g')} % "
        f"of its ground truth (largest {num(max_pct, 'count2d.spread.max_pct', '.3g')} %).</p>"
    )
    figure = figure_html(
        f2,
        "per-panicle spread of 2D extrapolations",
        f"Per-panicle spread over the four 90° views (dots; cross: the 3D count's fitted value); "
        f"values {file_link('count2d_views.csv')}, {file_link('count2d_spread.csv')}.",
    )
    return [text, figure]
