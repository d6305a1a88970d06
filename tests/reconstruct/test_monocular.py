"""Depth from posed monocular views (`reconstruct.monocular`).

References: closed-form camera rings (which neighbours qualify), a textured plane at a known
depth seen by two converging cameras (ray-traced here), naive per-cell / per-pixel loops, and the
synthetic ground-truth depth of a tiny panicle whose right images are removed.
"""

from __future__ import annotations

import json
import math
import shutil

import cv2
import numpy as np
import pytest

from bench.cli import main
from reconstruct import camera as cam
from reconstruct.io import Calibration, load_panicle
from reconstruct.monocular import (
    MonocularConfig,
    binned_depth,
    choose_pairs,
    consistent_depth,
    pair_calibration,
    rectified_points,
)
from reconstruct.stereo import StereoConfig


def look_at(centre, target, up=(0.0, -1.0, 0.0)) -> np.ndarray:
    """Camera-to-world pose (OpenCV axes) at ``centre`` looking at ``target``."""
    z = np.asarray(target, float) - np.asarray(centre, float)
    z /= np.linalg.norm(z)
    x = np.cross(-np.asarray(up, float), z)  # x = y x z with y (down) = -up: a proper rotation
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], 1)
    T[:3, 3] = centre
    return T


def ring(n: int, step_deg: float, radius: float = 1.0) -> np.ndarray:
    """n cameras on a horizontal arc (x-z plane) of ``radius``, ``step_deg`` apart, looking at the origin."""
    a = np.radians(step_deg) * (np.arange(n) - (n - 1) / 2)
    return np.stack([look_at((radius * math.sin(t), 0.0, -radius * math.cos(t)), (0, 0, 0)) for t in a])


def test_choose_pairs_on_a_ring_takes_the_nearest_neighbours():
    cfg = MonocularConfig(
        neighbours=2, min_baseline_ratio=0.03, target_baseline_ratio=0.15, max_baseline_ratio=0.3
    )
    poses = ring(
        6, 10.0
    )  # baseline of neighbours 2 sin(5 deg) = 0.174 of the depth; 2 apart: 0.347 (too far)
    pairs = choose_pairs(poses, cfg)
    assert pairs[0] == [1] and pairs[5] == [4]
    assert all(sorted(pairs[i]) == [i - 1, i + 1] for i in range(1, 5))


def test_choose_pairs_skips_vertical_baselines_and_wide_angles():
    cfg = MonocularConfig()
    above = look_at((0.0, -0.15, -1.0), (0, 0, 0))  # 8.5 degrees above: a vertical baseline
    wide = look_at((math.sin(1.0), 0.0, -math.cos(1.0)), (0, 0, 0))  # 57 degrees away
    poses = np.stack([look_at((0.0, 0.0, -1.0), (0, 0, 0)), above, wide])
    assert choose_pairs(poses, cfg)[0] == []


