"""Tests of reconstruct.frames: the labelled cloud of a stereo pair or depth map, in its left camera frame."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy import ndimage as ndi

from reconstruct import camera as cam
from reconstruct import stereo as st
from reconstruct.frames import depth_frame_cloud, frame_cloud
from reconstruct.io import Calibration


def test_frame_cloud_on_synthetic_frame(tiny_panicle):
    fid = tiny_panicle.frame_ids[1]
    left, right = tiny_panicle.load_left(fid), tiny_panicle.load_right(fid)
    mask = tiny_panicle.load_mask(fid)
    scores = {int(i): 0.5 + 0.5 * (int(i) % 2) for i in np.unique(mask) if i}
    cloud = frame_cloud(left, right, tiny_panicle.calib, frame_index=1, mask=mask, scores=scores)
    n = len(cloud)
    assert n > 1000 and cloud.frame == 1
    assert cloud.points.shape == (n, 3) and cloud.points.dtype == np.float32
    assert cloud.colors.shape == (n, 3) and cloud.colors.dtype == np.uint8
    assert cloud.pixels.shape == (n, 2) and np.issubdtype(cloud.pixels.dtype, np.integer)
    assert cloud.instance.dtype == np.int32 and cloud.score.dtype == np.float32
    r, c = cloud.pixels[:, 0], cloud.pixels[:, 1]
    np.testing.assert_array_equal(cloud.instance, mask[r, c])
    np.testing.assert_array_equal(cloud.colors, left[r, c])
    expect = np.array([scores.get(int(i), 0.0) for i in cloud.instance], dtype=np.float32)
    np.testing.assert_array_equal(cloud.score, expect)
    # Points are in the left camera frame: they reproject onto their own pixel.
    uv, z = cam.project(cloud.points, tiny_panicle.calib.K_left)
    np.testing.assert_allclose(uv[:, 0], c, atol=1e-3)
    np.testing.assert_allclose(uv[:, 1], r, atol=1e-3)
    gt = tiny_panicle.load_gt_depth(fid)
    on = cloud.seed & (gt[r, c] > 0)
    assert np.median(np.abs(z[on] - gt[r, c][on]) / gt[r, c][on]) < 0.01
    # The dark background gives no points (min_intensity).
    assert np.all(left[r, c].max(axis=1) >= st.StereoConfig().min_intensity)
    # Subsampling and a depth cut.
    sub = frame_cloud(
        left,
        right,
        tiny_panicle.calib,
        frame_index=1,
        mask=mask,
        scores=scores,
        config=st.StereoConfig(stride=2, max_depth_m=float(np.median(z))),
    )
    assert np.all(sub.pixels % 2 == 0) and np.all(sub.points[:, 2] <= np.median(z) + 1e-6)
    assert 0 < len(sub) < n / 4 + 1
    # Without a mask every point is a non-seed with score 0.
    plain = frame_cloud(left, right, tiny_panicle.calib, frame_index=1)
    assert len(plain) == n and not plain.instance.any() and not plain.score.any()


def test_frame_cloud_needs_every_score(tiny_panicle):
    fid = tiny_panicle.frame_ids[0]
    mask = tiny_panicle.load_mask(fid)
    ids = [int(i) for i in np.unique(mask) if i]
    scores = {i: 1.0 for i in ids[1:]}
    disp = np.full(mask.shape, 30.0, dtype=np.float32)
    with pytest.raises(ValueError, match=f"no confidence for mask instance {ids[0]}"):
        frame_cloud(
            tiny_panicle.load_left(fid),
            tiny_panicle.load_right(fid),
            tiny_panicle.calib,
            frame_index=0,
            mask=mask,
            scores=scores,
            disparity=disp,
        )


def test_frame_cloud_reads_precomputed_disparities(tmp_path, tiny_panicle, precomputed_disparity):
    disp = precomputed_disparity
    fid = tiny_panicle.frame_ids[0]
    left, right = tiny_panicle.load_left(fid), tiny_panicle.load_right(fid)
    cfg = st.StereoConfig(backend="precomputed", disparity_dir=tmp_path, min_intensity=0)
    c1 = frame_cloud(left, right, tiny_panicle.calib, frame_index=0, config=cfg, frame_id="001")
    c2 = frame_cloud(left, right, tiny_panicle.calib, frame_index=0, config=cfg, disparity=disp)
    np.testing.assert_array_equal(c1.points, c2.points)
    assert len(c1) == int(np.sum(disp > 0))
    np.testing.assert_allclose(
        c1.points[:, 2],
        (tiny_panicle.calib.K_left[0, 0] * tiny_panicle.calib.baseline / disp[disp > 0]),
        rtol=1e-5,
    )
    with pytest.raises(ValueError, match="needs frame_id"):
        frame_cloud(left, right, tiny_panicle.calib, frame_index=0, config=cfg)


def _sample(tex: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear lookup of a (h, w) texture at float pixel coordinates (clamped)."""
    return ndi.map_coordinates(
        tex.astype(np.float64), [y.ravel(), x.ravel()], order=1, mode="nearest"
    ).reshape(x.shape)


