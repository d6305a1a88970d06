"""The panicle score (metrics.panicle_score) on a synthetic panicle folder whose photos are renders of a
known cloud, and against real pose error on the synthetic tiny tier."""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict, replace

import numpy as np
import pytest
from scipy import ndimage

from metrics.aggregate import panicle_mean
from metrics.features import FeatureSamplerConfig, sample_features
from metrics.panicle_score import SEED_COLUMNS, PanicleScore, ScoreConfig, score_panicle
from metrics.patches import circle_mask, cut_patch
from metrics.render import get_renderer, prepare_cloud
from metrics.sampler import SamplerConfig, sample_seeds
from metrics.similarity import PSNR_CAP_DB
from reconstruct.camera import backproject_depth, look_at, make_K, small_transform, transform
from reconstruct.io import load_panicle, write_json, write_png

# ---------------------------------------------------------------- score_panicle on a synthetic panicle folder

IMG_W, IMG_H = 192, 144
IMG_K = make_K(330.0, 330.0, 95.5, 71.5)
PHOTO_POINT_SIZE = 2


def seed_cloud(n_seeds=160, per_seed=220, seed=0):
    """Seeds as textured spheres of points (radius 4 mm) on a 6 cm x 20 cm spindle; ids start at 1."""
    rng = np.random.default_rng(seed)
    th = rng.uniform(0, 2 * np.pi, n_seeds)
    z = rng.uniform(-0.06, 0.06, n_seeds)
    r = 0.028 * np.sqrt(1 - (z / 0.08) ** 2)
    centres = np.stack([r * np.cos(th), r * np.sin(th), z], axis=1)
    d = rng.normal(size=(n_seeds, per_seed, 3))
    d /= np.linalg.norm(d, axis=2, keepdims=True)
    pts = centres[:, None] + 0.004 * d
    shade = 0.35 + 0.65 * (0.5 + 0.5 * d[..., 2]) * (0.6 + 0.4 * np.sign(d[..., 0]))
    base = rng.uniform(0.4, 1.0, (n_seeds, 1, 3))
    cols = np.clip(base * shade[..., None] * 255, 0, 255).astype(np.uint8)
    ids = np.repeat(np.arange(1, n_seeds + 1), per_seed)
    return pts.reshape(-1, 3), cols.reshape(-1, 3), ids


def ring_poses(n=6, dist=0.2):
    poses = []
    for i in range(n):
        a = 2 * np.pi * i / n
        hgt = 0.015 if i % 2 else -0.015
        poses.append(look_at([dist * np.cos(a), dist * np.sin(a), hgt], [0.0, 0.0, hgt]))
    return np.stack(poses)


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    """A dataset-format panicle whose photos and masks are renders of a known cloud."""
    root = tmp_path_factory.mktemp("ds") / "p000"
    pts, cols, ids = seed_cloud()
    poses = ring_poses()
    r = get_renderer("splat", point_size=PHOTO_POINT_SIZE)
    cloud = prepare_cloud(pts, cols)
    id_rgb = np.ascontiguousarray(ids.astype("<u4").view(np.uint8).reshape(-1, 4)[:, :3])
    id_cloud = prepare_cloud(pts, id_rgb)
    write_json(
        root / "calib.json",
        {
            "width": IMG_W,
            "height": IMG_H,
            "K_left": IMG_K,
            "K_right": IMG_K,
            "T_left_right": small_transform(np.zeros(3), [0.05, 0, 0]),
        },
    )
    write_json(
        root / "poses.json", {"frames": [{"id": f"{i:03d}", "T_world_cam": T} for i, T in enumerate(poses)]}
    )
    for i, T in enumerate(poses):
        fid = f"{i:03d}"
        write_png(root / "left" / f"{fid}.png", r.render(cloud, None, IMG_K, T, IMG_W, IMG_H).rgb)
        m = r.render(id_cloud, None, IMG_K, T, IMG_W, IMG_H).rgb.astype(np.int64)
        mask = (m[..., 0] + 256 * m[..., 1]).astype(np.uint16)
        write_png(root / "masks" / f"{fid}.png", mask)
        write_json(root / "scores" / f"{fid}.json", {str(int(k)): 0.9 for k in np.unique(mask) if k})
    frames = np.arange(len(pts)) % len(poses)  # a fake "source frame" per point for LOVO
    return load_panicle(root, require_right=False), pts, cols, frames, poses


CFG = ScoreConfig(point_size=PHOTO_POINT_SIZE)