def test_no_pair_is_one_line_and_exit_2(tiny_dataset, tmp_path, capsys):
    ds = _monocular_copy(tiny_dataset, tmp_path)
    poses = json.loads((ds / "p000" / "poses.json").read_text())
    T0 = np.array(poses["frames"][0]["T_world_cam"])
    for k, f in enumerate(poses["frames"]):  # every camera at the first one's place: no baseline anywhere
        c, s = np.cos(1e-3 * k), np.sin(1e-3 * k)  # (turned a little: identical poses are refused at load)
        T = T0.copy()
        T[:3, :3] = T0[:3, :3] @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        f["T_world_cam"] = T.tolist()
    (ds / "p000" / "poses.json").write_text(json.dumps(poses))
    capsys.readouterr()
    assert main(["reconstruct", str(ds), "--out", str(tmp_path / "run"), "--no-score"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "poses.json: no two frames make a stereo pair" in err


def _plane_view(T: np.ndarray, K: np.ndarray, w: int, h: int, texture: np.ndarray) -> np.ndarray:
    """The image of the world plane z = 0 textured with ``texture`` (1 texel = 1 mm of plane)."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.linalg.solve(K, np.stack([u.ravel(), v.ravel(), np.ones(u.size)]))
    d = T[:3, :3] @ rays
    t = -T[2, 3] / d[2]
    X = T[:3, 3, None] + t * d
    tx = (X[0] * 1000 + texture.shape[1] / 2).reshape(h, w).astype(np.float32)
    ty = (X[1] * 1000 + texture.shape[0] / 2).reshape(h, w).astype(np.float32)
    return cv2.remap(texture, tx, ty, cv2.INTER_LINEAR)


def test_rectified_points_of_converging_views_lie_on_the_plane():
    """Two cameras 12 degrees apart, both aimed at a textured plane 0.5 m away: the points lie on it."""
    rng = np.random.default_rng(0)
    texture = cv2.GaussianBlur(rng.integers(0, 256, (1200, 1200), dtype=np.uint8), (0, 0), 1.5)
    texture = cv2.normalize(texture, None, 0, 255, cv2.NORM_MINMAX)
    w, h, depth = 320, 240, 0.5
    K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
    a = math.radians(6.0)
    Ti = look_at((-depth * math.sin(a), 0, -depth * math.cos(a)), (0, 0, 0))
    Tj = look_at((depth * math.sin(a), 0, -depth * math.cos(a)), (0, 0, 0))
    imgs = [_plane_view(T, K, w, h, texture) for T in (Ti, Tj)]
    calib = Calibration(width=w, height=h, K_left=K, K_right=None, T_left_right=None)
    rig = pair_calibration(calib, Ti, Tj)
    centre = cam.transform(cam.invert(Ti), np.zeros((1, 3)))[0]  # the aim point, in camera i
    X = rectified_points(imgs[0], imgs[1], rig, StereoConfig(), (0.3, 0.8), centre)
    assert len(X) > 0.4 * w * h
    world = cam.transform(Ti, X)
    err = np.abs(world[:, 2])  # the plane is z = 0 in the world
    step = depth**2 / (K[0, 0] * rig.baseline) / 16  # depth of one 1/16-px SGBM disparity step
    assert np.median(err) < 2 * step and np.percentile(err, 95) < 6 * step


def test_binned_depth_is_the_median_per_cell():
    rng = np.random.default_rng(1)
    K = np.array([[50.0, 0, 19.5], [0, 50.0, 14.5], [0, 0, 1]])
    calib = Calibration(width=40, height=30, K_left=K, K_right=None, T_left_right=None)
    X = np.c_[rng.uniform(-0.4, 0.4, 2000), rng.uniform(-0.3, 0.3, 2000), rng.uniform(0.9, 1.1, 2000)]
    got = binned_depth(X, calib, 3)
    want = np.full((10, 14), np.nan, np.float32)
    cells: dict = {}
    for x in X:
        u, v = K[0, 0] * x[0] / x[2] + K[0, 2], K[1, 1] * x[1] / x[2] + K[1, 2]
        c, r = int(np.rint(u)), int(np.rint(v))
        if 0 <= c < 40 and 0 <= r < 30:
            cells.setdefault((r // 3, c // 3), []).append(x[2])
    for (r, c), zs in cells.items():
        zs = sorted(zs)
        want[r, c] = zs[(len(zs) - 1) // 2]
    np.testing.assert_array_equal(got, want)


def test_consistent_depth_against_a_per_pixel_loop():
    rng = np.random.default_rng(2)
    cfg = MonocularConfig(consistency_rel=0.02, min_consistent=2)
    base = rng.uniform(1, 2, (12, 9))
    maps = [base * (1 + rng.normal(0, 0.015, base.shape)) for _ in range(3)]
    for m in maps:
        m[rng.random(base.shape) < 0.3] = np.nan
    got = consistent_depth([m.astype(np.float32) for m in maps], cfg)
    D = np.stack(maps).astype(np.float32).astype(np.float64)
    for r in range(12):
        for c in range(9):
            vals = [v for v in D[:, r, c] if np.isfinite(v)]
            if len(vals) < 2:
                assert np.isnan(got[r, c])
                continue
            med = float(np.median(vals))
            ok = [v for v in vals if abs(v - med) <= 0.02 * med]
            if len(ok) >= 2:
                assert got[r, c] == pytest.approx(np.mean(ok), rel=1e-6)
            else:
                assert np.isnan(got[r, c])


# ------------------------------------------------------------------ a tiny panicle without its right images


def _monocular_copy(tiny_dataset, tmp_path):
    ds = tmp_path / "mono"
    shutil.copytree(tiny_dataset / "p000", ds / "p000", ignore=shutil.ignore_patterns("right"))
    calib = json.loads((ds / "p000" / "calib.json").read_text())
    calib["K_right"] = calib["T_left_right"] = None
    (ds / "p000" / "calib.json").write_text(json.dumps(calib))
    return ds


@pytest.fixture(scope="module")
def ring_panicle(ring_capture, tmp_path_factory):
    """The 48-view synthetic panicle with its right images and right camera removed: a monocular
    capture with ground-truth depth."""
    ds = tmp_path_factory.mktemp("ring_mono") / "data"
    shutil.copytree(ring_capture, ds, ignore=shutil.ignore_patterns("right"))
    calib = json.loads((ds / "p000" / "calib.json").read_text())
    calib["K_right"] = calib["T_left_right"] = None
    (ds / "p000" / "calib.json").write_text(json.dumps(calib))
    return ds


@pytest.mark.slow
def test_monocular_panicle_depth_matches_ground_truth(ring_panicle, tmp_path):
    """panicle reconstruct pairs the frames of a capture without a right camera; depth within 1 % of GT."""
    from reconstruct.frames import load_frame_cloud

    run = tmp_path / "run"
    assert main(["reconstruct", str(ring_panicle), "--out", str(run), "--no-score"]) == 0
    p = load_panicle(ring_panicle / "p000", require_right=False)
    (cache,) = (run / "p000" / "_frames").iterdir()
    rel, on_background, n = [], 0, 0
    for fid in p.frame_ids:
        fc = load_frame_cloud(cache / f"{fid}.npz")
        gt = np.load(ring_panicle / "p000" / "gt" / "depth" / f"{fid}.npy")
        g = gt[fc.pixels[:, 0], fc.pixels[:, 1]]
        rel.append(np.abs(fc.points[g > 0, 2] - g[g > 0]) / g[g > 0])
        on_background += int((g == 0).sum())
        n += len(fc)
    rel = np.concatenate(rel)
    assert n > 20000
    assert np.median(rel) < 0.01 and np.mean(rel < 0.03) > 0.95
    assert on_background < 0.15 * n
    assert (run / "p000" / "ours" / "cloud.ply").is_file()
    assert json.loads((run / "p000" / "ours" / "count.json").read_text())["count"] > 0  # masks/ give seeds


@pytest.mark.slow
def test_monocular_capture_without_seed_masks_keeps_its_poses(ring_panicle, tmp_path, caplog):
    """No masks/: no seeds, so the registration is skipped with one warning; the cloud is still written."""
    ds = tmp_path / "noseeds"
    shutil.copytree(ring_panicle, ds, ignore=shutil.ignore_patterns("masks", "scores"))
    run = tmp_path / "run"
    with caplog.at_level("WARNING"):
        assert main(["reconstruct", str(ds), "--out", str(run), "--no-score"]) == 0
    kept = [r for r in caplog.records if "keeping the given poses" in r.getMessage()]
    assert len(kept) == 1
    got = np.stack(
        [f["T_world_cam"] for f in json.loads((run / "p000" / "ours" / "poses.json").read_text())["frames"]]
    )
    want = np.stack(
        [f["T_world_cam"] for f in json.loads((ds / "p000" / "poses.json").read_text())["frames"]]
    )
    np.testing.assert_allclose(got, want, atol=1e-12)
    assert (run / "p000" / "ours" / "cloud.ply").is_file()
