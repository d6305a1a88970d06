"""A hand-made but consistent dataset and run folder for the report's tests (no pipeline).

The run's tables are written with the experiments' own writers
(``bench.experiments.ablation_tables``, ``table_csv``, ``validation``) from
synthetic numbers, so that a test can recompute every number on the page from
exactly the inputs the report reads. All numbers come from one
``numpy.random.Generator`` in a fixed order: changing the order of the draws
changes every value after it (the tests stay valid, the frozen folders of a
before/after byte check do not).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from bench import experiments
from bench.cli import main
from reconstruct.io import write_ply, write_seed_sites_ply

VARIANTS = ("ours", "no-shift", "no-final-opt", "full-cloud-icp", "arm-kinematics")
N_PANICLES = 6
W, H = 64, 48
K = [[100.0, 0.0, 32.0], [0.0, 100.0, 24.0], [0.0, 0.0, 1.0]]


def _ring_poses(n: int = 4, radius: float = 0.2) -> list[np.ndarray]:
    """Cameras on a horizontal ring looking at the origin (world z up, OpenCV camera axes)."""
    out = []
    for k in range(n):
        a = 2 * np.pi * k / n
        c = radius * np.array([np.cos(a), np.sin(a), 0.0])
        z = -c / np.linalg.norm(c)
        y = np.array([0.0, 0.0, -1.0])
        x = np.cross(y, z)
        T = np.eye(4)
        T[:3, :3] = np.stack([x, y, z], axis=1)
        T[:3, 3] = c
        out.append(T)
    return out


def _write_json(path: Path, obj) -> None:
    """Write ``obj`` as JSON, creating the folder."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj))


def _poses_json(poses: list[np.ndarray]) -> dict:
    """poses.json of frames 000, 001, ... with the given (4, 4) T_world_cam."""
    return {"frames": [{"id": f"{k:03d}", "T_world_cam": T.tolist()} for k, T in enumerate(poses)]}


