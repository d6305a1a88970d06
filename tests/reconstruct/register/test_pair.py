"""Tests of reconstruct.register.pair: the correction an edge's measurement makes to its initial guess."""

from __future__ import annotations

import numpy as np
import pytest

from reconstruct import camera as cam
from reconstruct import register as reg


def test_icp_correction_gate_measures_motion_at_the_cloud():
    pts = np.array([[0.0, 0.0, 0.1], [0.01, 0.0, 0.1], [0.0, 0.01, 0.1]])
    c = pts.mean(axis=0)
    # A rotation about the cloud's centroid moves the centroid by nothing.
    T = cam.rigid(None, c) @ cam.small_transform([0.0, 0.0, 0.1], [0, 0, 0]) @ cam.rigid(None, -c)
    dt, dr = reg.correction(np.eye(4), T, pts)
    assert dt == pytest.approx(0.0, abs=1e-12) and dr == pytest.approx(0.1)
