"""The scoring sections: ablation of the pipeline, response to pose noise, and the metric's validation.

Each reads one table of the run (``ablation.csv`` or the variant folders,
``noise.csv``, ``validation.csv``), writes what it shows as CSV beside the
page (means with 95 % CIs from :func:`reports.analysis.ci_rows`) and draws
the paper's bar and response figures.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pandas as pd

from metrics.score_fields import LOWER_IS_BETTER
from reports import figures
from reports.analysis import ci_rows
from reports.html import Section, Writer, esc, figure_html, file_link, fmt, note, num, table_html
from reports.run import (
    ERROR_KEYS,
    PAPER_VARIANTS,
    SCORE_KEYS,
    Run,
    has_finite_values,
    is_number,
    need_columns,
    paper_order,
    per_panicle_results,
)

SHOWN_METRICS = ("ab_mse", "ab_ssim", "lovo_rel_ab_mse", "trans_mm_median")
"""The metrics the ablation and noise figures show, one panel each, where the table has values."""


def _shown_metrics(df) -> list[str]:
    """The :data:`SHOWN_METRICS` with at least one finite value in ``df``."""
    return [m for m in SHOWN_METRICS if has_finite_values(df, m)]


def ci_table_html(
    ci: pd.DataFrame, by: str, metrics: Sequence[str], order: Sequence, label: Callable[[Any], str]
) -> str:
    """A table of :func:`reports.analysis.ci_rows`: one row per group of ``order``, one column per metric.

    Each cell shows ``mean [ci_low, ci_high]`` keyed ``<by>.<group>.<metric>.<mean|ci_low|ci_high>``
    (a numeric group formatted with ``:g``).

    Parameters
    ----------
    ci : pandas.DataFrame, rows ``<by>, metric, n, mean, ci_low, ci_high``
        (:func:`~reports.analysis.ci_rows`).
    by : str, the group column (``variant``, ``scale``).
    metrics : sequence of str, the metric columns of the table, in order.
    order : sequence, the groups (values of ``by``), one row each, in order.
    label : callable, a group's display name in the first column.

    Returns
    -------
    str, the ``<table>`` element; its second column is the number of panicles (the largest ``n``).
    """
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
                f"<small>[{num(r['ci_low'], f'{k}.{m}.ci_low')}, "
                f"{num(r['ci_high'], f'{k}.{m}.ci_high')}]</small></td>"
            )
        rows.append("<tr>" + "".join(cells) + "</tr>")
    return (
        f"<table><thead><tr><th>{esc(by)}</th><th>panicles</th>{head}</tr></thead>"
        f"<tbody>{''.join(rows)}</tbody></table>"
    )


def section_ablation(run: Run, w: Writer) -> Section:
    """Each variant's mean score over panicles with its 95 % CI (``ablation_*``): the paper's ablation.

    Parameters
    ----------
    run : Run, the scanned run folder; its ``ablation.csv``, else its variant folders' JSON files.
    w : Writer, writes ``ablation_per_panicle.csv``, ``ablation_ci.csv`` and the ``ablation`` figure.

    Returns
    -------
    Section, the bars, the table of means and CIs and notes on what the run lacks (only a note
    where it has no ablation or nothing scored).
    """
    sec = Section("ablation", "Reconstruction quality: ablation of the pipeline")
    if not run.variants and "ablation" not in run.tables:
        sec.body.append(
            note(
                "No ablation in this run (no <code>ablation.csv</code> and no "
                "<code>&lt;panicle&gt;/&lt;variant&gt;/</code> folders). "
                "Run <code>panicle ablate DATASET --out RUN</code>."
            )
        )
        return sec
    df, metrics, variants = _ablation_inputs(run, w)
    if not metrics:
        sec.body.append(
            note(
                "The variant folders hold no <code>score.json</code> or <code>pose_error.json</code>: "
                "nothing to compare "
                "(reconstruct without <code>--no-score</code>)."
            )
        )
        return sec
    ci = ci_rows(df, "variant", metrics, variants)
    # "reports.stats.mean_ci" is the name the page was written with: that function is gone and the CI is
    # metrics.aggregate.mean_ci_finite's (through ci_rows). The text stays, as every byte of the page
    # does, until the next intended output change.
    w.csv(
        ci, "ablation_ci.csv", "mean and 95 % CI over panicles per variant and metric (reports.stats.mean_ci)"
    )
    files = w.figure(figures.ablation_bars(ci, variants, metrics), "ablation", "ablation bars")
    sec.body.append(_ablation_text(metrics))
    sec.body.append(
        figure_html(
            files,
            "ablation bar charts",
            f"Ablation, {len(variants)} variants, inputs {file_link('ablation_per_panicle.csv')}, "
            f"values {file_link('ablation_ci.csv')}.",
        )
    )
    sec.body.append(
        ci_table_html(ci, "variant", metrics, variants, lambda v: figures.VARIANT_LABELS.get(v, v))
    )
    sec.body += _ablation_notes(variants, metrics)
    return sec


def _ablation_inputs(run: Run, w: Writer) -> tuple[pd.DataFrame, list[str], list[str]]:
    """The run's per panicle x variant results, written as ``ablation_per_panicle.csv``.

    Returns the table (:func:`reports.run.per_panicle_results`), the metrics it has values of
    (:data:`SHOWN_METRICS`) and its variants in :func:`reports.run.paper_order`.
    """
    df, source = per_panicle_results(run)
    metrics = _shown_metrics(df)
    variants = paper_order(df["variant"] if "variant" in df.columns else ())
    cols = [
        c
        for c in ("panicle", "variant", "count", "gt_seed_count") + SCORE_KEYS + ERROR_KEYS
        if c in df.columns
    ]
    w.csv(
        df[cols],
        "ablation_per_panicle.csv",
        f"per panicle x variant scores and true errors (input; from {source})",
    )
    return df, metrics, variants


def _ablation_text(metrics: list[str]) -> str:
    """The paragraph saying what the ablation bars show (which way each metric improves)."""
    return (
        "<p>Each pipeline variant's reconstruction scored against the photos without ground truth "
        "(αβ-MSE: lower is better; αβ-SSIM: higher is better"
        + (
            "; leave-one-view-out relative αβ-MSE, each seed's error over its photo patch's gradient energy "
            "and so "
            "comparable between captures: lower is better"
            if "lovo_rel_ab_mse" in metrics
            else ""
        )
        + ")"
        + (
            ", beside the <em>true</em> median camera-pose error that only synthetic data can give"
            if "trans_mm_median" in metrics
            else ""
        )
        + ". Bars: mean over panicles; whiskers: 95 % confidence interval of that mean (Student t).</p>"
    )


def _ablation_notes(variants: list[str], metrics: list[str]) -> list[str]:
    """Notes on the paper's variants the run lacks and on a missing true pose error."""
    notes = []
    missing = [v for v in PAPER_VARIANTS if v not in variants]
    if missing:
        notes.append(
            note(
                f"Missing variants: {esc(', '.join(missing))} (run <code>panicle ablate</code> for all five)."
            )
        )
    if "trans_mm_median" not in metrics:
        notes.append(
            note(
                "No true pose error (<code>pose_error.json</code> is written only where the dataset has "
                "<code>gt/</code>)."
            )
        )
    return notes


