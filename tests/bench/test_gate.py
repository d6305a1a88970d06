"""The regression gate can fail: degraded pipelines exit 1 naming the figure; unchanged ones exit 0."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import pytest

from bench import gate
from bench.cli import main
from bench.gate import score_gate
from metrics.score_fields import LOWER_IS_BETTER, TABLE_FIELDS
from reconstruct.config import PipelineConfig


def _baseline(value=1.0, sigma=0.0, worse_if="higher"):
    tol = gate.K_SIGMA * sigma + gate.REL_FLOOR * value
    return {
        "format": 1,
        "check": {},
        "figures": {
            "overall/ours": {
                "trans_mm_median": {
                    "value": value,
                    "sigma_run": sigma,
                    "tolerance": tol,
                    "worse_if": worse_if,
                }
            }
        },
    }


@pytest.mark.parametrize("now, worse", [(1.05, False), (1.11, True), (0.5, False)])
def test_compare_lower_is_better(now, worse):
    rows = gate.compare({"overall/ours": {"trans_mm_median": now}}, _baseline())
    assert [r["worse"] for r in rows] == [worse]


def test_compare_higher_is_better_and_missing():
    b = _baseline(0.5, 0.01, worse_if="lower")
    assert gate.compare({"overall/ours": {"trans_mm_median": 0.40}}, b)[0]["worse"]  # 0.5 - 0.4 > 0.04 + 0.05
    assert not gate.compare({"overall/ours": {"trans_mm_median": 0.42}}, b)[0]["worse"]
    assert gate.compare({}, b)[0]["worse"]
    assert gate.compare({"overall/ours": {"trans_mm_median": float("nan")}}, b)[0]["worse"]


def test_overrides_reach_nested_fields():
    cfg = gate.apply_overrides(PipelineConfig(), [("register.enabled", "false"), ("fuse.voxel_m", "0.001")])
    assert cfg.register.enabled is False and cfg.fuse.voxel_m == 0.001
    with pytest.raises(ValueError, match="unknown config field"):
        gate.apply_overrides(PipelineConfig(), [("register.nope", "1")])


def test_junit_counts_failures():
    rows = gate.compare({"overall/ours": {"trans_mm_median": 2.0}}, _baseline())
    root = ET.fromstring(gate.junit_xml(rows, 1.0))
    assert root.get("failures") == "1" and len(root.findall("testcase/failure")) == 1


@pytest.fixture(scope="module")
def baseline(tmp_path_factory):
    work = tmp_path_factory.mktemp("gate")
    path = work / "base.json"
    assert (
        main(
            [
                "check",
                "--update",
                "--baseline",
                str(path),
                "--work",
                str(work),
                "--panicles",
                "1",
                "--run-seeds",
                "3",
            ]
        )
        == 0
    )
    return path, work


@pytest.mark.slow
@pytest.mark.parametrize("run_seed", [0, 11, 12, 13])
def test_unchanged_pipeline_passes(baseline, run_seed):
    """Other sampler seeds pass on the figures; seed 0, the baseline's own, also on the paired seeds."""
    path, work = baseline
    assert main(["check", "--baseline", str(path), "--work", str(work), "--run-seed", str(run_seed)]) == 0


@pytest.mark.slow
def test_degraded_pipeline_fails_naming_the_figure(baseline, tmp_path, capsys):
    path, work = baseline
    junit = tmp_path / "gate.xml"
    code = main(
        [
            "check",
            "--baseline",
            str(path),
            "--work",
            str(work),
            "--set",
            "register.enabled=false",
            "--junit",
            str(junit),
        ]
    )
    out = capsys.readouterr().out
    assert code == 1
    assert "trans_mm_median" in out and "WORSE" in out
    failed = [tc.get("name") for tc in ET.parse(junit).getroot() if tc.find("failure") is not None]
    assert "overall/ours trans_mm_median" in failed
    # without ground truth too: the same seeds, paired, are worse (arm poses, no registration)
    assert "paired overall/ours lovo_mse" in failed


