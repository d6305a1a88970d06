"""TODO: module docstring."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from reports import figures
from reports.analysis import fit_row, gt_column, total_fit
from reports.config import ReportConfig
from reports.html import Section, Writer, esc, figure_html, link, note, num, table_html
from reports.run import Run, counts_3d


def _panel(row: dict, x, y, xlabel: str, ylabel: str, title: str, color: str = "#1f77b4") -> dict:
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


def _fits_table(rows: list[dict], keyprefix: str = "fit") -> str:
    df = pd.DataFrame(rows)[["fit", "what", "n", "slope", "intercept", "r2", "split_rmse", "unit"]]
    return table_html(
        df,
        {"n": "d", "slope": ".4g", "intercept": ".4g", "r2": ".3f", "split_rmse": ".4g"},
        key=lambda r, c: (
            f"{keyprefix}.{r['fit']}.{c}" if c in ("n", "slope", "intercept", "r2", "split_rmse") else None
        ),
        labels={"r2": "R²", "split_rmse": "10-split RMSE"},
    )


def section_counts(run: Run, w: Writer, cfg: ReportConfig, fits: list[dict]) -> Section:
    sec = Section("count", "Seed count vs ground truth and seed weight")
    c3 = counts_3d(run)
    gt, wt = gt_column(run, "gt_seed_count"), gt_column(run, "gt_seed_weight_g")
    if not c3:
        sec.body.append(
            note(
                "No 3D count of variant <code>ours</code> (<code>&lt;panicle&gt;/ours/count.json</code>). "
                "Run <code>panicle reconstruct DATASET --out RUN</code>."
            )
        )
        return sec
    if not gt:
        sec.body.append(
            note("No ground-truth count: " + esc(run.dataset_note or "panicles.csv has no gt_seed_count"))
        )
        return sec
    pids = [p for p in sorted(c3) if p in gt]
    tot = counts_3d(run, key="total")
    df = pd.DataFrame(
        {
            "panicle": pids,
            "variety": [
                str(run.gt.loc[p, "variety"])
                if run.gt is not None and "variety" in run.gt.columns and p in run.gt.index
                else ""
                for p in pids
            ],
            "count_3d": [c3[p] for p in pids],
            "count_3d_total": [tot.get(p, math.nan) for p in pids],
            "gt_seed_count": [gt[p] for p in pids],
            "gt_seed_weight_g": [wt.get(p, math.nan) for p in pids],
        }
    )
    w.csv(
        df,
        "count_fit.csv",
        "3D count (variant ours; visible seeds and completed with hidden seeds) with ground-truth "
        "count and seed weight per panicle (input)",
    )
    r_count = fit_row(
        "count_3d_vs_gt", "count_3d", "gt_seed_count", df["count_3d"], df["gt_seed_count"], "seeds", cfg
    )
    panels = [
        _panel(
            r_count,
            df["count_3d"],
            df["gt_seed_count"],
            "3D count, visible seeds (ours)",
            "ground-truth count",
            "visible count → ground truth",
        )
    ]
    rows = [r_count]
    r_total, has_t = total_fit(df, "count_3d_total_vs_gt", cfg)
    if r_total is not None:
        rows.append(r_total)
        panels.append(
            _panel(
                r_total,
                df.loc[has_t, "count_3d_total"],
                df.loc[has_t, "gt_seed_count"],
                "3D count with hidden seeds (ours)",
                "ground-truth count",
                "completed count → ground truth",
                "#ff7f0e",
            )
        )
    r_w = None
    if np.isfinite(df["gt_seed_weight_g"]).any():
        xw = df["count_3d_total"] if r_total is not None else df["count_3d"]
        r_w = fit_row(
            "count_3d_vs_weight",
            "count_3d_total" if r_total is not None else "count_3d",
            "gt_seed_weight_g",
            xw,
            df["gt_seed_weight_g"],
            "g",
            cfg,
        )
        rows.append(r_w)
        panels.append(
            _panel(
                r_w,
                xw,
                df["gt_seed_weight_g"],
                "3D count (ours)",
                "seed weight, g",
                "count → seed weight",
                "#2ca02c",
            )
        )
    fits.extend(rows)
    files = w.figure(figures.fit_panels(panels), "count_fit", "count fits")
    text = (
        f"<p>Least-squares line of the ground truth on our method's 3D count over {len(pids)} panicles. "
        f"Visible seeds (the paper's count: local maxima of the seed density): R² = {num(r_count['r2'], 'count.r2', '.3f')}; "
        f"predicting the ground-truth count from it misses by {num(r_count['split_rmse'], 'count.split_rmse', '.4g')} seeds "
        f"on average (RMSE on held-out panicles, {cfg.n_splits} random {1 - cfg.test_fraction:.0%}/{cfg.test_fraction:.0%} splits). "
        "Hidden interior seeds are never seen, and their share varies with the panicle's size and compactness, so the "
        "visible count tracks the total only loosely. "
    )
    if r_total is not None:
        text += (
            f"Completed with the hidden seeds (the counted seeds as the outer layer, the envelope inside it filled "
            "at one seed per spacing cubed, "
            f"<code>reconstruct.count.estimate_total</code>): R² = {num(r_total['r2'], 'count.total.r2', '.3f')}, RMSE "
            f"{num(r_total['split_rmse'], 'count.total.split_rmse', '.4g')} seeds. "
        )
    text += (
        f"For seed weight: R² = {num(r_w['r2'], 'weight.r2', '.3f')}, RMSE "
        f"{num(r_w['split_rmse'], 'weight.split_rmse', '.3g')} g per panicle.</p>"
        if r_w is not None
        else "No seed weight in panicles.csv.</p>"
    )
    sec.body.append(text)
    sec.body.append(
        figure_html(
            files,
            "count vs ground truth scatter",
            f"Count fits; inputs {link('count_fit.csv')}, fit values {link('fits.csv')}.",
        )
    )
    sec.body.append(_fits_table(rows))
    for r in rows:
        if r["note"]:
            sec.body.append(note(f"{esc(r['fit'])}: {esc(r['note'])}"))
    missing = sorted(set(c3) - set(gt))
    if missing:
        sec.body.append(note(f"No ground truth for {esc(', '.join(missing))}: left out."))
    return sec


def section_2d3d(run: Run, w: Writer, cfg: ReportConfig, fits: list[dict]) -> Section:
    sec = Section("count2d", "2D single-view counts vs 3D counts")
    if not run.count2d:
        sec.body.append(
            note(
                "No <code>&lt;panicle&gt;/count2d.json</code> in this run (written by <code>panicle reconstruct</code>)."
            )
        )
        return sec
    gt, c3, ct = gt_column(run, "gt_seed_count"), counts_3d(run), counts_3d(run, key="total")
    if not gt:
        sec.body.append(
            note("No ground-truth count: " + esc(run.dataset_note or "panicles.csv has no gt_seed_count"))
        )
        return sec
    visible = sorted(p for p, d in run.count2d.items() if d.get("all_fully_visible"))
    cut = sorted(p for p in run.count2d if p not in visible)
    elig = [p for p in visible if p in gt and len(run.count2d[p].get("counts_90", [])) == 4]
    if len(elig) < len(visible):
        sec.body.append(
            note(
                f"Left out (no ground truth or not four views): {esc(', '.join(sorted(set(visible) - set(elig))))}."
            )
        )
    sec.body.append(
        f"<p>Following the paper, only panicles lying wholly inside all four views 90° apart are used: "
        f"{len(elig)} of {len(run.count2d)}"
        + (f" (cut by the frame: {esc(', '.join(cut))})" if cut else "")
        + ". "
        f"For each, one of its four views is drawn at random (numpy <code>default_rng({cfg.view_seed})</code>, one draw per "
        "panicle in sorted id order) as the single 2D image; its count is the number of segmented seed instances.</p>"
    )
    if len(elig) < 2:
        sec.body.append(note("Fewer than two eligible panicles: no 2D/3D comparison."))
        return sec
    rng = np.random.default_rng(cfg.view_seed)
    rows, views = [], []
    for p in elig:
        d = run.count2d[p]
        k = int(rng.integers(4))
        ids, az = d.get("views_90", [""] * 4), d.get("azimuth_deg", [math.nan] * 4)
        rows.append(
            {
                "panicle": p,
                "gt_seed_count": gt[p],
                "count_3d": c3.get(p, math.nan),
                "count_3d_total": ct.get(p, math.nan),
                "view_pick": k,
                "frame_id": str(ids[k]),
                "azimuth_deg": az[k],
                "count_2d": float(d["counts_90"][k]),
            }
        )
        for j in range(4):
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
    df, vw = pd.DataFrame(rows), pd.DataFrame(views)
    r2d = fit_row(
        "count_2d_single_vs_gt",
        "count_2d",
        "gt_seed_count",
        df["count_2d"],
        df["gt_seed_count"],
        "seeds",
        cfg,
    )
    has3 = np.isfinite(df["count_3d"])
    r3d = fit_row(
        "count_3d_vs_gt_2d_subset",
        "count_3d",
        "gt_seed_count",
        df.loc[has3, "count_3d"],
        df.loc[has3, "gt_seed_count"],
        "seeds",
        cfg,
    )
    rtot, has_t = total_fit(df, "count_3d_total_vs_gt_2d_subset", cfg)
    rall = fit_row(
        "count_2d_all_views_vs_gt",
        "count_2d",
        "gt_seed_count",
        vw["count_2d"],
        vw["gt_seed_count"],
        "seeds",
        cfg,
    )
    fits.extend([r2d, r3d] + ([rtot] if rtot else []) + [rall])
    # the 3D prediction marked in the spread figure: the completed count where there is one
    best, bx = (rtot, "count_3d_total") if rtot else (r3d, "count_3d")
    df["count_3d_predicted"] = best["slope"] * df[bx] + best["intercept"]
    df["count_3d_predicted_pct_of_gt"] = 100.0 * df["count_3d_predicted"] / df["gt_seed_count"]
    vw["extrapolated"] = rall["slope"] * vw["count_2d"] + rall["intercept"]
    vw["extrapolated_pct_of_gt"] = 100.0 * vw["extrapolated"] / vw["gt_seed_count"]
    spread = (
        vw.groupby("panicle", sort=True)
        .agg(
            gt_seed_count=("gt_seed_count", "first"),
            min_pct_of_gt=("extrapolated_pct_of_gt", "min"),
            max_pct_of_gt=("extrapolated_pct_of_gt", "max"),
        )
        .reset_index()
    )
    spread["range_pct_of_gt"] = spread["max_pct_of_gt"] - spread["min_pct_of_gt"]
    w.csv(
        df,
        "count2d_vs_3d.csv",
        "eligible panicles: GT, 3D counts (visible, completed), the picked 2D view and its count "
        "(input), 3D prediction",
    )
    w.csv(
        vw,
        "count2d_views.csv",
        "all four 90° views per eligible panicle: 2D count and its extrapolation (fit on all views)",
    )
    w.csv(spread, "count2d_spread.csv", "per panicle range of the four extrapolated counts, % of GT")
    panels = [
        _panel(
            r2d,
            df["count_2d"],
            df["gt_seed_count"],
            "2D count (one view)",
            "ground-truth count",
            "single 2D view → GT",
            "#9467bd",
        ),
        _panel(
            r3d,
            df["count_3d"],
            df["gt_seed_count"],
            "3D count, visible (ours)",
            "ground-truth count",
            "3D visible → GT",
        ),
    ]
    if rtot:
        panels.append(
            _panel(
                rtot,
                df.loc[has_t, "count_3d_total"],
                df.loc[has_t, "gt_seed_count"],
                "3D count with hidden (ours)",
                "ground-truth count",
                "3D completed → GT",
                "#ff7f0e",
            )
        )
    f1 = w.figure(figures.fit_panels(panels), "count2d_vs_3d", "2D vs 3D fits")
    text = (
        f"<p>Single 2D view: R² = {num(r2d['r2'], 'count2d.single.r2', '.3f')}, RMSE "
        f"{num(r2d['split_rmse'], 'count2d.single.split_rmse', '.4g')} seeds; 3D count of the visible seeds on the same panicles: "
        f"R² = {num(r3d['r2'], 'count2d.3d.r2', '.3f')}, RMSE {num(r3d['split_rmse'], 'count2d.3d.split_rmse', '.4g')} seeds"
    )
    if rtot:
        text += (
            f"; completed with the hidden seeds: R² = {num(rtot['r2'], 'count2d.3d_total.r2', '.3f')}, RMSE "
            f"{num(rtot['split_rmse'], 'count2d.3d_total.split_rmse', '.4g')} seeds"
        )
    sec.body.append(text + ".</p>")
    sec.body.append(
        figure_html(
            f1,
            "2D and 3D count fits",
            f"2D vs 3D; inputs {link('count2d_vs_3d.csv')}, fits {link('fits.csv')}.",
        )
    )
    sec.body.append(_fits_table([r2d, r3d] + ([rtot] if rtot else []) + [rall]))
    if not np.isfinite(rall["slope"]):
        sec.body.append(note(f"No view-spread figure: {esc(rall['note'])}"))
        return sec
    shown = has_t if rtot else has3  # panicles with the count the prediction came from
    f2 = w.figure(
        figures.view_spread(
            vw,
            df.loc[shown, ["panicle"]].assign(
                predicted_pct_of_gt=df.loc[shown, "count_3d_predicted_pct_of_gt"]
            ),
        ),
        "count2d_spread",
        "2D view spread",
    )
    rng_pct = spread["range_pct_of_gt"].to_numpy(float)
    sec.body.append(
        f"<p>How much the answer depends on which side of the panicle the camera sees: the line of GT on 2D count refitted on "
        f"all four views of every panicle (R² = {num(rall['r2'], 'count2d.all.r2', '.3f')}, {rall['n']} images) extrapolates each "
        f"view to a full count. The four views of one panicle span a median of {num(float(np.median(rng_pct)), 'count2d.spread.median_pct', '.3g')} % "
        f"of its ground truth (largest {num(float(np.max(rng_pct)), 'count2d.spread.max_pct', '.3g')} %).</p>"
    )
    sec.body.append(
        figure_html(
            f2,
            "per-panicle spread of 2D extrapolations",
            f"Per-panicle spread over the four 90° views (dots; cross: the 3D count's fitted value); "
            f"values {link('count2d_views.csv')}, {link('count2d_spread.csv')}.",
        )
    )
    return sec