def section_noise(run: Run, w: Writer) -> Section:
    """Each score's mean over panicles per injected pose-noise scale, with 95 % CIs (``noise_*``).

    Parameters
    ----------
    run : Run, the scanned run folder; its ``noise.csv`` (trials per panicle x scale).
    w : Writer, writes ``noise_per_panicle.csv``, ``noise_ci.csv`` and the ``noise_response`` figure.

    Returns
    -------
    Section, the response figure and the table of means and CIs (a note where there is no noise.csv).
    """
    sec = Section("noise", "Metric response to injected pose noise")
    if "noise" not in run.tables:
        sec.body.append(
            note("No <code>noise.csv</code> in this run. Run <code>panicle noise DATASET --out RUN</code>.")
        )
        return sec
    df = run.tables["noise"]
    need_columns(df, ("panicle", "scale"), run.root / "noise.csv")
    metrics = _shown_metrics(df)
    cols = [c for c in SCORE_KEYS + ERROR_KEYS if c != "n_seeds" and c in df.columns]
    per = df.groupby(["panicle", "scale"], sort=True)[cols].mean().reset_index()
    per.insert(2, "n_trials", df.groupby(["panicle", "scale"], sort=True).size().to_numpy())
    w.csv(per, "noise_per_panicle.csv", "per panicle x scale means over trials (input; from noise.csv)")
    scales = sorted(per["scale"].unique())
    ci = ci_rows(per, "scale", metrics, scales)
    w.csv(ci, "noise_ci.csv", "mean and 95 % CI over panicles per noise scale and metric")
    files = w.figure(figures.noise_response(ci, metrics), "noise_response", "noise response")
    sec.body.append(
        "<p>Every camera pose perturbed by Gaussian noise (translation σ = scale × 0.4 mm, rotation σ = "
        "scale × 0.0005 rad), "
        "the cloud re-fused and scored. A useful metric rises (MSE) or falls (SSIM) steadily with the noise. "
        f"{per['panicle'].nunique()} panicles, {len(scales)} scales, up to {int(per['n_trials'].max())} "
        "trial(s) each "
        "(trials averaged per panicle first); whiskers: 95 % CI over panicles.</p>"
    )
    sec.body.append(
        figure_html(
            files,
            "metric vs noise scale",
            f"Noise response; inputs {file_link('noise_per_panicle.csv')}, values "
            f"{file_link('noise_ci.csv')}.",
        )
    )
    sec.body.append(ci_table_html(ci, "scale", metrics, scales, lambda s: f"{s:g}"))
    return sec


_EXPECTED_SIGN = {m: 1 if lower else -1 for m, lower in LOWER_IS_BETTER.items()}
"""Sign of the Spearman correlation of a working score with the true error: +1 for the scores where
lower is better (errors grow with it, like MSE), -1 for the similarities (:data:`LOWER_IS_BETTER`)."""


