"""Tests of reconstruct.stereo: disparity, depth, rectification, frame clouds."""

from __future__ import annotations

import logging
from dataclasses import replace

import cv2
import numpy as np
import pytest
from scipy import ndimage as ndi

from reconstruct import camera as cam
from reconstruct import stereo as st
from reconstruct.check import rigidity_error
from reconstruct.frames import frame_cloud
from reconstruct.io import Calibration
from reconstruct.io.depth import load_disparity, read_pfm, write_pfm
from reconstruct.rectify import rectified_calibration, rectify_pair

log = logging.getLogger(__name__)


def _calib(fx=300.0, w=320, h=240, b=0.06, T=None, K_right=None) -> Calibration:
    K = cam.make_K(fx, fx, (w - 1) / 2.0, (h - 1) / 2.0)
    if T is None:
        T = cam.rigid(None, np.array([b, 0.0, 0.0]))
    return Calibration(width=w, height=h, K_left=K, K_right=K if K_right is None else K_right, T_left_right=T)


def _texture(rng, h, w, scale=2.0) -> np.ndarray:
    """Smooth random texture, uint8 (h, w): white noise blurred by ``scale`` px."""
    t = ndi.gaussian_filter(rng.normal(size=(h, w)), scale)
    t = (t - t.min()) / (t.max() - t.min())
    return np.clip(20 + 215 * t, 0, 255).astype(np.uint8)


