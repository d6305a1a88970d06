"""Noise model statistics, scale-0 identity, and a SIGKILLed noise run that resumes to the same table."""

from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import fields

import numpy as np
import pytest
from scipy.stats import spearmanr

from bench import experiments
from bench.experiments import (
    ABLATION_COLUMNS,
    COUNT_ERROR_COLUMNS,
    NOISE_COLUMNS,
    SCORES,
    SUMMARY_METRICS,
    TRUE_ERRORS,
    VALIDATION_COLUMNS,
    VALIDATION_METRICS,
)
from metrics.panicle_score import PanicleScore, ScoreConfig
from metrics.score_fields import LOWER_IS_BETTER, TABLE_FIELDS
from reconstruct import camera as cam
from reconstruct.config import PipelineConfig
from reconstruct.frames import frame_clouds
from reconstruct.fuse import fuse
from reconstruct.io import load_panicle
from reports.sections.scores import SCORE_KEYS


def test_noise_model_statistics():
    """Sample sigma of injected translations / rotations within 10 % of scale * (0.4 mm, 0.0005 rad)."""
    for scale in (1.0, 4.0):
        T = experiments.noise_transforms(3000, scale, seed=1, panicle_index=0, trial=0)
        t = T[:, :3, 3]
        r = np.stack([cam.rotvec_from_rotation(R) for R in T[:, :3, :3]])
        assert t.std(axis=0) == pytest.approx(np.full(3, scale * 0.0004), rel=0.1)
        assert r.std(axis=0) == pytest.approx(np.full(3, scale * 0.0005), rel=0.1)
        assert np.abs(t.mean(axis=0)).max() < 0.1 * scale * 0.0004


def test_noise_scales_share_directions_and_scale_zero_is_identity():
    a = experiments.noise_transforms(5, 1.0, 3, 0, 0)
    b = experiments.noise_transforms(5, 2.0, 3, 0, 0)
    np.testing.assert_allclose(b[:, :3, 3], 2 * a[:, :3, 3])
    np.testing.assert_array_equal(
        experiments.noise_transforms(5, 0.0, 3, 0, 0), np.broadcast_to(np.eye(4), (5, 4, 4))
    )


@pytest.fixture(scope="module")
def frames_run(tiny_dataset, tmp_path_factory):
    """A run folder with the per-frame stereo clouds of p000 cached."""
    run = tmp_path_factory.mktemp("run")
    experiments.prepare_frames(str(tiny_dataset), str(run), "p000", PipelineConfig())
    return run


def test_scale_zero_reproduces_the_unperturbed_score(tiny_dataset, frames_run):
    base, score = PipelineConfig(), ScoreConfig()
    row = experiments.noise_unit(
        experiments.NoiseUnit(str(tiny_dataset), str(frames_run), "p000", 0, 0.0, 0, 0, base, score)
    )
    p = load_panicle(tiny_dataset / "p000")
    frames = frame_clouds(p, base, cache_dir=frames_run / "p000" / "_frames")
    true = p.load_gt_poses()
    cloud = fuse(frames, true, base.fuse)
    s = experiments.score_cloud(p, cloud.points, cloud.colors, cloud.frame, true, score)
    assert row["ab_mse"] == s.ab_mse and row["ab_ssim"] == s.ab_ssim
    assert row["trans_mm_median"] < 1e-6


def _cli(*args):
    return [sys.executable, "-m", "bench.cli", *args]


@pytest.mark.slow
def test_killed_noise_run_resumes_to_the_same_table(tiny_dataset, frames_run, tmp_path):
    args = ["--panicle", "p000", "--scales", "0,2,8", "--trials", "2", "--seed", "4"]
    ref, killed = tmp_path / "ref", tmp_path / "killed"
    for d in (ref, killed):
        shutil.copytree(frames_run / "p000" / "_frames", d / "p000" / "_frames")
    env = {**os.environ, "PYOPENGL_PLATFORM": "osmesa"}
    subprocess.run(
        _cli("noise", str(tiny_dataset), "--out", str(ref), *args), check=True, env=env, capture_output=True
    )
    proc = subprocess.Popen(
        _cli("noise", str(tiny_dataset), "--out", str(killed), *args),
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    deadline = time.time() + 300

    def finished():  # units with a completion record
        return [p for p in (killed / "noise").rglob("*.record.json") if not p.name.startswith(".")]

    while time.time() < deadline and len(finished()) < 2:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert 2 <= len(finished()) < 6, "the kill should land mid-way"
    assert not (killed / "noise.csv").exists()
    subprocess.run(
        _cli("noise", str(tiny_dataset), "--out", str(killed), *args),
        check=True,
        env=env,
        capture_output=True,
    )
    assert (killed / "noise.csv").read_bytes() == (ref / "noise.csv").read_bytes()


def test_units_run_on_a_dask_cluster():
    """--scheduler ADDRESS: dask.distributed's Client executor runs the units, results in unit order."""
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
    ) as cluster:
        out = experiments.run_units([4.0, 9.0, 16.0, 25.0], math.sqrt, scheduler=cluster.scheduler_address)
    assert out == [2.0, 3.0, 4.0, 5.0]


