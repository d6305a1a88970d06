"""The verdict at the top of the page: the best pipeline variant by the true error, and which scores agree.

Reads ``ablation.csv``, ``ablation_summary.csv`` and ``validation.csv``
(:mod:`reports.agreement` computes; this module writes ``verdict.csv`` and the
HTML). A run without an ablation, or on a dataset without ground truth, gets
a verdict that says what it cannot tell.
"""

from __future__ import annotations

import math

import pandas as pd

from reports import figures
from reports.agreement import VERDICT_ERROR, BestVariant, best_variant, verdict_rows
from reports.html import Section, Writer, esc, file_link, fmt, note, num
from reports.run import Run, need_columns

_LABELS = {
    "score": "score",
    "best_variant": "its best variant",
    "same_best": "same best?",
    "same_ranking": "same ranking?",
    "within": "ρ within panicles [95 % CI]",
    "rank_rho": "ρ of variant means",
    "noise_within_rho": "ρ under pose noise",
    "trust": "trust it to rank pipelines?",
}
"""Header text of the verdict table's columns."""


def tag(text: str, key: str) -> str:
    """A word on the page tagged with ``data-key`` (for a test to find), its text escaped."""
    return f'<span data-key="{esc(key)}">{esc(text)}</span>'


def section_verdict(run: Run, w: Writer) -> Section:
    """The verdict: best variant by true pose error, the variants tied with it, and each score's agreement.

    Parameters
    ----------
    run : Run, the scanned run folder; its ``ablation.csv`` and ``ablation_summary.csv`` (and
        ``validation.csv`` for the correlations; recomputed from ``ablation.csv`` where it is absent).
    w : Writer, writes ``verdict.csv``.

    Returns
    -------
    Section, a few sentences and one table (a note where the run has no ablation tables).
    """
    sec = Section("verdict", "Verdict")
    if "ablation" not in run.tables or "ablation_summary" not in run.tables:
        sec.body.append(
            note(
                "No <code>ablation.csv</code> / <code>ablation_summary.csv</code> in this run: no verdict on "
                "the pipeline variants. Run <code>panicle ablate DATASET --out RUN</code>."
            )
        )
        return sec
    abl, summary = run.tables["ablation"], run.tables["ablation_summary"]
    need_columns(abl, ("panicle", "variant"), run.root / "ablation.csv")
    need_columns(summary, ("variant",), run.root / "ablation_summary.csv")
    has_error = f"{VERDICT_ERROR}_mean" in summary.columns and VERDICT_ERROR in abl.columns
    best = best_variant(abl, summary) if has_error else None
    rows = verdict_rows(abl, summary, run.tables.get("validation"), best)
    w.csv(rows, "verdict.csv", "the verdict: each score's best variant and agreement with the true error")
    n = abl["panicle"].nunique()
    sec.body.append(_best_text(best, summary, n) if best else _no_truth_text(n))
    if best is not None and len(rows):
        sec.body.append(_trust_text(rows))
    sec.body.append(_table(rows, best is not None))
    for r in rows.to_dict("records"):
        sec.body.append(_hidden_keys(r))
    sec.body.append(
        "<p><small>ρ: Spearman correlation with the true pose error, signed so that +1 means the score "
        "orders the variants exactly as the true error does. <i>Within panicles</i> is the mean of each "
        "panicle's own correlation over its variants (<code>validation.csv</code>, row "
        "<code>ablation-within</code>) with a Student-t 95 % CI over the panicles; <i>under pose noise</i> "
        "the same over the noise harness's scales (<code>noise-within</code>). Trust: <i>yes</i> when "
        "the CI lies above 0, <i>weak</i> when only the mean does, <i>no</i> otherwise (a correlation's CI "
        "is cut to [−1, 1]). Values: "
        f"{file_link('verdict.csv')}, from <code>ablation.csv</code>, <code>ablation_summary.csv</code> "
        "and <code>validation.csv</code>.</small></p>"
    )
    return sec


def _rho(v: float) -> str:
    """A correlation's display text (``+0.47``; ``n/a`` for NaN)."""
    return fmt(v, "+.2f")


