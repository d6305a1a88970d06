"""Tests of reconstruct.register.frames: a frame's arrays are checked; a depth image becomes a frame."""

from __future__ import annotations

import numpy as np
import pytest

from reconstruct import camera as cam
from reconstruct import register as reg


def test_make_frame_validation_messages():
    K = cam.make_K(100, 100, 50, 40)
    with pytest.raises(ValueError, match=r"f007: points must be \(n, 3\) float; got shape \(5, 4\)"):
        reg.make_frame(np.zeros((5, 4)), np.zeros(5, int), np.zeros(5), K, 100, 80, np.eye(4), name="f007")
    with pytest.raises(ValueError, match=r"instance must be \(n,\) = \(5,\) integers"):
        reg.make_frame(np.zeros((5, 3)), np.zeros(5), np.zeros(5), K, 100, 80, np.eye(4))
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(ValueError, match="T_prior must be a rigid"):
        reg.make_frame(np.zeros((5, 3)), np.zeros(5, int), np.zeros(5), K, 100, 80, bad)
    with pytest.raises(
        ValueError, match=r"pixels must be \(n, 2\) = \(5, 2\) integer \(row, col\); got shape \(5, 3\)"
    ):
        reg.make_frame(
            np.zeros((5, 3)),
            np.zeros(5, int),
            np.zeros(5),
            K,
            100,
            80,
            np.eye(4),
            pixels=np.zeros((5, 3), int),
        )


def test_frame_from_depth_keeps_confident_seed_points_only():
    K = cam.make_K(100, 100, 1.5, 1.5)
    depth = np.full((4, 4), 0.05, np.float32)
    depth[0, 0] = 0.0
    mask = np.zeros((4, 4), np.int64)
    mask[1, 1] = 3
    mask[2, 2] = 4
    f = reg.frame_from_depth(depth, mask, {3: 0.9, 4: 0.2}, K, np.eye(4))
    assert len(f.points) == 15
    seeds = f.seed_points(0.5)
    assert seeds.shape == (1, 3)
    assert f.pixels.shape == (15, 2) and tuple(f.pixels[0]) == (0, 1)  # (row, col) of each point
    np.testing.assert_allclose(seeds[0], [(1 - 1.5) / 100 * 0.05, (1 - 1.5) / 100 * 0.05, 0.05])