def make_dataset(root: Path, rng) -> pd.DataFrame:
    """A dataset of N_PANICLES panicles: panicles.csv, synth.json, calib, poses, four random photos each."""
    ids = [f"q{i:02d}" for i in range(N_PANICLES)]
    gt = 1000 + 300 * np.arange(N_PANICLES) + rng.integers(-40, 40, N_PANICLES)
    table = pd.DataFrame(
        {
            "panicle_id": ids,
            "variety": ["a", "b"] * (N_PANICLES // 2),
            "gt_seed_count": gt,
            "gt_seed_weight_g": np.round(gt * 0.025 + rng.normal(0, 1.0, N_PANICLES), 3),
        }
    )
    root.mkdir(parents=True)
    table.to_csv(root / "panicles.csv", index=False)
    tier = {"name": "tiny", "n_views": 4, "width": W, "height": H}
    _write_json(
        root / "synth.json",
        {"format_version": 1, "config": {"tier": tier, "n_panicles": N_PANICLES, "seed": 7}},
    )
    poses = _ring_poses()
    for pid in ids:
        _write_json(
            root / pid / "calib.json",
            {"width": W, "height": H, "K_left": K, "K_right": K, "T_left_right": np.eye(4).tolist()},
        )
        _write_json(root / pid / "poses.json", _poses_json(poses))
        _write_json(root / pid / "gt" / "poses_true.json", _poses_json(poses))
        (root / pid / "left").mkdir()
        for k in range(4):
            img = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
            Image.fromarray(img).save(root / pid / "left" / f"{k:03d}.png")
    return table


# ------------------------------------------------------------------ one variant folder


def variant_poses(poses: list[np.ndarray], j: int) -> list[np.ndarray]:
    """The poses variant number ``j`` "estimated": camera k moved by j x (sin k, cos k, 0.5) mm (no draw)."""
    out = []
    for k, T in enumerate(poses):
        T = T.copy()
        T[:3, 3] += j * 1e-3 * np.array([np.sin(k), np.cos(k), 0.5])
        out.append(T)
    return out


def _write_cloud(f: Path, rng, poses: list[np.ndarray]) -> None:
    """cloud.ply (400 random points, 100 per frame), seed_sites.ply (its first 25) and poses.json."""
    pts = rng.normal(0, 0.01, (400, 3)) * [1, 1, 2.5]
    write_ply(
        f / "cloud.ply",
        pts,
        rng.integers(60, 255, (400, 3), dtype=np.uint8),
        np.repeat(np.arange(4), 100),
    )
    write_seed_sites_ply(f / "seed_sites.ply", pts[:25])
    _write_json(f / "poses.json", _poses_json(poses))


def _write_count(f: Path, rng, gt: int, j: int, pid: str, v: str) -> dict:
    """count.json of variant number ``j`` (worse with j); returns the start of its ablation row."""
    count = int(round(0.8 * gt + rng.normal(0, 30) - 40 * j))
    total = round(float(gt + rng.normal(0, 20) - 30 * j), 1)
    _write_json(f / "count.json", {"count": count, "clusters": count - 3, "total_estimate": total})
    return {"panicle": pid, "variant": v, "count": count, "clusters": count - 3, "count_total": total}


def _score_seeds(rng) -> pd.DataFrame:
    """score_seeds.csv: two seeds in each of four frames with random centres and scores."""
    return pd.DataFrame(
        {
            "image": np.repeat(np.arange(4), 2),
            "frame_id": [f"{k:03d}" for k in np.repeat(np.arange(4), 2)],
            "seed": np.arange(1, 9),
            "u": rng.uniform(26, 38, 8),
            "v": rng.uniform(20, 28, 8),
            "radius": 3.5,
            "coverage": 0.9,
            "mse": rng.uniform(0.01, 0.1, 8),
            "ssim": rng.uniform(-0.2, 0.6, 8),
            "psnr": 12.0,
            "lovo_mse": np.nan,
            "lovo_ssim": np.nan,
            "lovo_psnr": np.nan,
        }
    )


def _write_scores(f: Path, rng, j: int) -> dict:
    """score.json, score_seeds.csv, pose_error.json of variant ``j``; returns its ablation columns."""
    s = {
        "ab_mse": float(0.03 + 0.004 * j + rng.normal(0, 0.002)),
        "ab_ssim": float(0.3 - 0.03 * j + rng.normal(0, 0.01)),
        "psnr": float(14 - j + rng.normal(0, 0.3)),
        "n_seeds": 8,
        "n_images": 4,
        "renderer": "numpy",
        "point_size": 2,
        "lovo_ab_mse": None,
        "lovo_ab_ssim": None,
        "seed": 0,
        "config": {"sampler": {"k": 2, "seed": 0}},
    }
    # derived, not drawn: the random stream of every later value does not depend on it
    s["lovo_rel_ab_mse"] = 1.0 + 0.05 * j + 10 * (s["ab_mse"] - 0.03)
    _write_json(f / "score.json", s)
    _score_seeds(rng).to_csv(f / "score_seeds.csv", index=False)
    row = {k: s[k] for k in ("ab_mse", "ab_ssim", "psnr", "n_seeds", "lovo_rel_ab_mse")}
    e = {
        "trans_mm_median": float(0.5 + j + rng.uniform(0, 0.3)),
        "trans_mm_p90": 2.0,
        "rot_deg_median": 0.1 * (j + 1),
        "rot_deg_p90": 0.5,
        "chamfer_mm": float(0.2 + 0.1 * j),
    }
    _write_json(f / "pose_error.json", e)
    row.update(e)
    return row


def _write_provenance(f: Path, j: int, pid: str, v: str, ds: Path) -> None:
    """timing.json and run.json of variant number ``j``."""
    _write_json(f / "timing.json", {"register": 1.5 + j, "fuse": 0.2, "count": 0.3})
    _write_json(
        f / "run.json",
        {
            "panicle": pid,
            "dataset": str(ds),
            "variant": v,
            "version": "0.1.0",
            "git_commit": "abc123",
            "date": "2026-01-01T00:00:00+00:00",
            "seed": None,
            "config": {"variant": v, "register": {"use_shift_search": v != "no-shift"}},
            "versions": {"python": "3.11", "numpy": np.__version__},
        },
    )


def _count2d_json(rng, gt: int, i: int) -> dict:
    """count2d.json of panicle number ``i`` (number 2 is cut by the frame in its last view)."""
    counts = [int(round(0.5 * gt + rng.normal(0, 60))) for _ in range(4)]
    return {
        "views_90": ["000", "001", "002", "003"],
        "azimuth_deg": [0.0, 90.0, 180.0, -90.0],
        "counts_90": counts,
        "fully_visible_90": [True, True, True, i != 2],
        "all_fully_visible": i != 2,
        "per_image": {f"{k:03d}": c for k, c in enumerate(counts)},
    }


# ------------------------------------------------------------------ the run's tables


def _noise_rows(rng, pids) -> list[dict]:
    """noise.csv rows: two trials at scales 0, 2, 8 per panicle, scores and errors growing with the scale."""
    nrows = []
    for pid in pids:
        for s in (0.0, 2.0, 8.0):
            for t in range(2):
                nrows.append(
                    {
                        "panicle": pid,
                        "scale": s,
                        "trial": t,
                        "ab_mse": 0.03 + 0.002 * s + rng.normal(0, 0.002),
                        "ab_ssim": 0.3 - 0.01 * s + rng.normal(0, 0.01),
                        "psnr": 14 - 0.2 * s,
                        "n_seeds": 8,
                        "trans_mm_median": 0.4 * s * (1 + rng.uniform(0, 0.1)),
                        "rot_deg_median": 0.03 * s,
                        "chamfer_mm": 0.1 + 0.05 * s,
                    }
                )
                nrows[-1]["lovo_rel_ab_mse"] = 1.0 + 0.02 * s + 10 * (nrows[-1]["ab_mse"] - 0.03)
    return nrows


def _write_noise_tables(run: Path, nrows: list[dict], scores: bool) -> None:
    """noise.csv and validation.csv (from noise.csv and, where written, ablation.csv)."""
    (run / "noise.csv").write_text(experiments.table_csv(nrows, experiments.NOISE_COLUMNS))
    abl_rows = experiments.read_csv_rows(run / "ablation.csv") if scores else None
    val = experiments.validation(experiments.read_csv_rows(run / "noise.csv"), abl_rows)
    (run / "validation.csv").write_text(
        experiments.table_csv(val, ("source", "metric", "against", "n", "spearman"))
    )


def sweep_rows(pids, seed: int = 11, truth: bool = True) -> list[dict]:
    """sweep.csv rows of two smoothings x plain/held-out x every combination: each measure's value grows
    with the scale by a slope of its own (the paper's pair among the steepest), with noise; drawn from a
    generator of their own (``seed``), so the main stream is unchanged."""
    from bench.experiments.sweep import measure_name
    from metrics.sweep import COMBINATIONS, LOWER_IS_BETTER, PAPER

    g = np.random.default_rng(seed)
    rows = []
    for pid in pids:
        for scale in (0.0, 2.0, 8.0):
            for trial in range(2):
                err = 0.4 * scale * (1 + g.uniform(0, 0.2))
                for smooth in (0.0, 1.0):
                    for lovo in (0, 1):
                        for c, comb in enumerate(COMBINATIONS):
                            slope = (2.0 if comb in PAPER else 0.1 * (c % 7)) * (1 + lovo)
                            v = slope * err + g.normal(0, 1.0)
                            rows.append(
                                {
                                    "panicle": pid, "scale": scale, "trial": trial,
                                    "measure": measure_name(smooth, bool(lovo), comb), "smooth": smooth,
                                    "lovo": lovo, "combination": comb,
                                    "value": v if LOWER_IS_BETTER[comb] else -v,
                                    "trans_mm_median": err if truth else None, "rot_deg_median": None,
                                }
                            )  # fmt: skip
    return rows


def write_sweep_summary(run: Path, rows: list[dict]) -> None:
    """sweep_summary.csv of ``rows`` with the harness's own summary and writer."""
    from bench.experiments.sweep import SUMMARY_COLUMNS, summary_rows

    (run / "sweep_summary.csv").write_text(experiments.table_csv(summary_rows(rows), SUMMARY_COLUMNS))


def make_run(
    run: Path, ds: Path, table: pd.DataFrame, rng, *, variants=VARIANTS, noise=True, count2d=True, scores=True
) -> dict:
    """Write RUN/<pid>/<variant>/ files, count2d.json and (optionally) ablation, noise, validation tables.

    Returns ``rows`` (the ablation rows), ``count2d`` (panicle -> count2d.json) and,
    with ``noise``, ``noise`` (the noise.csv rows).
    """
    poses = _ring_poses()
    rows, c2d = [], {}
    for i, pid in enumerate(table["panicle_id"]):
        gt = int(table.loc[i, "gt_seed_count"])
        for j, v in enumerate(variants):
            f = run / pid / v
            f.mkdir(parents=True)
            _write_cloud(f, rng, variant_poses(poses, j))
            row = _write_count(f, rng, gt, j, pid, v)
            if scores:
                row.update(_write_scores(f, rng, j))
            _write_provenance(f, j, pid, v, ds)
            rows.append(row)
        if count2d:
            c2d[pid] = _count2d_json(rng, gt, i)
            _write_json(run / pid / "count2d.json", c2d[pid])
    out = {"rows": rows, "count2d": c2d}
    if scores:
        gt_counts = dict(zip(table["panicle_id"], table["gt_seed_count"].astype(int)))
        abl, summary = experiments.ablation_tables([dict(r) for r in rows], list(variants), gt_counts)
        (run / "ablation.csv").write_text(abl)
        (run / "ablation_summary.csv").write_text(summary)
    if noise:
        out["noise"] = _noise_rows(rng, table["panicle_id"])
        _write_noise_tables(run, out["noise"], scores)
    return out


# ------------------------------------------------------------------ fixtures


@pytest.fixture(scope="module")
def full_report(tmp_path_factory):
    """(folder, panicles.csv table, what make_run wrote, report folder) of a full run, reported once."""
    tmp = tmp_path_factory.mktemp("report")
    rng = np.random.default_rng(5)
    table = make_dataset(tmp / "ds", rng)
    made = make_run(tmp / "run", tmp / "ds", table, rng)
    write_sweep_summary(tmp / "run", sweep_rows(table["panicle_id"][:2]))
    out = tmp / "out"
    assert main(["report", str(tmp / "run"), "--out", str(out)]) == 0
    return tmp, table, made, out


@pytest.fixture()
def partial_run(tmp_path) -> Path:
    """A run of variant ours only on three panicles, unscored, no noise or count2d, its dataset deleted."""
    rng = np.random.default_rng(1)
    table = make_dataset(tmp_path / "ds", rng)
    make_run(
        tmp_path / "run",
        tmp_path / "ds",
        table.iloc[:3].reset_index(drop=True),
        rng,
        variants=("ours",),
        noise=False,
        count2d=False,
        scores=False,
    )
    shutil.rmtree(tmp_path / "ds")
    return tmp_path / "run"


@pytest.fixture()
def missing_pose_run(tmp_path) -> Path:
    """A scored run of variant ours on two panicles whose poses.json lost every frame but 000."""
    rng = np.random.default_rng(2)
    table = make_dataset(tmp_path / "ds", rng)
    make_run(
        tmp_path / "run",
        tmp_path / "ds",
        table.iloc[:2].reset_index(drop=True),
        rng,
        variants=("ours",),
        noise=False,
        count2d=False,
    )
    for path in sorted((tmp_path / "run").glob("*/ours/poses.json")):
        poses = json.loads(path.read_text())
        poses["frames"] = [fr for fr in poses["frames"] if fr["id"] == "000"]
        path.write_text(json.dumps(poses))
    return tmp_path / "run"
