"""The sweep section: its heatmap holds sweep_summary.csv's values, best first, the paper's pair framed."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from bench.cli import main
from reports.sections.scores import validation_panels
from reports.sections.sweep import sweep_matrix
from tests.reports.conftest import make_dataset, make_run, sweep_rows, write_sweep_summary
from tests.reports.test_report import read_page

STATS = {
    "ρ true error": "spearman_error",
    "ρ scale": "spearman_scale",
    "ρ scale, per panicle": "spearman_scale_per_panicle",
    "effect size": "effect_size",
}
"""The heatmap's column headings -> sweep_summary.csv's columns."""


def test_the_heatmap_holds_every_value_best_first_with_the_paper_framed(full_report):
    tmp, _, _, out = full_report
    summary = pd.read_csv(tmp / "run" / "sweep_summary.csv")
    rows, cols, values, colour, outline, order_by = sweep_matrix(summary)
    assert order_by == "spearman_error"
    assert len(rows) == summary.groupby(["lovo", "combination"]).ngroups and len(cols) == 4 * 2
    for i, label in enumerate(rows):
        lovo, comb = (1, label.removeprefix("held-out ")) if label.startswith("held-out ") else (0, label)
        for j, c in enumerate(cols):
            stat = STATS[c.split(", σ")[0]]
            sm = float(c.rsplit("σ ", 1)[1])
            want = summary[(summary.lovo == lovo) & (summary.combination == comb) & (summary.smooth == sm)][
                stat
            ]
            assert values[i, j] == want.iloc[0] or (math.isnan(values[i, j]) and want.isna().iloc[0])
    best = summary.loc[summary["spearman_error"].idxmax()]
    assert rows[0] == ("held-out " if best["lovo"] else "") + best["combination"]
    paper = {
        ("held-out " if r.lovo else "") + r.combination for r in summary[summary.paper == 1].itertuples()
    }
    assert {rows[i] for i in outline} == paper
    assert np.nanmax(np.abs(colour)) <= 1.0
    page = read_page(out / "index.html")
    assert float(page.values["sweep.best.spearman_error"]) == summary["spearman_error"].max()


def test_a_sweep_without_truth_is_ordered_by_the_scale_and_says_so(tmp_path):
    rng = np.random.default_rng(4)
    table = make_dataset(tmp_path / "ds", rng)
    make_run(
        tmp_path / "run", tmp_path / "ds", table.iloc[:2].reset_index(drop=True), rng, variants=("ours",)
    )
    write_sweep_summary(tmp_path / "run", sweep_rows(table["panicle_id"][:2], truth=False))
    summary = pd.read_csv(tmp_path / "run" / "sweep_summary.csv")
    assert summary["spearman_error"].isna().all()
    rows, cols, *_, order_by = sweep_matrix(summary)
    assert order_by == "spearman_scale" and not any("true error" in c for c in cols)
    out = tmp_path / "out"
    assert main(["report", str(tmp_path / "run"), "--out", str(out)]) == 0
    assert "no ground truth: the true-error columns are absent" in (out / "index.html").read_text()


def test_validation_panels_hold_the_table_signed_by_direction(full_report):
    tmp, _, _, _ = full_report
    val = pd.read_csv(tmp / "run" / "validation.csv")
    panels = validation_panels(val)
    assert [p["title"] for p in panels][:2] == ["noise", "noise-within"]
    assert sum(np.isfinite(p["values"]).sum() for p in panels) == np.isfinite(val["spearman"]).sum()
    metrics = list(dict.fromkeys(val["metric"]))
    for p in panels:
        sel = val[val.source == p["title"]]
        for r in sel.itertuples():
            i = metrics.index(r.metric)
            j = [a for a in dict.fromkeys(sel["against"]) if a == "scale"] + [
                a for a in dict.fromkeys(sel["against"]) if a != "scale"
            ]
            v = p["values"][i, j.index(r.against)]
            assert v == r.spearman or (math.isnan(v) and math.isnan(r.spearman))
            sign = 1 if r.metric.endswith("mse") else -1  # MSEs grow with the error, SSIM and PSNR fall
            assert p["agreement"][i, j.index(r.against)] == sign * v or math.isnan(v)
