"""Fixtures of the registration tests: synthetic seeds and the surfaces a camera sees of them."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture
def seed_cylinder():
    """``seed_cylinder(rng, n_seeds=120, radius=0.009, height=0.03)``: (n_seeds, 3) seed centres scattered
    on a cylinder surface (axis z), world frame, metres."""

    def make(rng, n_seeds=120, radius=0.009, height=0.03) -> np.ndarray:
        phi = rng.uniform(0, 2 * np.pi, n_seeds)
        z = rng.uniform(-height / 2, height / 2, n_seeds)
        return np.stack([radius * np.cos(phi), radius * np.sin(phi), z], axis=1)

    return make


@pytest.fixture
def sphere_surface_points():
    """``sphere_surface_points(rng, centres, radius, n_per, eye)``: points on the spheres' surfaces that
    face ``eye`` (what a depth camera at ``eye`` sees, roughly), ``n_per`` drawn per sphere."""

    def make(rng, centres, radius, n_per, eye) -> np.ndarray:
        d = rng.normal(size=(len(centres), n_per, 3))
        d /= np.linalg.norm(d, axis=2, keepdims=True)
        pts = centres[:, None, :] + radius * d
        facing = np.einsum("snk,snk->sn", d, eye - pts) > 0
        return pts[facing]

    return make