def test_perfect_reconstruction_scores_perfectly(synthetic):
    panicle, pts, cols, _, _ = synthetic
    s = score_panicle(pts, cols, None, panicle, None, CFG)
    assert isinstance(s, PanicleScore) and s.renderer == "splat" and s.point_size == PHOTO_POINT_SIZE
    assert s.n_images == 6 and s.n_seeds >= 30 and s.n_seeds <= 6 * CFG.sampler.k
    assert s.ab_mse == 0.0 and s.ab_ssim == 1.0 and s.psnr == PSNR_CAP_DB
    assert set(s.seeds) == set(SEED_COLUMNS) and all(len(v) == s.n_seeds for v in s.seeds.values())
    assert (s.seeds["coverage"] > 0.5).all()
    assert s.lovo_ab_mse is None and np.isnan(s.seeds["lovo_mse"]).all()
    assert s.ab_mse == pytest.approx(panicle_mean(s.seeds["mse"]))
    assert s.rel_ab_mse == 0.0 and (s.seeds["rel_mse"] == 0.0).all() and s.lovo_rel_ab_mse is None
    out = s.to_json()
    assert {"ab_mse", "ab_ssim", "n_seeds", "n_images", "renderer"} <= set(out)
    json.dumps(out)  # serialisable
    assert len(s.seed_rows()) == s.n_seeds


@pytest.mark.parametrize("name", ["numpy", "osmesa"])
def test_reference_renderers_agree_with_splat(synthetic, name):
    panicle, pts, cols, _, _ = synthetic
    s = score_panicle(pts, cols, None, panicle, None, replace(CFG, renderer=name))
    assert s.renderer == name and s.ab_mse < 1e-3 and s.ab_ssim > 0.99


def test_more_pose_noise_scores_worse(synthetic):
    """The paper's validation: Gaussian pose noise (0.4 mm, 0.0005 rad per unit scale) raises MSE and
    lowers SSIM.

    Renders of a point cloud are speckled at the pixel scale, so on these small images the
    scores saturate from scale ~4 on (measured: MSE 0.05-0.06, SSIM 0.06-0.13); test below.
    """
    panicle, pts, cols, _, poses = synthetic
    rng = np.random.default_rng(0)
    mse, ssim_ = [], []
    for scale in (0, 0.5, 1, 2):
        noisy = np.stack(
            [
                T @ small_transform(rng.normal(0, scale * 0.0005, 3), rng.normal(0, scale * 0.0004, 3))
                for T in poses
            ]
        )
        s = score_panicle(pts, cols, None, panicle, noisy, CFG)
        mse.append(s.ab_mse)
        ssim_.append(s.ab_ssim)
    assert mse == sorted(mse) and mse[0] == 0.0 and mse[1] > 0
    assert ssim_ == sorted(ssim_, reverse=True) and ssim_[0] == 1.0


def test_score_is_deterministic_and_prefetch_neutral(synthetic):
    panicle, pts, cols, frames, _ = synthetic
    cfg = replace(CFG, sampler=SamplerConfig(k=4, seed=3))
    a = score_panicle(pts * 1.001, cols, frames, panicle, None, cfg)
    b = score_panicle(
        pts * 1.001, cols, frames, panicle, None, replace(cfg, prefetch=False, torch_threads=None)
    )
    assert a.ab_mse == b.ab_mse and a.ab_ssim == b.ab_ssim
    assert all(
        np.array_equal(a.seeds[c], b.seeds[c]) for c in SEED_COLUMNS if c.startswith(("image", "seed", "u"))
    )


def test_leave_one_view_out(synthetic):
    panicle, pts, cols, frames, _ = synthetic
    s = score_panicle(pts, cols, frames, panicle, None, replace(CFG, leave_one_view_out=True))
    assert s.lovo_ab_mse is not None and s.lovo_ab_ssim is not None
    # without a sixth of the points every view gets holes: worse than the full cloud, never NaN
    assert s.lovo_ab_mse > s.ab_mse and s.lovo_ab_ssim < s.ab_ssim
    assert np.isfinite(s.seeds["lovo_mse"]).all()
    # relative error per seed: the MSE over the smoothed photo patch's own gradient energy, recomputed here
    fids = list(panicle.frame_ids)
    for col, rel in (("mse", "rel_mse"), ("lovo_mse", "lovo_rel_mse")):
        want = []
        for i, u, v, r, m in zip(
            s.seeds["image"], s.seeds["u"], s.seeds["v"], s.seeds["radius"], s.seeds[col]
        ):
            alpha = cut_patch(panicle.load_left(fids[i]), (u, v), r)
            g = ndimage.gaussian_filter(alpha.gray, CFG.smooth_sigma_px, mode="nearest", truncate=2.0)
            gy, gx = np.gradient(g)
            want.append(m / np.mean((gx**2 + gy**2)[alpha.circle]))
        np.testing.assert_allclose(s.seeds[rel], want, rtol=1e-12)
    assert s.rel_ab_mse == pytest.approx(np.mean(s.seeds["rel_mse"])) and s.lovo_rel_ab_mse == pytest.approx(
        np.mean(s.seeds["lovo_rel_mse"])
    )
    assert s.rel_ab_mse == 0.0 < s.lovo_rel_ab_mse  # the full cloud is the photo here
    with pytest.raises(ValueError, match="leave_one_view_out needs frame_ids_of_points"):
        score_panicle(pts, cols, None, panicle, None, replace(CFG, leave_one_view_out=True))
    with pytest.raises(ValueError, match=r"frame_ids_of_points must lie in \[0, 6\); got range \[10, 15\]"):
        score_panicle(pts, cols, frames + 10, panicle, None, CFG)
    with pytest.raises(
        ValueError, match=r"frame_ids_of_points must be \(n,\) = \(\d+,\) integers; got shape \(5,\), dtype"
    ):
        score_panicle(pts, cols, frames[:5], panicle, None, CFG)