def _table(rows: pd.DataFrame, has_truth: bool) -> str:
    """The verdict table: one row per score; without true errors only its best variant."""
    cols = list(_LABELS) if has_truth else ["score", "best_variant"]
    head = "".join(f"<th>{esc(_LABELS[c])}</th>" for c in cols)
    body = []
    for r in rows.to_dict("records"):
        cells = {
            "score": esc(figures.METRIC_LABELS.get(r["score"], r["score"])),
            "best_variant": f"<code>{esc(r['best_variant'])}</code>",
            "same_best": esc(r["same_best"]),
            "same_ranking": esc(r["same_ranking"]),
            "within": f"{_rho(r['within_rho'])} <small>[{_rho(r['within_ci_low'])}, "
            f"{_rho(r['within_ci_high'])}], n = {fmt(r['n_panicles'], 'd')}</small>",
            "rank_rho": _rho(r["rank_rho"]),
            "noise_within_rho": _rho(r["noise_within_rho"]),
            "trust": f"<b>{esc(r['trust'])}</b>",
        }
        body.append("<tr>" + "".join(f"<td>{cells[c]}</td>" for c in cols) + "</tr>")
    return f'<table class="verdict"><thead><tr>{head}</tr></thead><tbody>{"".join(body)}</tbody></table>'


def _hidden_keys(r: dict) -> str:
    """The row's values as tagged, hidden spans (``verdict.<score>.<column>``) for a test to read back."""
    parts = []
    for c, v in r.items():
        if c == "score":
            continue
        k = f"verdict.{r['score']}.{c}"
        parts.append(num(v, k) if not isinstance(v, str) else tag(v, k))
    return f"<div hidden>{''.join(parts)}</div>"


def _best_text(best: BestVariant, summary: pd.DataFrame, n: int) -> str:
    """The sentence on the best variant, the ones tied with it and the worst."""
    worst = best.order[-1]
    worst_mean = float(summary.set_index("variant").loc[worst, f"{VERDICT_ERROR}_mean"])
    tied = (
        "; not distinguishable from it (paired 95 % CI of the difference over panicles includes 0): "
        + ", ".join(f"<code>{esc(v)}</code>" for v in best.tied)
        if best.tied
        else "; every other variant is worse (paired 95 % CI over panicles above 0)"
    )
    lo, hi = num(best.ci_low, "verdict.best.ci_low", ".3g"), num(best.ci_high, "verdict.best.ci_high", ".3g")
    ci = f" [{lo}, {hi}]" if math.isfinite(best.ci_low) else ""
    return (
        f"<p><b>Best pipeline by the true pose error:</b> <code>{tag(best.variant, 'verdict.best')}</code>, "
        f"{num(best.mean, 'verdict.best.mean', '.3g')}{ci} mm median camera error (mean over {n} "
        f"panicle{'s' if n != 1 else ''}){tied}. Worst: <code>{tag(worst, 'verdict.worst')}</code>, "
        f"{num(worst_mean, 'verdict.worst.mean', '.3g')} mm. Order: "
        + " &lt; ".join(f"<code>{esc(v)}</code>" for v in best.order)
        + ".</p>"
    )


def _trust_text(rows: pd.DataFrame) -> str:
    """The sentence on which scores can be trusted to rank pipelines."""
    groups = {
        w: [figures.METRIC_LABELS.get(m, m).split(" (")[0] for m in rows[rows["trust"] == w]["score"]]
        for w in ("yes", "weak", "no")
    }
    parts = []
    if groups["yes"]:
        parts.append(
            "rank each panicle's variants like the true error, CI above 0: " + ", ".join(groups["yes"])
        )
    if groups["weak"]:
        parts.append("agree on average but not beyond the CI: " + ", ".join(groups["weak"]))
    if groups["no"]:
        parts.append("do not agree: " + ", ".join(groups["no"]))
    same = rows[rows["same_best"] == "yes"]["score"]
    pick = f" {len(same)} of {len(rows)} scores pick the same best variant." if len(rows) else ""
    return (
        f"<p><b>Can the scores be trusted here?</b> Of {len(rows)} scores, "
        + "; ".join(esc(p) for p in parts)
        + f".{pick}</p>"
    )


def _no_truth_text(n: int) -> str:
    """The sentence of a run without true errors."""
    return note(
        f"This run's dataset has no ground truth (no <code>{VERDICT_ERROR}</code> in "
        "<code>ablation.csv</code>): nothing says which variant is truly best. The table gives each "
        f"score's own best variant over {n} panicle{'s' if n != 1 else ''}; where the scores agree, "
        "that agreement is all the evidence there is."
    ).replace('<p class="note">', '<p class="note verdict-no-truth">', 1)
