"""`panicle compare` (`bench.experiments.paired`): paired per-seed comparison of two runs.

References: the exact one-sided signed-rank p-value by enumerating all sign flips (small n),
closed-form means, and synthetic per-seed tables with a known shift.
"""

from __future__ import annotations

import csv
import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from bench.cli import main
from bench.experiments.paired import PAIRED_SCORES, PairedConfig, compare_pairs, compare_seeds, read_seed_rows
from reconstruct.check import InputError

COLUMNS = ("image", "frame_id", "seed", "u", "v", "radius", "coverage", *PAIRED_SCORES, "psnr", "lovo_psnr")


def _write(path: Path, rows: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)


def _rows(rng, n: int, shift: float = 0.0, frames: int = 4) -> list[dict]:
    """n seeds; mse-like scores drawn, plus ``shift`` times their own size (worse when > 0)."""
    out = []
    for k in range(n):
        base = {s: float(rng.uniform(0.5, 1.5)) for s in PAIRED_SCORES}
        out.append(
            {
                "image": k % frames,
                "frame_id": f"{k % frames:03d}",
                "seed": k + 1,
                "u": 10 + k,
                "v": 20,
                "radius": 5,
                "coverage": 1,
                "psnr": 20,
                "lovo_psnr": 20,
                **base,
            }
        )
    return out


def _exact_signed_rank_p(d: np.ndarray) -> float:
    """P(W+ >= observed) under H0 by enumerating every sign pattern (no ties, no zeros)."""
    ranks = np.argsort(np.argsort(np.abs(d))) + 1
    w = ranks[d > 0].sum()
    total = [sum(r for r, s in zip(ranks, signs) if s) for signs in itertools.product((0, 1), repeat=len(d))]
    return float(np.mean(np.array(total) >= w))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_signed_rank_p_equals_exact_enumeration(seed):
    rng = np.random.default_rng(seed)
    base = rng.uniform(1, 2, 12)
    cand = base + rng.normal(0.05, 0.1, 12)
    r = compare_pairs("x", "lovo_mse", np.c_[base, cand], PairedConfig())
    assert r.p_value == pytest.approx(_exact_signed_rank_p(cand - base), rel=1e-9)
    assert r.mean_diff == pytest.approx(np.mean(cand - base))
    assert r.worse_share == pytest.approx(np.mean(cand > base))
    assert r.ci_low <= r.mean_diff <= r.ci_high


def test_higher_is_better_scores_count_a_drop_as_worse():
    base = np.linspace(0.5, 0.9, 40)
    r = compare_pairs("x", "lovo_ssim", np.c_[base, base - 0.1], PairedConfig())
    assert r.mean_diff == pytest.approx(0.1) and r.worse_share == 1.0 and r.failed
    assert r.relative == pytest.approx(0.1 / 0.7)


def test_each_score_has_its_own_margin():
    """A 7 % SSIM drop is within lovo_ssim's default margin (12 %) but beyond a 5 % one; the
    default margin of the other scores does not apply to lovo_ssim."""
    base = np.linspace(0.5, 0.9, 40)
    pairs = np.c_[base, base - 0.05]  # 0.05 / 0.7 = 7.1 % worse
    assert PairedConfig().margin_of("lovo_ssim") == 0.12 and PairedConfig().margin_of("lovo_mse") == 0.03
    assert not compare_pairs("x", "lovo_ssim", pairs, PairedConfig()).failed
    assert compare_pairs("x", "lovo_ssim", pairs, PairedConfig(margins=(("lovo_ssim", 0.05),))).failed
    assert not compare_pairs(
        "x", "lovo_ssim", pairs, PairedConfig(margin=0.0, margins=(("lovo_ssim", 0.1),))
    ).failed


def test_pooled_only_reports_units_but_does_not_fail_on_them():
    """One panicle 10 % worse among nine unchanged: per unit it fails; pooled (1 % worse) it does not."""
    rng = np.random.default_rng(6)
    units = []
    for k in range(10):
        base = {
            ("f", i, 0, 0): {s: float(v) for s in PAIRED_SCORES} for i, v in enumerate(rng.uniform(1, 2, 200))
        }
        cand = {key: {s: v * (1.1 if k == 0 else 1.0) for s, v in row.items()} for key, row in base.items()}
        units.append((f"p{k:03d}/ours", base, cand))
    res = compare_seeds(units, PairedConfig())
    assert [r.name for r in res if r.failed] == ["p000/ours"]
    res = compare_seeds(units, PairedConfig(per_unit=False))
    assert not any(r.failed for r in res)
    assert next(r for r in res if r.name == "p000/ours" and r.score == "lovo_mse").relative == pytest.approx(
        0.1
    )


def test_margin_options_set_every_score_or_one():
    from bench.cli.compare import with_margins

    cfg = with_margins(PairedConfig(), ["lovo_mse=0.01"])
    assert (
        cfg.margin_of("lovo_mse") == 0.01
        and cfg.margin_of("lovo_ssim") == 0.12
        and cfg.margin_of("mse") == 0.03
    )
    cfg = with_margins(PairedConfig(), ["0.05", "lovo_ssim=0.2"])
    assert cfg.margin_of("lovo_mse") == 0.05 and cfg.margin_of("lovo_ssim") == 0.2
    for bad in ["x", "lovo_msee=0.1", "-1", "nan", "lovo_mse=inf"]:
        with pytest.raises(InputError, match="--margin"):
            with_margins(PairedConfig(), [bad])


