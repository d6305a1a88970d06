"""Tests of reconstruct.register.icp: point-to-plane ICP recovers a known motion of a seed cloud."""

from __future__ import annotations

import numpy as np

from reconstruct import camera as cam
from reconstruct import register as reg

SEED_R = 0.00165


def _motion_error(T, G):
    dt, dr = cam.pose_difference(T, G)
    return dt, np.degrees(dr)


def test_icp_recovers_known_small_motion_of_seed_cloud(seed_cylinder, sphere_surface_points):
    rng = np.random.default_rng(2)
    centres = seed_cylinder(rng, 120)
    eye = np.array([0.06, 0.0, 0.0])
    T_cam = cam.look_at(eye, np.zeros(3))
    # Two independent samplings of the same visible seed surfaces.
    a_w = sphere_surface_points(rng, centres, SEED_R, 600, eye)
    b_w = sphere_surface_points(rng, centres, SEED_R, 600, eye)
    G = cam.small_transform(
        np.deg2rad(0.5) * np.array([0.3, -0.8, 0.52]) / np.linalg.norm([0.3, -0.8, 0.52]),
        np.array([0.0006, -0.0005, 0.0006]),
    )  # ~1 mm, 0.5 deg
    dst = cam.transform(cam.invert(T_cam), b_w)  # target camera frame
    src = cam.transform(
        cam.invert(G), cam.transform(cam.invert(T_cam), a_w)
    )  # source frame = target moved by G
    start = _motion_error(np.eye(4), G)
    assert start[0] > 0.0009 and start[1] > 0.49
    res = reg.pairwise_icp(src, dst, np.eye(4), reg.RegisterConfig())
    dt, dr = _motion_error(res.T, G)
    assert dt < 0.05e-3 and dr < 0.02
    assert res.fitness > 0.3  # inliers within the final 0.25 mm of two independent samplings
    assert res.information.shape == (6, 6) and np.all(np.linalg.eigvalsh(res.information) > 0)