def _render_plane(calib: Calibration, tex: np.ndarray, z0: float, which: str) -> np.ndarray:
    """Image of the textured plane z = z0 (left camera frame) seen by the left or right camera."""
    h, w = calib.height, calib.width
    K = calib.K_left if which == "left" else calib.K_right
    T = np.eye(4) if which == "left" else calib.T_left_right
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays = (
        np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1) @ T[:3, :3].T
    )
    s = (z0 - T[2, 3]) / rays[..., 2]
    X = T[0, 3] + s * rays[..., 0]
    Y = T[1, 3] + s * rays[..., 1]
    px = 1500.0  # texture pixels per metre
    img = _sample(tex, X * px + tex.shape[1] / 2, Y * px + tex.shape[0] / 2)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def test_frame_cloud_on_rotated_rig_is_in_original_left_frame(rotated_rig, smooth_texture):
    calib = rotated_rig
    rng = np.random.default_rng(2)
    tex = smooth_texture(rng, 1200, 1200, scale=2.5)
    z0 = 0.6
    left = _render_plane(calib, tex, z0, "left")
    right = _render_plane(calib, tex, z0, "right")
    cfg = st.StereoConfig(depth_range_m=(0.4, 0.9))
    cloud = frame_cloud(left, right, calib, frame_index=0, config=cfg)
    assert len(cloud) > 0.5 * calib.width * calib.height
    # The plane is z = z0 in the ORIGINAL left frame (it is tilted in the rectified one).
    assert np.median(np.abs(cloud.points[:, 2] - z0)) / z0 < 0.003
    assert np.percentile(np.abs(cloud.points[:, 2] - z0), 90) / z0 < 0.01
    # Pixels refer to the original left image.
    uv, _ = cam.project(cloud.points, calib.K_left)
    assert np.all(np.abs(uv[:, 0] - cloud.pixels[:, 1]) <= 0.5 + 1e-3)
    assert np.all(np.abs(uv[:, 1] - cloud.pixels[:, 0]) <= 0.5 + 1e-3)


def test_frame_cloud_bad_inputs_raise_clear_errors(make_calib):
    a = np.zeros((40, 64, 3), dtype=np.uint8)
    calib = make_calib(w=64, h=40)
    with pytest.raises(ValueError, match=r"64x40 \(w x h\)|is 64x40"):
        frame_cloud(np.zeros((30, 64), np.uint8), np.zeros((30, 64), np.uint8), calib, frame_index=0)
    with pytest.raises(ValueError, match="mask is"):
        frame_cloud(a[..., 0], a[..., 0], calib, frame_index=0, mask=np.zeros((4, 4), np.int32))
    with pytest.raises(ValueError, match="scores but no mask"):
        frame_cloud(a[..., 0], a[..., 0], calib, frame_index=0, scores={1: 1.0})


def test_roi_matching_agrees_with_the_whole_image(tiny_panicle):
    """Matching inside the bright box (the default) against the whole image: the same points, up to a few
    disparities near the box edge, where SGBM's aggregation paths now start."""
    fid = tiny_panicle.frame_ids[3]
    left, right = tiny_panicle.load_left(fid), tiny_panicle.load_right(fid)
    cfg = st.StereoConfig()
    assert cfg.roi_margin_px is not None
    a = frame_cloud(left, right, tiny_panicle.calib, frame_index=0, config=replace(cfg, roi_margin_px=None))
    b = frame_cloud(left, right, tiny_panicle.calib, frame_index=0, config=cfg)
    pa = {tuple(p): z for p, z in zip(a.pixels, a.points[:, 2])}
    pb = {tuple(p): z for p, z in zip(b.pixels, b.points[:, 2])}
    common = pa.keys() & pb.keys()
    assert len(common) >= 0.99 * max(len(pa), len(pb))
    same = np.mean([pa[k] == pb[k] for k in common])
    assert same >= 0.99


def test_roi_of_a_dark_frame_is_empty():
    calib = Calibration(
        width=64,
        height=48,
        K_left=cam.make_K(60, 60, 32, 24),
        K_right=cam.make_K(60, 60, 32, 24),
        T_left_right=cam.rigid(t=np.array([0.02, 0.0, 0.0])),
    )
    dark = np.zeros((48, 64, 3), np.uint8)
    fc = frame_cloud(dark, dark, calib, frame_index=0, config=st.StereoConfig(num_disparities=16))
    assert len(fc.points) == 0


def test_depth_frame_cloud_labels_points_by_the_mask():
    """Every valid depth pixel becomes a point; an instance without a score scores 0, and without
    scores every instance scores 1."""
    K = cam.make_K(100, 100, 1.5, 1.5)
    depth = np.full((4, 4), 0.05)
    depth[0, 0] = 0.0
    mask = np.zeros((4, 4), np.int32)
    mask[1, 1], mask[2, 2] = 3, 4
    left = np.arange(48, dtype=np.uint8).reshape(4, 4, 3)
    fc = depth_frame_cloud(left, depth, K, frame_index=2, mask=mask, scores={3: 0.9})
    assert len(fc) == 15 and fc.frame == 2
    assert fc.points.dtype == np.float32 and fc.instance.dtype == np.int32 and fc.score.dtype == np.float32
    r, c = fc.pixels[:, 0], fc.pixels[:, 1]
    np.testing.assert_array_equal(fc.instance, mask[r, c])
    np.testing.assert_array_equal(fc.colors, left[r, c])
    expect = np.zeros(15, np.float32)
    expect[fc.instance == 3] = 0.9
    np.testing.assert_array_equal(fc.score, expect)
    every = depth_frame_cloud(left, depth, K, frame_index=2, mask=mask)
    np.testing.assert_array_equal(every.score, (every.instance > 0).astype(np.float32))
    gray = depth_frame_cloud(left[..., 0], depth, K, frame_index=0)
    assert not gray.instance.any() and not gray.score.any()
    np.testing.assert_array_equal(gray.colors, np.repeat(left[r, c, 0][:, None], 3, axis=1))