def test_process_pool_matches_inline():
    units = [float(i) for i in range(6)]
    assert experiments.run_units(units, math.sqrt, jobs=2) == experiments.run_units(units, math.sqrt, jobs=1)


def test_validation_pooled_and_within_panicle_match_scipy():
    rng = np.random.default_rng(3)
    rows = []
    for k in range(6):
        base = rng.uniform(0.005, 0.02)  # each panicle's own baseline score
        for v in range(5):
            err = 0.2 + 0.3 * v + rng.normal(0, 0.05)
            rows.append(
                {
                    "panicle": f"p{k}",
                    "variant": str(v),
                    "trans_mm_median": err,
                    "rot_deg_median": err,
                    "chamfer_mm": err,
                    "ab_mse": base + 0.001 * err + rng.normal(0, 0.0005),
                    "ab_ssim": -err,
                    "lovo_ab_mse": base,
                    "lovo_ab_ssim": -base,
                    "psnr": -err,
                }
            )
    out = {(r["source"], r["metric"], r["against"]): r for r in experiments.validation(None, rows)}
    x = [r["trans_mm_median"] for r in rows]
    y = [r["ab_mse"] for r in rows]
    got = out[("ablation", "ab_mse", "trans_mm_median")]
    assert got["n"] == 30 and got["spearman"] == pytest.approx(spearmanr(x, y)[0], abs=1e-12)
    per = [
        spearmanr(
            [r["trans_mm_median"] for r in rows if r["panicle"] == p],
            [r["ab_mse"] for r in rows if r["panicle"] == p],
        )[0]
        for p in sorted({r["panicle"] for r in rows})
    ]
    within = out[("ablation-within", "ab_mse", "trans_mm_median")]
    assert within["n"] == 6 and within["spearman"] == pytest.approx(np.mean(per), abs=1e-12)
    assert out[("ablation-within", "ab_ssim", "trans_mm_median")]["spearman"] == pytest.approx(-1.0)
    # a score constant within each panicle has no within-panicle correlation (left out), only a pooled one
    assert ("ablation-within", "lovo_ab_mse", "trans_mm_median") not in out
    assert ("ablation", "lovo_ab_mse", "trans_mm_median") in out
    # Ceiling: a score already in error order within each panicle reaches exactly its pooled correlation;
    # a score constant within each panicle keeps exactly its pooled correlation.
    assert out[("ablation-ceiling", "ab_ssim", "trans_mm_median")]["spearman"] == pytest.approx(-1.0)
    ceil = out[("ablation-ceiling", "lovo_ab_mse", "trans_mm_median")]["spearman"]
    assert ceil == pytest.approx(spearmanr(x, [r["lovo_ab_mse"] for r in rows])[0], abs=1e-12)
    # ab_mse: its values re-ordered by error within each panicle, by hand
    ideal_x, ideal_y = [], []
    for p in sorted({r["panicle"] for r in rows}):
        rs = [r for r in rows if r["panicle"] == p]
        ideal_x += sorted(r["trans_mm_median"] for r in rs)
        ideal_y += sorted(r["ab_mse"] for r in rs)
    want = spearmanr(ideal_x, ideal_y)[0]
    got = out[("ablation-ceiling", "ab_mse", "trans_mm_median")]
    assert got["n"] == 30 and got["spearman"] == pytest.approx(want, abs=1e-12)
    assert got["spearman"] >= out[("ablation", "ab_mse", "trans_mm_median")]["spearman"] - 1e-12


def test_stereo_units_cover_every_frame_once(tiny_dataset, tmp_path):
    base = PipelineConfig()
    one = experiments.stereo_units(tiny_dataset, tmp_path, ["p000"], base, jobs=2)
    assert len(one) == 4 and all(u[2] == "p000" for u in one)
    idx = [i for u in one for i in u[4]]
    assert idx == list(range(16))  # contiguous chunks, in order, no frame twice
    many = experiments.stereo_units(tiny_dataset, tmp_path, ["p000", "p001", "p002"], base, jobs=1)
    assert [u[4] for u in many] == [None, None, None]  # enough panicles: one unit each


def test_chunked_stereo_writes_the_same_frames(tiny_dataset, frames_run, tmp_path):
    base = PipelineConfig()
    for u in experiments.stereo_units(tiny_dataset, tmp_path, ["p000"], base, jobs=2):
        experiments.prepare_frames(*u)
    whole = sorted((frames_run / "p000" / "_frames").rglob("*.npz"))
    parts = sorted((tmp_path / "p000" / "_frames").rglob("*.npz"))
    assert [p.relative_to(frames_run / "p000") for p in whole] == [
        p.relative_to(tmp_path / "p000") for p in parts
    ]
    for a, b in zip(whole, parts):
        with np.load(a) as x, np.load(b) as y:
            for k in x.files:
                np.testing.assert_array_equal(x[k], y[k])
    assert (tmp_path / "p000" / "count2d.json").read_bytes() == (
        frames_run / "p000" / "count2d.json"
    ).read_bytes()