@pytest.mark.slow
def test_thirty_percent_pose_error_is_caught(baseline, capsys):
    path, work = baseline
    base = json.loads(path.read_text())["figures"]["overall/ours"]["trans_mm_median"]
    assert base["tolerance"] < 0.3 * base["value"]
    assert main(["check", "--baseline", str(path), "--work", str(work), "--pose-noise", "1.5"]) == 1
    assert "trans_mm_median" in capsys.readouterr().out


def test_relative_score_is_gated(baseline):
    """The baseline tracks lovo_rel_ab_mse (worse when higher); a 30 % rise is flagged, its run-to-run
    spread is not."""
    path, _ = baseline
    figs = json.loads(path.read_text())["figures"]
    b = figs["overall/ours"]["lovo_rel_ab_mse"]
    assert b["worse_if"] == "higher" and 0.5 < b["value"] < 1.5 and b["tolerance"] < 0.3 * b["value"]
    now = {k: {m: f["value"] for m, f in ms.items()} for k, ms in figs.items()}
    assert not any(r["worse"] for r in gate.compare(now, json.loads(path.read_text())))
    now["overall/ours"]["lovo_rel_ab_mse"] *= 1.3
    worse = [
        (r["figure"], r["metric"]) for r in gate.compare(now, json.loads(path.read_text())) if r["worse"]
    ]
    assert worse == [("overall/ours", "lovo_rel_ab_mse")]


def test_missing_baseline_exit_2(tmp_path, capsys):
    assert main(["check", "--baseline", str(tmp_path / "none.json"), "--work", str(tmp_path)]) == 2
    assert "baseline not found" in capsys.readouterr().err


def test_score_gate(tmp_path, capsys):
    base, new = tmp_path / "b.json", tmp_path / "n.json"
    base.write_text(json.dumps({"ab_mse": 0.010, "ab_ssim": 0.20}))
    new.write_text(json.dumps({"ab_mse": 0.0104, "ab_ssim": 0.195}))
    assert score_gate.main([str(new), str(base), "--tolerance", "0.05"]) == 0
    new.write_text(json.dumps({"ab_mse": 0.0110, "ab_ssim": 0.20}))
    assert score_gate.main([str(new), str(base), "--tolerance", "0.05"]) == 1
    assert "ab_mse" in capsys.readouterr().out
    # the relative error is gated too where both files have it, and skipped where the baseline predates it
    base.write_text(json.dumps({"ab_mse": 0.010, "ab_ssim": 0.20, "lovo_rel_ab_mse": 1.00}))
    new.write_text(json.dumps({"ab_mse": 0.010, "ab_ssim": 0.20, "lovo_rel_ab_mse": 1.08}))
    assert score_gate.main([str(new), str(base), "--tolerance", "0.05"]) == 1
    assert "lovo_rel_ab_mse" in capsys.readouterr().out
    base.write_text(json.dumps({"ab_mse": 0.010, "ab_ssim": 0.20}))
    assert score_gate.main([str(new), str(base), "--tolerance", "0.05"]) == 0
    assert score_gate.main([str(tmp_path / "missing.json"), str(base)]) == 2


def test_gated_figures_take_their_directions_from_metrics():
    """Both gates list their figures in an order of their own (baseline files, printed lines) and take
    each score's direction from metrics.score_fields.LOWER_IS_BETTER."""
    assert gate.FIGURES == (
        "ab_mse",
        "lovo_ab_mse",
        "lovo_rel_ab_mse",
        "ab_ssim",
        "lovo_ab_ssim",
        "trans_mm_median",
        "rot_deg_median",
        "count_rel_error",
    )
    assert tuple(gate.LOWER_IS_BETTER) == gate.FIGURES
    assert all(gate.LOWER_IS_BETTER[m] is LOWER_IS_BETTER[m] for m in gate.SCORE_FIGURES)
    assert all(gate.LOWER_IS_BETTER[m] for m in gate.ERROR_FIGURES)
    assert set(gate.SCORE_FIGURES) <= set(TABLE_FIELDS)
    assert score_gate.FIGURES == (
        "ab_mse",
        "lovo_ab_mse",
        "ab_ssim",
        "lovo_ab_ssim",
        "rel_ab_mse",
        "lovo_rel_ab_mse",
    )
    assert set(score_gate.FIGURES) <= set(TABLE_FIELDS) & set(LOWER_IS_BETTER)


