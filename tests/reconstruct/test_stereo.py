"""Tests of reconstruct.stereo: disparity by SGBM, its left-right check, depth, disparity ranges."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from reconstruct import stereo as st
from reconstruct.rectify import rectified_calibration

log = logging.getLogger(__name__)


# ------------------------------------------------------------------ closed forms


def test_depth_from_disparity_closed_form(make_calib):
    calib = make_calib(fx=500.0, b=0.1)  # fx * b = 50 px m
    d = np.array([[50.0, 25.0, 0.0], [-3.0, np.nan, 100.0]], dtype=np.float32)
    z = st.depth_from_disparity(d, calib)
    assert z.dtype == np.float32
    np.testing.assert_allclose(z[0, :2], [1.0, 2.0], rtol=1e-6)
    assert np.isnan(z[0, 2]) and np.isnan(z[1, 0]) and np.isnan(z[1, 1])
    assert z[1, 2] == pytest.approx(0.5)


def test_disparity_range_from_calibration(make_calib):
    calib = make_calib(fx=100.0, b=0.02)  # fx * b = 2 px m
    lo, n = st.disparity_range(calib, 0.05, 0.1)  # d in [20, 40], +-4 px margin
    assert lo == 16 and n == 32 and n % 16 == 0
    cfg = st.StereoConfig().for_calibration(calib, (0.05, 0.1))
    assert (cfg.min_disparity, cfg.num_disparities, cfg.max_depth_m) == (16, 32, 0.1)
    with pytest.raises(ValueError, match="z_near < z_far"):
        st.disparity_range(calib, 0.1, 0.05)


# ------------------------------------------------------------------ matching


def test_known_integer_shift_is_recovered(smooth_texture):
    rng = np.random.default_rng(3)
    h, w, d = 120, 200, 12
    wide = smooth_texture(rng, h, w + d)
    left = wide[:, :w]  # left x shows wide x ...
    right = wide[:, d:]  # ... which the right image shows at x - d
    disp = st.compute_disparity(left, right, st.StereoConfig(num_disparities=32))
    assert disp.shape == (h, w) and disp.dtype == np.float32
    inner = disp[5:-5, d + 5 : -5]
    valid = np.isfinite(inner)
    assert valid.mean() > 0.95
    assert np.median(np.abs(inner[valid] - d)) < 0.1
    assert np.mean(np.abs(inner[valid] - d) < 0.5) > 0.97


def test_negative_min_disparity_shift(smooth_texture):
    """The searched range may start below zero (min_disparity < 0)."""
    rng = np.random.default_rng(4)
    h, w, d = 80, 160, 3
    wide = smooth_texture(rng, h, w + d)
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


def _two_layer_scene(smooth_texture, rng, h=120, w=240, d_bg=8, d_fg=20, box=(110, 170, 30, 90)):
    """Textured background at ``d_bg`` px behind a textured square at ``d_fg`` px.

    ``smooth_texture``: the fixture.  Returns ``(left, right, true left disparity, true right
    disparity)``; the ``d_fg - d_bg`` columns left of the square are seen by the left camera only.
    """
    x0, x1, y0, y1 = box
    bg = smooth_texture(rng, h, w + 64)  # background at left column x: bg[:, x + 32]
    fg = smooth_texture(rng, h, w + 64, scale=1.5)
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


def test_lr_check_rejects_any_guess_in_an_occluded_band(smooth_texture):
    """Whatever a matcher guesses where the right camera cannot see, the right view disagrees."""
    _l, _r, dl, dr = _two_layer_scene(smooth_texture, np.random.default_rng(5))
    band = (slice(30, 90), slice(110 - 12, 110))
    for guess in (8.0, 14.0, 20.0):  # background, in between, foreground fattening
        d = dl.copy()
        d[band] = guess
        out = st.lr_check(d, dr, 1.0)
        assert np.isnan(out[band]).all(), guess
        np.testing.assert_array_equal(out[:, 120:], dl[:, 120:])  # the rest is consistent and kept


def test_sgbm_leaves_the_occluded_band_invalid(smooth_texture):
    left, right, dl, _dr = _two_layer_scene(smooth_texture, np.random.default_rng(5))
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


# ------------------------------------------------------------------ matching where the panicle is


def _object_on_black(smooth_texture, rng, h=96, w=320, d=52, cols=(180, 240), rows=(30, 70)):
    """A textured patch at disparity ``d`` px on a black background (the flash-lit scene).

    Returns ``(left, right)`` grey uint8: the patch covers left ``cols`` x ``rows`` and right
    ``cols - d``.
    """
    tex = smooth_texture(rng, rows[1] - rows[0], cols[1] - cols[0])
    left = np.zeros((h, w), np.uint8)
    right = np.zeros((h, w), np.uint8)
    left[rows[0] : rows[1], cols[0] : cols[1]] = tex
    right[rows[0] : rows[1], cols[0] - d : cols[1] - d] = tex
    return left, right


def test_roi_closed_form():
    """Rows and left columns: the left bright box grown by the margin; right columns: the right bright
    box grown alike, cut to ``[x0 - max_disparity + 1, x1 - min_disparity)``."""
    cfg = st.StereoConfig(min_disparity=10, num_disparities=32, roi_margin_px=5)  # max disparity 42
    bl = np.zeros((60, 200), bool)
    br = np.zeros((60, 200), bool)
    bl[20:40, 100:150] = True
    br[20:40, 70:120] = True
    r = st.roi(bl, br, cfg)
    assert r.rows == (15, 45) and r.left_cols == (95, 155) and r.right_cols == (65, 125)
    assert st.roi(bl, None, cfg).right_cols == (95 - 42 + 1, 155 - 10)  # what the box can reach
    far = np.zeros_like(br)
    far[20:40, 160:190] = True  # right of every column the box's matches reach (< 145)
    assert st.roi(bl, far, cfg).right_cols is None
    assert st.roi(bl, np.zeros_like(br), cfg).right_cols is None
    assert st.roi(np.zeros_like(bl), br, cfg) is None
    corner = np.zeros_like(bl)
    corner[0:3, 0:4] = True  # the margin is cut at the image border ...
    r = st.roi(corner, corner, cfg)
    assert r.rows == (0, 8) and r.left_cols == (0, 9)
    assert r.right_cols is None  # ... and no column x < 9 has a match x - d >= 0 for d >= 10
    edge, right = np.zeros_like(bl), np.zeros_like(br)
    edge[50:60, 190:200] = True
    right[50:60, 150:170] = True
    r = st.roi(edge, right, cfg)
    assert r.rows == (45, 60) and r.left_cols == (185, 200) and r.right_cols == (145, 175)


def test_bright_pixels_is_the_max_over_channels():
    rng = np.random.default_rng(7)
    img = rng.integers(0, 40, size=(30, 50, 3), dtype=np.uint8)
    np.testing.assert_array_equal(st.bright_pixels(img, 25), img.max(axis=2) >= 25)
    np.testing.assert_array_equal(st.bright_pixels(img[..., 1], 25), img[..., 1] >= 25)


def test_match_columns_is_sgbm_of_the_hand_cut_window(smooth_texture):
    """A window's disparity is OpenCV's SGBM of exactly the columns it needs: reference columns
    [x0 - n, x1), target columns ``min_disparity`` further left (the search [0, n) shifted)."""
    import cv2

    left, right = _object_on_black(smooth_texture, np.random.default_rng(8))
    cfg = st.StereoConfig(min_disparity=40, num_disparities=32)
    matcher = st.sgbm_matcher(cfg, 1)
    x0, x1 = 170, 250
    got = st.match_columns(matcher, left, right, (x0, x1), 40, 32)
    raw = cv2.StereoSGBM.create(**_matcher_args(cfg)).compute(
        np.ascontiguousarray(left[:, x0 - 32 : x1]), np.ascontiguousarray(right[:, x0 - 32 - 40 : x1 - 40])
    )[:, 32:]
    want = np.where(raw < 0, np.nan, raw / 16.0 + 40).astype(np.float32)
    np.testing.assert_array_equal(got, want)
    inner = got[35:65, 185 - x0 : 235 - x0]  # the patch, left columns [180, 240)
    assert np.isfinite(inner).mean() > 0.95 and np.nanmedian(np.abs(inner - 52)) < 0.1


def _matcher_args(cfg):
    """The keyword arguments :func:`reconstruct.stereo.sgbm_matcher` gives OpenCV for grey images."""
    import cv2

    area = cfg.block_size**2
    return dict(
        minDisparity=0,
        numDisparities=cfg.num_disparities,
        blockSize=cfg.block_size,
        P1=cfg.p1_per_block_pixel * area,
        P2=cfg.p2_per_block_pixel * area,
        disp12MaxDiff=-1,
        preFilterCap=cfg.pre_filter_cap,
        uniquenessRatio=cfg.uniqueness_ratio,
        speckleWindowSize=cfg.speckle_window_size,
        speckleRange=cfg.speckle_range_px,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )


def test_mirrored_window_gives_the_right_images_disparity(smooth_texture):
    """Right column x matches left column x + d: the patch, at right columns [128, 188), reads d = 52."""
    left, right = _object_on_black(smooth_texture, np.random.default_rng(9))
    w = left.shape[1]
    matcher = st.sgbm_matcher(st.StereoConfig(min_disparity=40, num_disparities=32), 1)
    a, b = 120, 196
    dr = st.match_columns(matcher, right, left, (w - b, w - a), 40, 32, mirrored=True)[:, ::-1]
    assert dr.shape == (left.shape[0], b - a)
    inner = dr[35:65, 133 - a : 183 - a]
    assert np.isfinite(inner).mean() > 0.95 and np.nanmedian(np.abs(inner - 52)) < 0.1


def test_roi_disparity_equals_whole_image_sgbm_on_the_object(smooth_texture):
    """On a textured object on black, matching in the region gives the whole image's disparities on
    the object (and the true one), and nothing off the region."""
    left, right = _object_on_black(smooth_texture, np.random.default_rng(10))
    cfg = st.StereoConfig(min_disparity=40, num_disparities=32, min_intensity=12, roi_margin_px=16)
    bright = st.bright_pixels(left, cfg.min_intensity)
    roi = st.disparity_in_roi(left, right, cfg, bright)
    full = st.compute_disparity(left, right, cfg)
    obj = bright.copy()
    obj[:, :185] = obj[:, 235:] = False  # the patch's borders are depth edges against the black
    both = np.isfinite(roi) & np.isfinite(full) & obj
    assert both.sum() >= 0.95 * obj.sum()
    np.testing.assert_array_equal(roi[both], full[both])
    assert np.nanmedian(np.abs(roi[obj] - 52)) < 0.1
    region = st.roi(bright, st.bright_pixels(right, cfg.min_intensity), cfg)
    outside = np.ones_like(bright)
    outside[slice(*region.rows), slice(*region.left_cols)] = False
    assert np.isnan(roi[outside]).all()


def test_roi_of_a_bright_frame_is_the_whole_image(smooth_texture):
    """Where every pixel can give a point the region is the image and the disparity compute_disparity's."""
    rng = np.random.default_rng(11)
    wide = smooth_texture(rng, 64, 180 + 12)
    left, right = wide[:, :180], wide[:, 12:]
    cfg = st.StereoConfig(num_disparities=32, min_intensity=1)
    bright = st.bright_pixels(left, 1)
    assert bright.all()
    r = st.roi(bright, st.bright_pixels(right, 1), cfg)
    assert r == st.Roi((0, 64), (0, 180), (0, 180))
    np.testing.assert_array_equal(
        st.disparity_in_roi(left, right, cfg, bright), st.compute_disparity(left, right, cfg)
    )


