"""The report's verdict agrees with ablation_summary.csv and validation.csv, recomputed here with scipy."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from bench.cli import main
from tests.reports.conftest import make_dataset, make_run
from tests.reports.test_report import read_page

SCORES = ("ab_mse", "ab_ssim", "psnr", "lovo_rel_ab_mse")
"""The scores the fixture's ablation has values for."""
LOWER = {"ab_mse": True, "ab_ssim": False, "psnr": False, "lovo_rel_ab_mse": True}


def _t_interval(x: np.ndarray) -> tuple[float, float]:
    """scipy's Student-t 95 % interval of the mean (the mean itself where every value is the same)."""
    if np.ptp(x) == 0:
        return float(x[0]), float(x[0])
    return stats.t.interval(0.95, len(x) - 1, loc=x.mean(), scale=stats.sem(x))


def _text(page, key: str) -> str:
    assert key in page.texts, f"{key} not on the page"
    return page.texts[key]


def _value(page, key: str) -> float:
    v = page.values[key]
    return float(v) if v else math.nan


def test_the_verdict_names_the_summary_best_and_each_scores_agreement(full_report):
    tmp, _, _, out = full_report
    run = tmp / "run"
    summary = pd.read_csv(run / "ablation_summary.csv")
    abl = pd.read_csv(run / "ablation.csv")
    val = pd.read_csv(run / "validation.csv")
    page = read_page(out / "index.html")
    by_error = summary.sort_values("trans_mm_median_mean")["variant"].tolist()
    assert _text(page, "verdict.best") == by_error[0] and _text(page, "verdict.worst") == by_error[-1]
    assert _value(page, "verdict.best.mean") == pytest.approx(summary["trans_mm_median_mean"].min())
    for m in SCORES:
        means = summary.set_index("variant")[f"{m}_mean"]
        order = (means.sort_values() if LOWER[m] else means.sort_values(ascending=False)).index.tolist()
        assert _text(page, f"verdict.{m}.best_variant") == order[0]
        assert _text(page, f"verdict.{m}.same_best") == ("yes" if order[0] == by_error[0] else "no")
        assert _text(page, f"verdict.{m}.same_ranking") == ("yes" if order == by_error else "no")
        sign = 1.0 if LOWER[m] else -1.0
        recorded = val[
            (val.source == "ablation-within") & (val.metric == m) & (val.against == "trans_mm_median")
        ]
        assert _value(page, f"verdict.{m}.within_rho") == pytest.approx(sign * recorded["spearman"].iloc[0])
        # the CI: Student t over the panicles' own correlations, as scipy computes them
        rhos = np.array(
            [sign * stats.spearmanr(g["trans_mm_median"], g[m]).statistic for _, g in abl.groupby("panicle")]
        )
        assert rhos.mean() == pytest.approx(_value(page, f"verdict.{m}.within_rho"))
        lo, hi = _t_interval(rhos)
        assert _value(page, f"verdict.{m}.within_ci_low") == pytest.approx(max(lo, -1.0))
        assert _value(page, f"verdict.{m}.within_ci_high") == pytest.approx(min(hi, 1.0))
        word = "no" if rhos.mean() <= 0 else ("yes" if lo > 0 else "weak")
        assert _text(page, f"verdict.{m}.trust") == word
        rank = stats.spearmanr(summary["trans_mm_median_mean"], sign * summary[f"{m}_mean"]).statistic
        assert _value(page, f"verdict.{m}.rank_rho") == pytest.approx(rank)
    verdict = pd.read_csv(out / "verdict.csv")
    assert list(verdict["score"]) == [m for m in ("ab_mse", "ab_ssim", "psnr", "lovo_rel_ab_mse")]
    # the verdict is the first section, before the run's details
    text = (out / "index.html").read_text()
    assert text.index('<section id="verdict">') < text.index("<dl class=")


def test_tied_variants_are_those_whose_paired_difference_ci_holds_zero(full_report):
    tmp, _, _, out = full_report
    abl = pd.read_csv(tmp / "run" / "ablation.csv")
    wide = abl.pivot_table(index="panicle", columns="variant", values="trans_mm_median")
    best = wide.mean().idxmin()
    text = (out / "index.html").read_text()
    for v in wide.columns.drop(best):
        d = (wide[v] - wide[best]).to_numpy()
        lo, _ = _t_interval(d)
        sentence = text[text.index("Best pipeline") : text.index("Worst:")]
        assert (f"<code>{v}</code>" in sentence) == (lo <= 0), v


def test_a_run_without_truth_gets_a_verdict_of_scores_only(tmp_path):
    rng = np.random.default_rng(3)
    table = make_dataset(tmp_path / "ds", rng)
    make_run(tmp_path / "run", tmp_path / "ds", table, rng, noise=False)
    for name in ("ablation.csv", "ablation_summary.csv"):
        df = pd.read_csv(tmp_path / "run" / name)
        df = df[[c for c in df.columns if not c.startswith(("trans_", "rot_", "chamfer"))]]
        df.to_csv(tmp_path / "run" / name, index=False)
    out = tmp_path / "out"
    assert main(["report", str(tmp_path / "run"), "--out", str(out)]) == 0
    text = (out / "index.html").read_text()
    assert 'class="note verdict-no-truth"' in text and "Best pipeline" not in text
    verdict = pd.read_csv(out / "verdict.csv", keep_default_na=False, na_values=[""])
    summary = pd.read_csv(tmp_path / "run" / "ablation_summary.csv").set_index("variant")
    assert verdict.set_index("score").loc["ab_mse", "best_variant"] == summary["ab_mse_mean"].idxmin()
    assert verdict["within_rho"].isna().all() and (verdict["trust"] == "n/a").all()


def test_a_run_without_ablation_says_so_at_the_top(partial_run, tmp_path):
    out = tmp_path / "out"
    assert main(["report", str(partial_run), "--out", str(out)]) == 0
    text = (out / "index.html").read_text()
    assert "No <code>ablation.csv</code> / <code>ablation_summary.csv</code> in this run" in text
    assert "Not in this run: Verdict;" in text
    assert not (out / "verdict.csv").exists()