def test_margin_and_alpha_decide_failure():
    rng = np.random.default_rng(3)
    base = rng.uniform(1, 2, 500)
    tiny = np.c_[base, base * 1.005 + rng.normal(0, 1e-4, 500)]  # significant but 0.5 %: below the margin
    assert compare_pairs("x", "lovo_mse", tiny, PairedConfig()).p_value < 1e-6
    assert not compare_pairs("x", "lovo_mse", tiny, PairedConfig()).failed
    assert compare_pairs("x", "lovo_mse", tiny, PairedConfig(margin=0.001)).failed
    assert not compare_pairs("x", "mse", tiny, PairedConfig(margin=0.001)).failed  # not gated by default


def test_pairs_are_matched_by_seed_key_not_by_row_order(tmp_path):
    rng = np.random.default_rng(4)
    rows = _rows(rng, 50)
    _write(tmp_path / "a.csv", rows)
    _write(tmp_path / "b.csv", rows[::-1] + [dict(rows[0], seed=999)])  # reversed, one extra seed
    a, b = read_seed_rows(tmp_path / "a.csv"), read_seed_rows(tmp_path / "b.csv")
    res = compare_seeds([("p/v", a, b)])
    assert all(r.n == 50 and r.mean_diff == 0 and not r.failed for r in res)


def _runs(tmp_path, shift: float, panicles=("p000", "p001")):
    rng = np.random.default_rng(5)
    for pid in panicles:
        rows = _rows(rng, 200)
        _write(tmp_path / "base" / pid / "ours" / "score_seeds.csv", rows)
        worse = [dict(r, lovo_mse=r["lovo_mse"] * (1 + shift) + rng.normal(0, 0.01)) for r in rows]
        _write(tmp_path / "cand" / pid / "ours" / "score_seeds.csv", worse)
    return tmp_path / "base", tmp_path / "cand"


def test_cli_exit_codes_json_and_junit(tmp_path, capsys):
    base, cand = _runs(tmp_path, shift=0.10)
    out = tmp_path / "r.json"
    junit = tmp_path / "r.xml"
    assert main(["compare", str(base), str(cand), "--json", str(out), "--junit", str(junit)]) == 1
    res = json.loads(out.read_text())
    pooled = [r for r in res["results"] if r["name"] == "pooled" and r["score"] == "lovo_mse"][0]
    assert pooled["failed"] and pooled["relative"] == pytest.approx(0.10, abs=0.01)
    assert "<failure" in junit.read_text()
    same_base, same_cand = _runs(tmp_path / "same", shift=0.0)
    assert main(["compare", str(same_base), str(same_cand)]) == 0
    assert "no gated score is worse" in capsys.readouterr().out


@pytest.mark.parametrize(
    "make, expected",
    [
        (lambda t: (t / "nowhere", t / "nowhere"), "run folder not found"),
        (lambda t: (t / "e1", t / "e2"), "no panicle/variant scored in both"),
    ],
)
def test_cli_bad_input_is_one_line_exit_2(tmp_path, capsys, make, expected):
    (tmp_path / "e1").mkdir()
    (tmp_path / "e2").mkdir()
    a, b = make(tmp_path)
    capsys.readouterr()
    assert main(["compare", str(a), str(b)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and expected in err


def test_runs_with_other_seeds_share_nothing_and_say_so(tmp_path, capsys):
    rng = np.random.default_rng(6)
    _write(tmp_path / "a" / "p000" / "ours" / "score_seeds.csv", _rows(rng, 10))
    other = [dict(r, u=r["u"] + 1000) for r in _rows(rng, 10)]
    _write(tmp_path / "b" / "p000" / "ours" / "score_seeds.csv", other)
    capsys.readouterr()
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "b")]) == 2
    assert "share no sampled seed" in capsys.readouterr().err


def test_check_pairs_this_run_with_the_baselines_seeds():
    """`panicle check`'s paired rows: identical per-seed scores pass with zero change, a 10 % rise fails."""
    from bench.gate.check import compact_seed_rows, paired_rows

    rng = np.random.default_rng(7)
    rows = {u: _rows(rng, 160) for u in ("p000/ours", "p001/ours", "p000/arm-kinematics")}
    stored = {u: compact_seed_rows(r) for u, r in rows.items()}
    baseline = {"seeds": {"units": stored}}
    same = paired_rows({u: compact_seed_rows(r) for u, r in rows.items()}, baseline)
    assert {r["figure"] for r in same} == {
        "paired p000/ours", "paired p001/ours", "paired p000/arm-kinematics",
        "paired overall/ours", "paired overall/arm-kinematics",
    }  # fmt: skip
    assert not any(r["worse"] for r in same) and all(r["delta"] == 0 for r in same)
    worse = {u: [dict(x, lovo_mse=x["lovo_mse"] * 1.1) for x in r] for u, r in rows.items()}
    bad = [
        r for r in paired_rows({u: compact_seed_rows(r) for u, r in worse.items()}, baseline) if r["worse"]
    ]
    assert {r["metric"] for r in bad} == {"lovo_mse"} and "paired overall/ours" in {r["figure"] for r in bad}
    assert paired_rows(stored, {}) == []  # an older baseline without per-seed scores
