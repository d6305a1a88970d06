"""The metric sweep (``panicle sweep``): every patch comparison's response to pose noise, as a heatmap.

Reads ``sweep_summary.csv`` (one row per measure: a combination of colour x
normalisation x representation x comparison at one smoothing sigma, plain or
leave-one-view-out). The heatmap has a row per combination (plain and
held-out) and a column per statistic and smoothing; the paper's two choices
are framed. Rows are ordered best first by the correlation with the true pose
error (by the noise scale where the dataset has no ground truth).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from reports import figures
from reports.html import Section, Writer, esc, figure_html, file_link, note, num, table_html
from reports.run import Run, need_columns

SWEEP_STATS = {
    "spearman_error": "ρ true error",
    "spearman_scale": "ρ scale",
    "spearman_scale_per_panicle": "ρ scale, per panicle",
    "effect_size": "effect size",
}
"""The statistics of ``sweep_summary.csv`` shown (column -> heading), all signed so that higher is better."""


def sweep_matrix(
    summary: pd.DataFrame,
) -> tuple[list[str], list[str], np.ndarray, np.ndarray, list[int], str]:
    """The heatmap of :func:`reports.figures.sweep_heatmap` from ``sweep_summary.csv``.

    Returns the row labels (``[held-out] combination``), the column labels (``statistic, σ``), the
    values, their colours (correlations as they are; the effect size divided by its column's largest
    magnitude), the rows of the paper's choices, and the statistic the rows are ordered by
    (``spearman_error`` where any is finite, else ``spearman_scale``): best first by its largest value
    over the smoothings.
    """
    stats = [s for s in SWEEP_STATS if s in summary.columns and np.isfinite(summary[s].to_numpy(float)).any()]
    order_by = "spearman_error" if "spearman_error" in stats else "spearman_scale"
    smooths = sorted(summary["smooth"].unique())
    keys = list(dict.fromkeys(zip(summary["lovo"].astype(int), summary["combination"])))
    idx = summary.set_index(["lovo", "combination", "smooth"])
    cols = [(s, sm) for s in stats for sm in smooths]
    values = np.full((len(keys), len(cols)), np.nan)
    for i, (lovo, comb) in enumerate(keys):
        for j, (s, sm) in enumerate(cols):
            if (lovo, comb, sm) in idx.index:
                values[i, j] = float(idx.loc[(lovo, comb, sm), s])
    ranked = values[:, [j for j, c in enumerate(cols) if c[0] == order_by]]
    best = np.where(np.isfinite(ranked), ranked, -np.inf).max(axis=1)
    order = np.argsort(-best, kind="stable")
    values, keys = values[order], [keys[k] for k in order]
    colour = values.copy()
    for j, (s, _) in enumerate(cols):
        if s == "effect_size":
            top = np.nanmax(np.abs(values[:, j])) if np.isfinite(values[:, j]).any() else 0.0
            colour[:, j] = values[:, j] / top if top > 0 else np.nan
    paper = set(summary.loc[summary["paper"].astype(int) == 1, "combination"])
    rows = [f"{'held-out ' if lovo else ''}{comb}" for lovo, comb in keys]
    outline = [i for i, (_, comb) in enumerate(keys) if comb in paper]
    labels = [f"{SWEEP_STATS[s]}, σ {sm:g}" for s, sm in cols]
    return rows, labels, values, colour, outline, order_by


def section_sweep(run: Run, w: Writer) -> Section:
    """The sweep's heatmap, the best measures and where the paper's two choices stand.

    Parameters
    ----------
    run : Run, the scanned run folder; its ``sweep_summary.csv`` (``panicle sweep``).
    w : Writer, copies ``sweep_summary.csv`` and writes the ``sweep`` figure.

    Returns
    -------
    Section, the heatmap and a table of the best measures and the paper's (a note where the run has no
    sweep).
    """
    sec = Section("sweep", "Which comparison responds best to pose error: the metric sweep")
    if "sweep_summary" not in run.tables:
        sec.body.append(
            note(
                "No <code>sweep_summary.csv</code> in this run. Run "
                "<code>panicle sweep DATASET --out RUN</code> (every colour x normalisation x "
                "representation x comparison, plain and held-out)."
            )
        )
        return sec
    df = run.tables["sweep_summary"]
    need_columns(df, ("measure", "smooth", "lovo", "combination", "paper"), run.root / "sweep_summary.csv")
    w.copy(
        run.root / "sweep_summary.csv",
        "sweep_summary.csv",
        "the metric sweep's summary (copied from the run)",
    )
    rows, cols, values, colour, outline, order_by = sweep_matrix(df)
    files = w.figure(
        figures.sweep_heatmap(rows, cols, values, colour, outline), "sweep", "metric sweep heatmap"
    )
    ranked = df.sort_values(order_by, ascending=False, kind="stable", na_position="last")
    top = ranked.head(5)
    paper = ranked[ranked["paper"].astype(int) == 1]
    rank_of = {m: k + 1 for k, m in enumerate(ranked["measure"])}
    no_truth = order_by != "spearman_error"
    sec.body.append(
        "<p>Every way the paper considered of comparing a seed's photo patch with its render (colour × "
        "normalisation × representation × MSE/SSIM, plus PSNR), each plain and held-out "
        "(leave-one-view-out), at each pre-smoothing σ of the gradient and Laplacian, under the noise "
        "harness's pose noise. "
        "Statistics are signed so that higher is better: the Spearman correlation with the true median "
        "camera error and with the noise scale (pooled, and per panicle), and the effect size (the change "
        "from scale 0 to 2 over the spread across trials). Rows are ordered by "
        f"<i>{esc(SWEEP_STATS[order_by])}</i> (best first); the paper's two choices are framed.</p>"
    )
    if no_truth:
        sec.body.append(note("The sweep's dataset has no ground truth: the true-error columns are absent."))
    best = ranked.iloc[0]
    paper_text = [
        f"<code>{esc(m)}</code> {num(v, f'sweep.{m}.{order_by}', '+.3f')} (rank {rank_of[m]})"
        for m, v in zip(paper["measure"].head(6), paper[order_by].head(6))
    ]
    sec.body.append(
        f"<p>Best of {len(ranked)} measures: <code>{esc(best['measure'])}</code> "
        f"({esc(SWEEP_STATS[order_by])} {num(best[order_by], 'sweep.best.' + order_by, '+.3f')}). "
        "The paper's: " + "; ".join(paper_text) + ".</p>"
    )
    sec.body.append(
        figure_html(
            files,
            "metric sweep heatmap: one row per comparison, one column per statistic and smoothing",
            f"The metric sweep; values {file_link('sweep_summary.csv')}. Colour: the correlations as they "
            "are, the effect size relative to its column's largest.",
        )
    )
    shown = pd.concat([top, paper[~paper["measure"].isin(top["measure"])]])
    cols_shown = ["measure", "paper", *[s for s in SWEEP_STATS if s in shown.columns], "n"]
    sec.body.append(
        "<details><summary>The five best measures and the paper's</summary>"
        + table_html(
            shown[cols_shown],
            {"paper": "d", "n": "d", **{s: "+.3f" for s in SWEEP_STATS}},
            key=lambda r, c: f"sweep.{r['measure']}.{c}" if c in SWEEP_STATS else None,
            labels=SWEEP_STATS,
        )
        + "</details>"
    )
    return sec