def test_score_tables_share_one_field_list():
    """The harness's rows and the report's tables carry the same PanicleScore fields (one list, in
    metrics.score_fields)."""
    assert set(TABLE_FIELDS) <= {f.name for f in fields(PanicleScore)} and len(set(TABLE_FIELDS)) == len(
        TABLE_FIELDS
    )
    # The harness has no list of its own: its columns hold TABLE_FIELDS itself, in its order.
    n = len(TABLE_FIELDS)
    assert NOISE_COLUMNS[3 : 3 + n] == TABLE_FIELDS and ABLATION_COLUMNS[2 : 2 + n] == TABLE_FIELDS
    assert SCORE_KEYS is TABLE_FIELDS
    assert all(k in NOISE_COLUMNS and k in ABLATION_COLUMNS for k in TABLE_FIELDS)


def test_score_lists_derive_from_the_metrics_lists():
    """Lists with an order of their own (validation's rows) hold exactly metrics.score_fields' scores."""
    assert SCORES == tuple(f for f in TABLE_FIELDS if f in LOWER_IS_BETTER)
    assert sorted(VALIDATION_METRICS) == sorted(SCORES)
    assert SUMMARY_METRICS[: len(SCORES)] == SCORES
    assert SUMMARY_METRICS[len(SCORES) : len(SCORES) + len(TRUE_ERRORS)] == TRUE_ERRORS


def test_table_columns_are_frozen():
    """The column and row orders of noise.csv, ablation.csv, ablation_summary.csv and validation.csv,
    written out (frozen: a change here changes the bytes of every run's tables)."""
    scores = (
        "ab_mse",
        "ab_ssim",
        "psnr",
        "n_seeds",
        "lovo_ab_mse",
        "lovo_ab_ssim",
        "rel_ab_mse",
        "lovo_rel_ab_mse",
    )
    errors = ("trans_mm_median", "trans_mm_p90", "rot_deg_median", "rot_deg_p90", "chamfer_mm")
    assert NOISE_COLUMNS == ("panicle", "scale", "trial") + scores + errors
    assert ABLATION_COLUMNS + COUNT_ERROR_COLUMNS == (
        ("panicle", "variant")
        + scores
        + ("count", "clusters", "gt_seed_count")
        + errors
        + ("count_error", "count_total", "count_total_error")
    )
    assert SUMMARY_METRICS == (
        "ab_mse",
        "ab_ssim",
        "psnr",
        "lovo_ab_mse",
        "lovo_ab_ssim",
        "rel_ab_mse",
        "lovo_rel_ab_mse",
        "trans_mm_median",
        "rot_deg_median",
        "chamfer_mm",
        "count_error",
        "count_total_error",
    )
    assert VALIDATION_METRICS == (
        "ab_mse",
        "ab_ssim",
        "lovo_ab_mse",
        "lovo_ab_ssim",
        "psnr",
        "rel_ab_mse",
        "lovo_rel_ab_mse",
    )
    assert VALIDATION_COLUMNS == ("source", "metric", "against", "n", "spearman")


def test_perturb_poses_right_multiplies_the_noise_transforms():
    """perturb_poses applies the noise model as the noise runs, the gate and metric_bias did inline."""
    poses = np.stack(
        [cam.look_at([0.4 * np.cos(a), 0.4 * np.sin(a), 0.0], [0.0, 0.0, 0.0]) for a in range(5)]
    )
    want = np.einsum("nij,njk->nik", poses, experiments.noise_transforms(5, 2.0, 7, 1, 0))
    np.testing.assert_array_equal(experiments.perturb_poses(poses, 2.0, 7, 1, 0), want)
    np.testing.assert_array_equal(experiments.perturb_poses(poses, 0.0, 7, 1, 0), poses)


def test_fuse_and_score_skips_what_is_not_asked_for(tiny_dataset, frames_run):
    base = PipelineConfig()
    p = load_panicle(tiny_dataset / "p000")
    frames = frame_clouds(p, base, cache_dir=frames_run / "p000" / "_frames")
    poses = p.load_gt_poses()
    r = experiments.fuse_and_score(p, frames, poses, base.fuse)
    assert r.score is None and r.gt_errors is None
    np.testing.assert_array_equal(r.cloud.points, fuse(frames, poses, base.fuse).points)
    r = experiments.fuse_and_score(p, frames, poses, base.fuse, gt_seed=0)
    assert r.score is None and r.gt_errors["trans_mm_median"] < 1e-6