def _sample(tex: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear lookup of a (h, w) texture at float pixel coordinates (clamped)."""
    return ndi.map_coordinates(
        tex.astype(np.float64), [y.ravel(), x.ravel()], order=1, mode="nearest"
    ).reshape(x.shape)


# ------------------------------------------------------------------ closed forms


def test_depth_from_disparity_closed_form():
    calib = _calib(fx=500.0, b=0.1)  # fx * b = 50 px m
    d = np.array([[50.0, 25.0, 0.0], [-3.0, np.nan, 100.0]], dtype=np.float32)
    z = st.depth_from_disparity(d, calib)
    assert z.dtype == np.float32
    np.testing.assert_allclose(z[0, :2], [1.0, 2.0], rtol=1e-6)
    assert np.isnan(z[0, 2]) and np.isnan(z[1, 0]) and np.isnan(z[1, 1])
    assert z[1, 2] == pytest.approx(0.5)


def test_disparity_range_from_calibration():
    calib = _calib(fx=100.0, b=0.02)  # fx * b = 2 px m
    lo, n = st.disparity_range(calib, 0.05, 0.1)  # d in [20, 40], +-4 px margin
    assert lo == 16 and n == 32 and n % 16 == 0
    cfg = st.StereoConfig().for_calibration(calib, (0.05, 0.1))
    assert (cfg.min_disparity, cfg.num_disparities, cfg.max_depth_m) == (16, 32, 0.1)
    with pytest.raises(ValueError, match="z_near < z_far"):
        st.disparity_range(calib, 0.1, 0.05)


# ------------------------------------------------------------------ matching


def test_known_integer_shift_is_recovered():
    rng = np.random.default_rng(3)
    h, w, d = 120, 200, 12
    wide = _texture(rng, h, w + d)
    left = wide[:, :w]  # left x shows wide x ...
    right = wide[:, d:]  # ... which the right image shows at x - d
    disp = st.compute_disparity(left, right, st.StereoConfig(num_disparities=32))
    assert disp.shape == (h, w) and disp.dtype == np.float32
    inner = disp[5:-5, d + 5 : -5]
    valid = np.isfinite(inner)
    assert valid.mean() > 0.95
    assert np.median(np.abs(inner[valid] - d)) < 0.1
    assert np.mean(np.abs(inner[valid] - d) < 0.5) > 0.97


def test_negative_min_disparity_shift():
    """The searched range may start below zero (min_disparity < 0)."""
    rng = np.random.default_rng(4)
    h, w, d = 80, 160, 3
    wide = _texture(rng, h, w + d)
    left, right = wide[:, :w], wide[:, d:]
    disp = st.compute_disparity(left, right, st.StereoConfig(min_disparity=-8, num_disparities=16))
    valid = np.isfinite(disp[5:-5, 10:-5])
    assert valid.mean() > 0.9
    assert np.median(disp[5:-5, 10:-5][valid]) == pytest.approx(d, abs=0.1)


def test_lr_check_unit():
    dl = np.array([[2.0, 2.0, 2.0, 2.0, np.nan, 5.0]], dtype=np.float32)
    dr = np.array([[2.0, 2.0, 2.5, 9.0, 2.0, 2.0]], dtype=np.float32)
    out = st.lr_check(dl, dr, 1.0)
    # x=0,1 match outside the right image; x=2 -> xr 0 (ok); x=3 -> xr 1 (ok);
    # x=4 invalid already; x=5 -> xr 0 where dr=2 (|5-2|>1: fails).
    assert np.isnan(out[0, [0, 1, 4, 5]]).all()
    np.testing.assert_allclose(out[0, [2, 3]], [2.0, 2.0])
    dr2 = dr.copy()
    dr2[0, 0] = 3.2
    assert np.isnan(st.lr_check(dl, dr2, 1.0)[0, 2])
    assert st.lr_check(dl, dr2, 1.5)[0, 2] == 2.0


def _two_layer_scene(rng, h=120, w=240, d_bg=8, d_fg=20, box=(110, 170, 30, 90)):
    """Textured background at ``d_bg`` px behind a textured square at ``d_fg`` px.

    Returns ``(left, right, true left disparity, true right disparity)``; the
    ``d_fg - d_bg`` columns left of the square are seen by the left camera only.
    """
    x0, x1, y0, y1 = box
    bg = _texture(rng, h, w + 64)  # background at left column x: bg[:, x + 32]
    fg = _texture(rng, h, w + 64, scale=1.5)
    xs = np.arange(w)
    left = bg[:, xs + 32].copy()
    left[y0:y1, x0:x1] = fg[y0:y1, x0 + 32 : x1 + 32]
    right = bg[:, xs + d_bg + 32].copy()
    inside = (xs + d_fg >= x0) & (xs + d_fg < x1)
    right[y0:y1][:, inside] = fg[y0:y1][:, xs[inside] + d_fg + 32]
    dl = np.full((h, w), float(d_bg), dtype=np.float32)
    dl[y0:y1, x0:x1] = d_fg
    dr = np.full((h, w), float(d_bg), dtype=np.float32)
    dr[y0:y1][:, inside] = d_fg
    return left, right, dl, dr


def test_lr_check_rejects_any_guess_in_an_occluded_band():
    """Whatever a matcher guesses where the right camera cannot see, the right view disagrees."""
    _l, _r, dl, dr = _two_layer_scene(np.random.default_rng(5))
    band = (slice(30, 90), slice(110 - 12, 110))
    for guess in (8.0, 14.0, 20.0):  # background, in between, foreground fattening
        d = dl.copy()
        d[band] = guess
        out = st.lr_check(d, dr, 1.0)
        assert np.isnan(out[band]).all(), guess
        np.testing.assert_array_equal(out[:, 120:], dl[:, 120:])  # the rest is consistent and kept


def test_sgbm_leaves_the_occluded_band_invalid():
    left, right, dl, _dr = _two_layer_scene(np.random.default_rng(5))
    disp = st.compute_disparity(left, right, st.StereoConfig(num_disparities=32))
    band = (slice(33, 87), slice(110 - 11, 109))
    invalid = np.isnan(disp[band]).mean()
    log.info("occluded band: %.2f invalid", invalid)
    assert invalid > 0.8
    kept = disp[band][np.isfinite(disp[band])]
    assert np.all(np.abs(kept - 8) < 3.0)  # near the square's edge, between the two layers
    fg_d = disp[33:87, 113:167]
    assert np.nanmedian(fg_d) == pytest.approx(20, abs=0.2) and np.isfinite(fg_d).mean() > 0.9
    bg_d = disp[5:25, 40:100]
    assert np.nanmedian(bg_d) == pytest.approx(8, abs=0.2) and np.isfinite(bg_d).mean() > 0.9
    ok = np.isfinite(disp)
    assert np.median(np.abs(disp[ok] - dl[ok])) < 0.1


def _seed_depth_errors(panicle, frames, config):
    fb = panicle.calib.K_left[0, 0] * panicle.calib.baseline
    rel, coverage = [], []
    for fid in frames:
        disp = st.compute_disparity(panicle.load_left(fid), panicle.load_right(fid), config)
        z = st.depth_from_disparity(disp, panicle.calib)
        gt = panicle.load_gt_depth(fid)
        seed = (panicle.load_mask(fid) > 0) & (gt > 0)
        ok = seed & np.isfinite(z)
        rel.append(np.abs(z[ok] - gt[ok]) / gt[ok])
        coverage.append(ok.sum() / seed.sum())
        assert np.allclose(fb / disp[ok], z[ok], rtol=1e-5)
    return np.concatenate(rel), np.array(coverage)


def test_synthetic_pair_recovers_gt_depth(tiny_panicle):
    """SGBM on rendered tiny-tier pairs: median relative depth error on seed pixels < 1 %.

    Measured with the defaults on tiny seeds 0 and 1 (6 panicles, all frames):
    median 0.56 %, p90 2.2 %, seed-pixel coverage 95 % (per panicle >= 92 %).
    """
    frames = tiny_panicle.frame_ids[::5]
    rel, coverage = _seed_depth_errors(tiny_panicle, frames, st.StereoConfig())
    log.info(
        "tiny p000: median rel err %.3f %%, p90 %.3f %%, coverage %s",
        100 * np.median(rel),
        100 * np.percentile(rel, 90),
        np.round(coverage, 3),
    )
    assert np.median(rel) < 0.01
    assert np.percentile(rel, 90) < 0.04
    assert coverage.min() > 0.8


def test_calibrated_range_matches_default(tiny_panicle):
    """A range derived from the working distance gives the same accuracy at ~1/4 the search."""
    gt = tiny_panicle.load_gt_depth(tiny_panicle.frame_ids[0])
    z = gt[gt > 0]
    cfg = st.StereoConfig().for_calibration(tiny_panicle.calib, (0.9 * z.min(), 1.1 * z.max()))
    assert cfg.num_disparities <= 32
    rel, coverage = _seed_depth_errors(tiny_panicle, tiny_panicle.frame_ids[2:3], cfg)
    assert np.median(rel) < 0.01 and coverage.min() > 0.8


# ------------------------------------------------------------------ frame clouds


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


# ------------------------------------------------------------------ precomputed


def test_precomputed_backend_round_trips(tmp_path, tiny_panicle):
    rng = np.random.default_rng(0)
    h, w = tiny_panicle.calib.height, tiny_panicle.calib.width
    disp = rng.uniform(25, 35, size=(h, w)).astype(np.float32)
    disp[:10] = np.nan
    disp[10:20] = -1.0
    disp[20:25] = 0.0
    np.save(tmp_path / "000.npy", disp)
    write_pfm(tmp_path / "001.pfm", np.nan_to_num(disp, nan=np.inf))
    a = load_disparity(tmp_path, "000", (h, w))
    b = load_disparity(tmp_path, "001", (h, w))
    expect = np.where(disp > 0, disp, np.nan)
    np.testing.assert_array_equal(a, expect)
    np.testing.assert_array_equal(b, expect)
    assert read_pfm(tmp_path / "001.pfm").shape == (h, w)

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

    with pytest.raises(ValueError, match=r"007\.npy.*no precomputed disparity for frame 007"):
        load_disparity(tmp_path, "007", (h, w))
    with pytest.raises(ValueError, match=r"000\.npy: disparity is \(240, 320\), expected"):
        load_disparity(tmp_path, "000", (100, 100))
    (tmp_path / "bad.pfm").write_bytes(b"P6\n1 1\n255\n\x00\x00\x00")
    with pytest.raises(ValueError, match=r"bad\.pfm: not a PFM file"):
        load_disparity(tmp_path, "bad", (1, 1))
    with pytest.raises(ValueError, match="needs frame_id"):
        frame_cloud(left, right, tiny_panicle.calib, frame_index=0, config=cfg)
    with pytest.raises(ValueError, match="needs disparity_dir"):
        st.StereoConfig(backend="precomputed")


# ------------------------------------------------------------------ rectification


def test_rectify_is_a_noop_on_a_rectified_rig(tiny_panicle):
    fid = tiny_panicle.frame_ids[0]
    left, right = tiny_panicle.load_left(fid), tiny_panicle.load_right(fid)
    assert st.is_rectified(tiny_panicle.calib)
    out = rectify_pair(left, right, tiny_panicle.calib)
    assert out.left is left or np.array_equal(out.left, left)
    assert np.array_equal(out.right, right)
    assert out.calib is tiny_panicle.calib
    np.testing.assert_array_equal(out.R_orig_rect, np.eye(3))
    assert out.map_left is None


def _rotated_rig() -> Calibration:
    R = cam.rotation_from_rotvec(np.deg2rad([0.8, -2.0, 1.2]))
    T = cam.rigid(R, np.array([0.06, 0.002, -0.003]))
    K_r = cam.make_K(310.0, 310.0, 162.0, 118.0)
    return _calib(fx=300.0, T=T, K_right=K_r)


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


def test_rectify_rotated_rig_puts_points_on_one_row():
    calib = _rotated_rig()
    assert not st.is_rectified(calib)
    rng = np.random.default_rng(1)
    # Well separated 3D points in the left camera frame (a 4 x 3 grid of rays, random
    # depths); a dot is drawn at each one's projection in each image.
    u, v = np.meshgrid(np.linspace(90, 230, 4), np.linspace(60, 180, 3))
    z = rng.uniform(0.5, 0.8, u.size)
    K = calib.K_left
    P = np.column_stack([(u.ravel() - K[0, 2]) / K[0, 0] * z, (v.ravel() - K[1, 2]) / K[1, 1] * z, z])
    uv_l, _ = cam.project(P, calib.K_left)
    uv_r, _ = cam.project(cam.transform(cam.invert(calib.T_left_right), P), calib.K_right)
    left = np.zeros((calib.height, calib.width), dtype=np.uint8)
    right = np.zeros_like(left)
    for img, uv in ((left, uv_l), (right, uv_r)):
        for x, y in uv:
            cv2.circle(img, (int(round(x * 16)), int(round(y * 16))), 3 * 16, 255, -1, cv2.LINE_AA, shift=4)
    out = rectify_pair(left, right, calib)
    assert st.is_rectified(out.calib)
    assert out.R_orig_rect.shape == (3, 3) and rigidity_error(cam.rigid(out.R_orig_rect)) < 1e-9
    # Predicted rectified positions from the returned geometry.
    P_rect = P @ out.R_orig_rect  # X_rect = R.T @ X_orig
    K = out.calib.K_left
    ul, _ = cam.project(P_rect, K)
    ur, _ = cam.project(P_rect - out.calib.T_left_right[:3, 3], K)
    np.testing.assert_allclose(ul[:, 1], ur[:, 1], atol=1e-9)
    for img, uv in ((out.left, ul), (out.right, ur)):
        for x, y in uv:
            if not (8 <= x < calib.width - 8 and 8 <= y < calib.height - 8):
                continue
            xi, yi = int(round(x)), int(round(y))
            win = img[yi - 6 : yi + 7, xi - 6 : xi + 7].astype(np.float64)
            assert win.sum() > 0
            gy, gx = np.mgrid[-6:7, -6:7]
            cy, cx = (win * gy).sum() / win.sum() + yi, (win * gx).sum() / win.sum() + xi
            assert abs(cx - x) < 0.15 and abs(cy - y) < 0.15


def test_frame_cloud_on_rotated_rig_is_in_original_left_frame():
    calib = _rotated_rig()
    rng = np.random.default_rng(2)
    tex = _texture(rng, 1200, 1200, scale=2.5)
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


# ------------------------------------------------------------------ bad input


def test_bad_inputs_raise_clear_errors():
    a = np.zeros((40, 64, 3), dtype=np.uint8)
    with pytest.raises(ValueError, match=r"differ in shape: left \(40, 64, 3\), right \(40, 60, 3\)"):
        st.compute_disparity(a, np.zeros((40, 60, 3), dtype=np.uint8))
    with pytest.raises(ValueError, match="must be uint8"):
        st.compute_disparity(a.astype(np.float32), a.astype(np.float32))
    with pytest.raises(ValueError, match="gray or"):
        st.compute_disparity(np.zeros((4, 4, 4), np.uint8), np.zeros((4, 4, 4), np.uint8))
    zero = _calib(T=np.eye(4))
    with pytest.raises(ValueError, match="zero baseline"):
        st.depth_from_disparity(np.ones((2, 2)), zero)
    with pytest.raises(ValueError, match="zero baseline"):
        st.disparity_range(zero, 0.1, 1.0)
    with pytest.raises(ValueError, match="multiple of 16"):
        st.StereoConfig(num_disparities=20)
    with pytest.raises(ValueError, match="backend must be one of"):
        st.StereoConfig(backend="raft")
    with pytest.raises(ValueError, match="mode must be one of"):
        st.StereoConfig(mode="fast")
    calib = _calib(w=64, h=40)
    with pytest.raises(ValueError, match=r"64x40 \(w x h\)|is 64x40"):
        frame_cloud(np.zeros((30, 64), np.uint8), np.zeros((30, 64), np.uint8), calib, frame_index=0)
    with pytest.raises(ValueError, match="mask is"):
        frame_cloud(a[..., 0], a[..., 0], calib, frame_index=0, mask=np.zeros((4, 4), np.int32))
    with pytest.raises(ValueError, match="scores but no mask"):
        frame_cloud(a[..., 0], a[..., 0], calib, frame_index=0, scores={1: 1.0})
    with pytest.raises(ValueError, match="no calibration to turn depth_range_m"):
        st.compute_disparity(a, a, st.StereoConfig(depth_range_m=(0.1, 1.0)))
    with pytest.raises(ValueError, match="needs a rectified calibration"):
        st.depth_from_disparity(np.ones((2, 2)), _rotated_rig())


def test_disparity_range_of_a_rotated_rig_uses_the_rectified_geometry():
    calib = _rotated_rig()
    rc = rectified_calibration(calib)
    assert st.is_rectified(rc) and rc.baseline == pytest.approx(calib.baseline, rel=1e-9)
    lo, n = st.disparity_range(calib, 0.5, 0.8)
    assert lo == int(np.floor(rc.K_left[0, 0] * rc.baseline / 0.8)) - 4
    assert rectified_calibration(_calib()) is not None and st.is_rectified(_calib())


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
    with pytest.raises(ValueError, match="roi_margin_px"):
        st.StereoConfig(roi_margin_px=-1)