def test_both_gates_share_one_comparison():
    """compare_figures: worse beyond the tolerance in the bad direction, or not finite where asked; in
    baseline order."""
    args = (
        {"err": 1.2, "sim": 0.5, "nan": float("nan"), "inf": float("inf")},
        {"sim": 0.6, "err": 1.0, "nan": 1.0, "inf": 1.0},
        {"err": True, "sim": False, "nan": True, "inf": False},
        {"err": 0.25, "sim": 0.05, "nan": 10.0, "inf": 10.0},
    )
    rows = gate.compare_figures(*args, nonfinite_is_worse=True)
    assert [(r.name, r.worse) for r in rows] == [("sim", True), ("err", False), ("nan", True), ("inf", True)]
    assert rows[1].delta == pytest.approx(0.2)
    plain = gate.compare_figures(*args, nonfinite_is_worse=False)
    assert [r.worse for r in plain] == [True, False, False, False]
    with pytest.raises(KeyError):
        gate.compare_figures({}, {"err": 1.0}, {"err": True}, {"err": 0.1}, nonfinite_is_worse=True)


def test_check_counts_a_figure_that_is_no_longer_finite_as_worse():
    """panicle check: NaN or infinity is a broken run, worse whichever way the figure improves."""
    for worse_if in ("higher", "lower"):
        for now in (float("nan"), float("inf"), float("-inf")):
            rows = gate.compare({"overall/ours": {"trans_mm_median": now}}, _baseline(worse_if=worse_if))
            assert [r["worse"] for r in rows] == [True], (worse_if, now)


@pytest.mark.parametrize(
    "new, code",
    [
        ({"ab_mse": float("nan"), "ab_ssim": 0.20}, 0),  # NaN is never beyond a tolerance
        ({"ab_mse": 0.010, "ab_ssim": float("nan")}, 0),
        ({"ab_mse": 0.010, "ab_ssim": float("inf")}, 0),  # infinitely better, as the gate always read it
        ({"ab_mse": float("-inf"), "ab_ssim": 0.20}, 0),
        ({"ab_mse": float("inf"), "ab_ssim": 0.20}, 1),  # infinitely worse
        ({"ab_mse": 0.010, "ab_ssim": float("-inf")}, 1),
    ],
)
def test_score_gate_compares_nonfinite_values_plainly(tmp_path, new, code):
    """The score gate's exit code on NaN and infinity is that of its plain comparison ``bad > tol * |b|``."""
    base, now = tmp_path / "b.json", tmp_path / "n.json"
    base.write_text(json.dumps({"ab_mse": 0.010, "ab_ssim": 0.20}))
    now.write_text(json.dumps(new))  # json writes NaN / Infinity, which json.loads reads back
    assert score_gate.main([str(now), str(base), "--tolerance", "0.05"]) == code


def test_score_gate_prints_one_line_per_shared_figure(tmp_path, capsys):
    base, new = tmp_path / "b.json", tmp_path / "n.json"
    base.write_text(json.dumps({"ab_ssim": 0.20, "ab_mse": 0.010, "psnr": 12.0}))
    new.write_text(json.dumps({"ab_mse": 0.0104, "ab_ssim": 0.18, "lovo_ab_mse": 0.02}))
    assert score_gate.main([str(new), str(base), "--tolerance", "0.05"]) == 1
    assert capsys.readouterr().out.splitlines() == [
        "ab_mse         baseline 0.01  now 0.0104  ok",
        "ab_ssim        baseline 0.2  now 0.18  WORSE",
    ]
