"""Hidden-seed completion of a count (`reconstruct.count.estimate_total`) and the camera-ring axis.

The references are closed-form geometry: seeds on concentric cylindrical
lattice layers (counted directly), cameras on rings about a known axis.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest

from reconstruct.camera import look_at, ring_axis, rotation_from_rotvec
from reconstruct.count import TotalConfig, estimate_total


def layered_cylinder(R: float, H: float, d: float, rng: np.random.Generator):
    """Seed centres on concentric cylinders d apart (spacing d on each), and points on the outer
    seeds' surface.

    Returns (all centres, outer-layer centres, surface points)."""
    layers = []
    k = 0
    while R - k * d >= d:
        r = R - k * d
        n_phi = int(2 * np.pi * r / d)
        phi = (np.arange(n_phi) + 0.5 * (k % 2)) * 2 * np.pi / n_phi
        z = np.arange(int(H / d)) * d
        P, Z = np.meshgrid(phi, z)
        layers.append(np.stack([r * np.cos(P.ravel()), r * np.sin(P.ravel()), Z.ravel()], axis=1))
        k += 1
    n = 200_000
    phi = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(0, layers[0][:, 2].max(), n)
    rad = R + 0.5 * d * rng.uniform(0.6, 1.0, n)
    surface = np.stack([rad * np.cos(phi), rad * np.sin(phi), z], axis=1)
    return np.concatenate(layers), layers[0], surface


@pytest.mark.parametrize("layers_deep", [3, 6, 10])
def test_total_of_layered_cylinder_matches_lattice_count(layers_deep):
    rng = np.random.default_rng(layers_deep)
    d = 0.003
    allc, outer, surface = layered_cylinder(layers_deep * d, 0.06, d, rng)
    est = estimate_total(outer, surface, [0, 0, 0.03], [0, 0, 1])
    assert est.visible == len(outer)
    assert est.spacing_m == pytest.approx(d, rel=0.02)
    assert est.total == pytest.approx(len(allc), rel=0.03)
    # the completion only ever adds seeds, more the deeper the panicle
    assert est.factor > 1.0


def test_total_is_invariant_to_a_rigid_motion_of_the_scene():
    rng = np.random.default_rng(1)
    d = 0.003
    allc, outer, surface = layered_cylinder(5 * d, 0.05, d, rng)
    R = rotation_from_rotvec(np.array([0.3, -0.5, 0.9]))
    t = np.array([0.1, -0.2, 0.05])
    a = estimate_total(outer, surface, [0, 0, 0], [0, 0, 1])
    b = estimate_total(outer @ R.T + t, surface @ R.T + t, t, R @ [0, 0, 1])
    # the sector boundaries move with the frame, so only approximately equal
    assert b.total == pytest.approx(a.total, rel=0.03)


def test_total_with_too_few_sites_is_the_visible_count(caplog):
    with caplog.at_level(logging.WARNING):
        est = estimate_total(
            np.zeros((3, 3)) + [[0, 0, 0], [1, 0, 0], [2, 0, 0]], np.ones((10, 3)), [0, 0, 0], [0, 0, 1]
        )
    assert est.total == 3 and est.factor == 1.0 and est.note
    assert "visible count" in caplog.text


def test_total_of_an_envelope_thinner_than_one_seed_is_the_visible_count(caplog):
    # one file of seeds along the axis, 3 mm apart, their surface within 1 mm of it: no room for a hidden seed
    rng = np.random.default_rng(2)
    d = 0.003
    sites = np.stack([np.zeros(12), np.zeros(12), np.arange(12) * d], axis=1)
    phi, rho = rng.uniform(0, 2 * np.pi, 5000), rng.uniform(0, 0.001, 5000)
    surface = np.stack([rho * np.cos(phi), rho * np.sin(phi), rng.uniform(0, 11 * d, 5000)], axis=1)
    with caplog.at_level(logging.WARNING):
        est = estimate_total(sites, surface, [0, 0, 0], [0, 0, 1])
    assert est.total == 12 and est.factor == 1.0 and "thinner than one seed" in est.note
    assert "thinner than one seed" in caplog.text


def test_total_rejects_bad_axis_and_config():
    with pytest.raises(ValueError, match="axis"):
        estimate_total(np.zeros((10, 3)), np.zeros((10, 3)), [0, 0, np.nan], [0, 0, 1])
    with pytest.raises(ValueError, match="axis"):
        estimate_total(np.zeros((10, 3)), np.zeros((10, 3)), [0, 0, 0], [0, 0, 0])
    with pytest.raises(ValueError, match="sectors"):
        TotalConfig(sectors=0)
    with pytest.raises(ValueError, match="envelope_percentile"):
        TotalConfig(envelope_percentile=0)


def _double_ring(axis_point, axis_dir, n=24, radius=0.2, dz=0.04):
    a = np.asarray(axis_dir, float) / np.linalg.norm(axis_dir)
    e1 = np.cross(a, [1.0, 0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    poses = []
    for h in (-dz / 2, dz / 2):
        for k in range(n):
            phi = 2 * np.pi * k / n
            eye = axis_point + radius * (np.cos(phi) * e1 + np.sin(phi) * e2) + h * a
            poses.append(look_at(eye, axis_point + h * a, up=a))
    return np.stack(poses)


@pytest.mark.parametrize("axis_dir", [[0, 0, 1], [0.2, -0.1, 1.0], [1.0, 0.3, 0.2]])
def test_ring_axis_recovers_the_axis(axis_dir):
    c = np.array([0.01, -0.02, 0.3])
    point, direction = ring_axis(_double_ring(c, axis_dir))
    a = np.asarray(axis_dir, float) / np.linalg.norm(axis_dir)
    np.testing.assert_allclose(direction, a, atol=1e-9)
    # the point lies on the axis
    off = (point - c) - ((point - c) @ a) * a
    assert np.linalg.norm(off) < 1e-9


def test_ring_axis_of_an_arc_uses_the_up_vector():
    poses = _double_ring(np.zeros(3), [0, 0, 1], n=24)[:3]  # three cameras: nearly collinear arc
    _, direction = ring_axis(poses[:2])
    np.testing.assert_allclose(direction, [0, 0, 1], atol=1e-9)
