"""Tests of reconstruct.register.shift: the seed-mask IoU shift search recovers known shifts."""

from __future__ import annotations

import numpy as np
import pytest

from reconstruct import camera as cam
from reconstruct import register as reg

SEED_R = 0.00165


def test_mask_shift_finds_known_pixel_shift():
    rng = np.random.default_rng(0)
    a = np.zeros((90, 120), bool)
    for _ in range(40):  # random seed-like discs
        cy, cx, r = rng.integers(15, 75), rng.integers(15, 105), rng.integers(3, 7)
        yy, xx = np.ogrid[:90, :120]
        a |= (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r
    du, dv = 7, -4
    b = np.zeros_like(a)
    b[max(dv, 0) : 90 + min(dv, 0), max(du, 0) : 120 + min(du, 0)] = a[
        max(-dv, 0) : 90 - max(dv, 0), max(-du, 0) : 120 - max(du, 0)
    ]
    res = reg.mask_shift(a, b, radius=10)
    assert (res.du, res.dv) == (du, dv)
    assert res.iou_after > 0.95 > res.iou_before
    # Out of range: the best shift within a radius of 3 is not the true one.
    assert reg.mask_shift(a, b, radius=3).iou_after < res.iou_after


def test_shift_search_recovers_lateral_prior_offset(seed_cylinder, sphere_surface_points):
    rng = np.random.default_rng(1)
    centres = seed_cylinder(rng, 150)
    K = cam.make_K(250.0, 250.0, 159.5, 119.5)
    T_i = cam.look_at(np.array([0.06, 0.0, 0.0]), np.zeros(3))
    T_j = cam.look_at(np.array([0.06 * np.cos(0.4), 0.06 * np.sin(0.4), 0.0]), np.zeros(3))
    frames = []
    T_v = cam.average_pose(T_i, T_j)
    offset = T_v[:3, :3] @ np.array([0.0013, -0.0009, 0.0])  # lateral in the virtual image plane
    for T_true, T_prior in ((T_i, T_i), (T_j, cam.rigid(None, offset) @ T_j)):
        pts_w = sphere_surface_points(rng, centres, SEED_R, 400, T_true[:3, 3])
        pts_c = cam.transform(cam.invert(T_true), pts_w)
        frames.append(
            reg.make_frame(pts_c, np.ones(len(pts_c), int), np.ones(len(pts_c)), K, 320, 240, T_prior)
        )
    res = reg.shift_search(frames[0], frames[1], reg.RegisterConfig())
    px = res.pixel_m  # metres per virtual pixel at the seeds' depth
    assert res.du == pytest.approx(0.0013 / px, abs=1.0)
    assert res.dv == pytest.approx(-0.0009 / px, abs=1.0)
    assert res.iou_after > res.iou_before
    np.testing.assert_allclose(res.T_correction[:3, 3], -offset, atol=1.0 * px)
    np.testing.assert_allclose(res.T_correction[:3, :3], np.eye(3))