# ------------------------------------------------------------------ bad input


def test_bad_inputs_raise_clear_errors(make_calib, rotated_rig):
    a = np.zeros((40, 64, 3), dtype=np.uint8)
    with pytest.raises(ValueError, match=r"differ in shape: left \(40, 64, 3\), right \(40, 60, 3\)"):
        st.compute_disparity(a, np.zeros((40, 60, 3), dtype=np.uint8))
    with pytest.raises(ValueError, match="must be uint8"):
        st.compute_disparity(a.astype(np.float32), a.astype(np.float32))
    with pytest.raises(ValueError, match="gray or"):
        st.compute_disparity(np.zeros((4, 4, 4), np.uint8), np.zeros((4, 4, 4), np.uint8))
    zero = make_calib(T=np.eye(4))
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
    with pytest.raises(ValueError, match="no calibration to turn depth_range_m"):
        st.compute_disparity(a, a, st.StereoConfig(depth_range_m=(0.1, 1.0)))
    with pytest.raises(ValueError, match="needs a rectified calibration"):
        st.depth_from_disparity(np.ones((2, 2)), rotated_rig)
    with pytest.raises(ValueError, match="needs disparity_dir"):
        st.StereoConfig(backend="precomputed")
    with pytest.raises(ValueError, match="roi_margin_px"):
        st.StereoConfig(roi_margin_px=-1)


def test_disparity_range_of_a_rotated_rig_uses_the_rectified_geometry(make_calib, rotated_rig):
    calib = rotated_rig
    rc = rectified_calibration(calib)
    assert st.is_rectified(rc) and rc.baseline == pytest.approx(calib.baseline, rel=1e-9)
    lo, n = st.disparity_range(calib, 0.5, 0.8)
    assert lo == int(np.floor(rc.K_left[0, 0] * rc.baseline / 0.8)) - 4
    assert rectified_calibration(make_calib()) is not None and st.is_rectified(make_calib())