def test_score_input_errors(synthetic, tmp_path):
    panicle, pts, cols, _, poses = synthetic
    with pytest.raises(ValueError, match=r"poses must be \(6, 4, 4\)"):
        score_panicle(pts, cols, None, panicle, poses[:3], CFG)
    holed = poses.copy()
    holed[2, 0, 3] = np.nan
    with pytest.raises(
        ValueError, match=r"poses must be finite; 1 of 6 contain NaN or inf \(first: frame 2\)"
    ):
        score_panicle(pts, cols, None, panicle, holed, CFG)
    with pytest.raises(ValueError, match="unknown renderer"):
        ScoreConfig(renderer="gl")
    bare = replace(panicle, has_masks=False)
    with pytest.raises(ValueError, match=r"no seed masks \(masks/ folder.*with --sampler features"):
        score_panicle(pts, cols, None, bare, None, CFG)
    with pytest.raises(
        ValueError, match="sampler must be a SamplerConfig or a FeatureSamplerConfig; got dict"
    ):
        ScoreConfig(sampler={"k": 3})
    strict = replace(CFG, sampler=SamplerConfig(min_confidence=0.95))
    with pytest.raises(ValueError, match="no seed passed the sampler"):
        score_panicle(pts, cols, None, panicle, None, strict)


def centre_pixels(s):
    """(rows, columns) of the centre pixels of a score's sampled patches (floor(x + 1/2))."""
    return np.floor(s.seeds["v"] + 0.5).astype(int), np.floor(s.seeds["u"] + 0.5).astype(int)


def with_objects(panicle, dest, object_of):
    """A copy of ``panicle``'s folder at ``dest`` with ``object/<id>.png`` = ``object_of(id)`` (bool)."""
    shutil.copytree(panicle.root, dest)
    for fid in panicle.frame_ids:
        write_png(dest / "object" / f"{fid}.png", np.where(object_of(fid), 255, 0).astype(np.uint8))
    return load_panicle(dest, require_right=False)


