"""Tests of reconstruct.camera: the scene centre of a ring of cameras and its depth range."""

from __future__ import annotations

import numpy as np
import pytest

from reconstruct.camera import depth_range, look_at, optical_axes_point


def test_optical_axes_point_closed_form():
    target = np.array([0.01, -0.02, 0.3])
    poses = np.stack(
        [look_at(target + 0.2 * np.array([np.cos(a), np.sin(a), 0.1]), target) for a in np.linspace(0, 6, 7)]
    )
    np.testing.assert_allclose(optical_axes_point(poses), target, atol=1e-9)
    lo, hi = depth_range(poses, rel_margin=0.0)
    assert lo == pytest.approx(np.linalg.norm(0.2 * np.array([1, 0, 0.1])), rel=1e-9) == hi