_VALIDATION_TEXT = (
    "<p>Spearman rank correlation between each ground-truth-free score and the known error (noise scale, "
    "true pose error, Chamfer distance to the true surface). Errors grow with MSE and shrink with "
    "SSIM/PSNR, so a trustworthy metric has the expected sign and |ρ| near 1. Rows <code>noise</code> and "
    "<code>ablation</code> pool every panicle (panicles differ in texture, so their scores differ even at "
    "equal error; <code>rel_ab_mse</code> and <code>lovo_rel_ab_mse</code> divide each seed's αβ-MSE by "
    "its photo patch's own gradient energy, which takes out most of that difference); rows "
    "<code>*-within</code> average each panicle's own correlation (n = panicles): how well the metric "
    "ranks reconstructions of the same capture, which is how it is used to compare pipelines. Rows "
    "<code>ablation-ceiling</code> are the pooled correlation a metric would reach if it ranked every "
    "panicle's variants perfectly with that panicle's own scores: how much of the pooled gap is the "
    "panicles' differing baselines rather than the metric.</p>"
)
"""The paragraph above the validation table: what the correlations are and how to read each kind of row."""


def section_validation(run: Run, w: Writer) -> Section:
    """The run's Spearman correlations of each score with the true error, and whether their sign is right.

    Parameters
    ----------
    run : Run, the scanned run folder; its ``validation.csv`` (``panicle validate``).
    w : Writer, copies ``validation.csv`` beside the page.

    Returns
    -------
    Section, the table of correlations with the expected sign and whether each agrees (a note where
    there is no validation.csv).
    """
    sec = Section("validation", "How far to trust the metric: rank correlation with the true error")
    if "validation" not in run.tables:
        sec.body.append(
            note(
                "No <code>validation.csv</code> in this run. Run <code>panicle validate RUN</code> "
                "(needs noise.csv or ablation.csv on a dataset with ground truth)."
            )
        )
        return sec
    df = run.tables["validation"].copy()
    need_columns(df, ("source", "metric", "against", "n", "spearman"), run.root / "validation.csv")
    w.copy(run.root / "validation.csv", "validation.csv", "Spearman correlations (copied from the run)")
    sign = df["metric"].map(_EXPECTED_SIGN)
    df["expected sign"] = sign.map({1: "+", -1: "−"}).fillna("")
    df["agrees"] = np.where(
        np.isfinite(df["spearman"]) & sign.notna(), np.where(np.sign(df["spearman"]) == sign, "yes", "no"), ""
    )
    sec.body.append(_VALIDATION_TEXT)
    panels = validation_panels(df)
    if panels:
        files = w.figure(figures.validation_heatmaps(panels), "validation", "validation heatmap")
        sec.body.append(
            figure_html(
                files,
                "Spearman correlation of each score with each error measure, one panel per source",
                "Each cell: the Spearman correlation of a score (row) with an error measure (column); green "
                "where its sign is the expected one (the score worsens as the error grows), red where it is "
                f"not, the deeper the stronger. Values: {file_link('validation.csv')}.",
            )
        )
    table = table_html(
        df[["source", "metric", "against", "n", "spearman", "expected sign", "agrees"]],
        {"n": "d", "spearman": "+.3f"},
        key=lambda r, c: (
            f"validation.{r['source']}.{r['metric']}.{r['against']}" if c == "spearman" else None
        ),
    )
    sec.body.append(f"<details><summary>The full table ({len(df)} rows)</summary>{table}</details>")
    return sec


VALIDATION_SOURCES = ("noise", "noise-within", "ablation", "ablation-within", "ablation-ceiling")
"""The heatmap's panels, in order (the sources of ``validation.csv``; others follow sorted)."""


def validation_panels(df: pd.DataFrame) -> list[dict]:
    """The panels of :func:`reports.figures.validation_heatmaps` from ``validation.csv``'s rows.

    One panel per source (:data:`VALIDATION_SOURCES` first), rows the scores in the table's order,
    columns the error measures (``scale`` first); ``agreement`` is the correlation times the score's
    expected sign (NaN for a score of unknown direction).
    """
    sources = [s for s in VALIDATION_SOURCES if s in set(df["source"])]
    sources += sorted(set(df["source"]) - set(VALIDATION_SOURCES))
    metrics = list(dict.fromkeys(df["metric"]))
    panels = []
    for src in sources:
        sel = df[df["source"] == src]
        seen = list(dict.fromkeys(sel["against"]))
        against = sorted(seen, key=lambda a: (a != "scale", seen.index(a)))
        values = np.full((len(metrics), len(against)), np.nan)
        for r in sel.itertuples(index=False):
            values[metrics.index(r.metric), against.index(r.against)] = float(r.spearman)
        sign = np.array([_EXPECTED_SIGN.get(m, np.nan) for m in metrics], dtype=float)[:, None]
        panels.append(
            {
                "title": src,
                "rows": [figures.METRIC_LABELS.get(m, m).split(" (")[0] for m in metrics],
                "cols": [figures.METRIC_LABELS.get(a, a).split(",")[0].replace("true ", "") for a in against],
                "values": values,
                "agreement": values * sign,
            }
        )
    return panels