def test_seed_sampler_is_bounded_by_the_object_masks(synthetic, tmp_path):
    """Object masks that leave out the right half of every image: every sampled seed centre is object,
    and each frame's seeds are exactly the sampler's draw under that object mask."""
    panicle, pts, cols, _, _ = synthetic
    half = np.zeros((IMG_H, IMG_W), bool)
    half[:, : IMG_W // 2] = True
    bounded = with_objects(panicle, tmp_path / "p000", lambda fid: half)
    free = score_panicle(pts, cols, None, panicle, None, CFG)
    s = score_panicle(pts, cols, None, bounded, None, CFG)
    assert s.n_seeds > 0 and half[centre_pixels(s)].all()
    assert not half[centre_pixels(free)].all()
    for i, fid in enumerate(panicle.frame_ids):
        want = sample_seeds(
            panicle.load_mask(fid), panicle.load_scores(fid), CFG.sampler, i, object_mask=half
        )
        assert s.seeds["seed"][s.seeds["image"] == i].tolist() == [w.instance for w in want]
    assert s.ab_mse == 0.0 and s.ab_ssim == 1.0  # still a perfect reconstruction of what is scored


FEATURES = replace(CFG, sampler=FeatureSamplerConfig(k=8, radius_px=8.0, min_distance_px=16.0))
"""Texture-feature patches on the synthetic panicle: up to 8 per image, 8 px circles at least 16 px apart."""


def test_feature_patches_score_a_panicle_without_seed_masks(synthetic):
    """No masks/: the feature sampler places the patches, and the photos being renders of the cloud,
    the cloud scores perfectly; pose noise makes it worse; score.json names the sampler."""
    panicle, pts, cols, frames, poses = synthetic
    bare = replace(panicle, has_masks=False, has_scores=False)
    s = score_panicle(pts, cols, frames, bare, None, replace(FEATURES, leave_one_view_out=True))
    assert s.n_images == 6 and 6 * 4 <= s.n_seeds <= 6 * 8
    assert s.ab_mse == 0.0 and s.ab_ssim == 1.0 and s.rel_ab_mse == 0.0
    assert (s.seeds["seed"] == 0).all() and (s.seeds["radius"] == 8.0).all()
    assert s.lovo_ab_mse > 0 and np.isfinite(s.seeds["lovo_ssim"]).all()
    for i, fid in enumerate(panicle.frame_ids):  # the rows are the sampler's draw, frame by frame
        want = sample_features(panicle.load_left(fid), FEATURES.sampler, i)
        got = [(u, v) for u, v, im in zip(s.seeds["u"], s.seeds["v"], s.seeds["image"]) if im == i]
        assert got == [(w.u, w.v) for w in want]
    out = s.to_json()
    assert out["sampler"] == "features" and out["config"]["sampler"] == asdict(FEATURES.sampler)
    assert score_panicle(pts, cols, None, panicle, None, CFG).to_json()["sampler"] == "seeds"
    rng = np.random.default_rng(1)
    noisy = np.stack([T @ small_transform(rng.normal(0, 0.0005, 3), rng.normal(0, 0.0004, 3)) for T in poses])
    worse = score_panicle(pts, cols, None, bare, noisy, FEATURES)
    assert worse.n_seeds == score_panicle(pts, cols, None, bare, None, FEATURES).n_seeds  # same patches
    assert worse.ab_mse > 0.0 and worse.ab_ssim < 1.0


def test_feature_patches_stay_on_the_object(synthetic, tmp_path):
    """With object masks every feature circle lies on the object (checked with scipy's erosion)."""
    panicle, pts, cols, _, _ = synthetic
    yy, xx = np.mgrid[0:IMG_H, 0:IMG_W]
    obj = (xx - 80) ** 2 + (yy - 70) ** 2 <= 45**2
    bounded = replace(with_objects(panicle, tmp_path / "p000", lambda fid: obj), has_masks=False)
    s = score_panicle(pts, cols, None, bounded, None, FEATURES)
    inside = ndimage.binary_erosion(obj, structure=circle_mask(8.0), border_value=0)
    assert s.n_seeds > 0 and inside[centre_pixels(s)].all()
    with_none = with_objects(panicle, tmp_path / "p001", lambda fid: np.zeros_like(obj))
    with pytest.raises(
        ValueError, match=r"no texture feature passed the sampler in any of 6 images \(.*object"
    ):
        score_panicle(pts, cols, None, with_none, None, FEATURES)


# ---------------------------------------------------------------- against real error on the tiny tier


def test_true_poses_score_better_than_arm_poses(tiny_panicle):
    """A cloud back-projected from the ground-truth depth maps with the true poses, scored with the
    true poses and with the arm-kinematics poses (~3 mm off): the metric must tell them apart.

    Measured when written (tiny tier, seed 0, point size 1): true ab_mse 0.044, ab_ssim 0.068;
    arm 0.064, 0.026.  (Per-pixel image noise dominates the Laplacian, so ab_ssim stays low even
    for a perfect cloud at this image size.)
    """
    p = tiny_panicle
    true_poses = p.load_gt_poses()
    pts, cols, frames = [], [], []
    for i, fid in enumerate(p.frame_ids):
        pc, pix = backproject_depth(p.load_gt_depth(fid), p.calib.K_left)
        pts.append(transform(true_poses[i], pc))
        cols.append(p.load_left(fid)[pix[:, 0], pix[:, 1]])
        frames.append(np.full(len(pc), i))
    pts, cols, frames = np.concatenate(pts), np.concatenate(cols), np.concatenate(frames)
    cfg = ScoreConfig(point_size=1, leave_one_view_out=True)
    good = score_panicle(pts, cols, frames, p, true_poses, cfg)
    arm = score_panicle(pts, cols, frames, p, None, cfg)
    assert good.n_seeds == arm.n_seeds > 50
    assert good.ab_mse < 0.85 * arm.ab_mse
    assert good.ab_ssim > arm.ab_ssim
    assert good.psnr > arm.psnr
    assert good.lovo_ab_mse < arm.lovo_ab_mse
    assert good.seeds["coverage"].mean() > 0.9
