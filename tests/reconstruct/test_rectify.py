"""Tests of reconstruct.rectify: a rectified rig is left alone, a rotated one is rectified exactly."""

from __future__ import annotations

import cv2
import numpy as np

from reconstruct import camera as cam
from reconstruct.check import rigidity_error
from reconstruct.rectify import is_rectified, rectify_pair


def test_rectify_is_a_noop_on_a_rectified_rig(tiny_panicle):
    fid = tiny_panicle.frame_ids[0]
    left, right = tiny_panicle.load_left(fid), tiny_panicle.load_right(fid)
    assert is_rectified(tiny_panicle.calib)
    out = rectify_pair(left, right, tiny_panicle.calib)
    assert out.left is left or np.array_equal(out.left, left)
    assert np.array_equal(out.right, right)
    assert out.calib is tiny_panicle.calib
    np.testing.assert_array_equal(out.R_orig_rect, np.eye(3))
    assert out.map_left is None


def test_rectify_rotated_rig_puts_points_on_one_row(rotated_rig):
    calib = rotated_rig
    assert not is_rectified(calib)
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
    assert is_rectified(out.calib)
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
