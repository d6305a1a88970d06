"""Fixtures shared by the tests of the reconstruct stages: stereo rigs, textures, camera rings."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage as ndi

from reconstruct import camera as cam
from reconstruct.io import Calibration, write_pfm


@pytest.fixture
def make_calib():
    """``make_calib(fx=300, w=320, h=240, b=0.06, T=None, K_right=None)``: a stereo rig.

    Both cameras share a centred K (unless ``K_right``); the right camera sits ``b`` metres along
    the left camera's x axis (rectified), or at ``T`` (T_left_right) when given.
    """

    def make(fx=300.0, w=320, h=240, b=0.06, T=None, K_right=None) -> Calibration:
        K = cam.make_K(fx, fx, (w - 1) / 2.0, (h - 1) / 2.0)
        if T is None:
            T = cam.rigid(None, np.array([b, 0.0, 0.0]))
        right = K if K_right is None else K_right
        return Calibration(width=w, height=h, K_left=K, K_right=right, T_left_right=T)

    return make


@pytest.fixture
def rotated_rig(make_calib) -> Calibration:
    """A rig that needs rectifying: the right camera rotated by about 2 degrees, off the baseline in y
    and z, with its own K."""
    R = cam.rotation_from_rotvec(np.deg2rad([0.8, -2.0, 1.2]))
    T = cam.rigid(R, np.array([0.06, 0.002, -0.003]))
    K_r = cam.make_K(310.0, 310.0, 162.0, 118.0)
    return make_calib(fx=300.0, T=T, K_right=K_r)


@pytest.fixture
def smooth_texture():
    """``smooth_texture(rng, h, w, scale=2.0)``: smooth random texture, uint8 (h, w), white noise
    blurred by ``scale`` px."""

    def make(rng, h, w, scale=2.0) -> np.ndarray:
        t = ndi.gaussian_filter(rng.normal(size=(h, w)), scale)
        t = (t - t.min()) / (t.max() - t.min())
        return np.clip(20 + 215 * t, 0, 255).astype(np.uint8)

    return make


@pytest.fixture
def ring_poses():
    """``ring_poses(n, radius=0.1, z=0.0, phase=0.0)``: (n, 4, 4) cameras on a horizontal ring at
    height ``z``, looking at the origin."""

    def make(n, radius=0.1, z=0.0, phase=0.0) -> np.ndarray:
        poses = []
        for k in range(n):
            a = 2 * np.pi * k / n + phase
            poses.append(
                cam.look_at(np.array([radius * np.cos(a), radius * np.sin(a), z]), np.array([0.0, 0.0, 0.0]))
            )
        return np.stack(poses)

    return make


@pytest.fixture
def precomputed_disparity(tmp_path, tiny_panicle) -> np.ndarray:
    """A random (h, w) float32 disparity of tiny p000's size, 25-35 px, whose first 25 rows are
    invalid (NaN, -1, 0); written to ``tmp_path`` as ``000.npy`` and as ``001.pfm`` (NaN as inf)."""
    rng = np.random.default_rng(0)
    h, w = tiny_panicle.calib.height, tiny_panicle.calib.width
    disp = rng.uniform(25, 35, size=(h, w)).astype(np.float32)
    disp[:10] = np.nan
    disp[10:20] = -1.0
    disp[20:25] = 0.0
    np.save(tmp_path / "000.npy", disp)
    write_pfm(tmp_path / "001.pfm", np.nan_to_num(disp, nan=np.inf))
    return disp
