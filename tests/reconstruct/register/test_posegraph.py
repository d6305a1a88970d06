"""Tests of reconstruct.register.posegraph: the pose graph, chained odometry and the prior edges."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from reconstruct import camera as cam
from reconstruct import register as reg
from reconstruct.evaluate import pose_errors


def _rel(P_i, P_j):
    """Relative transform mapping frame i's camera frame into frame j's."""
    return cam.invert(P_j) @ P_i


def _ring_constraints(truth, noise_t=0.0, noise_r=0.0, rng=None, loops=((0, -1),)):
    n = len(truth)
    out = []
    for k in range(n - 1):
        T = _rel(truth[k], truth[k + 1])
        if noise_t or noise_r:
            T = cam.small_transform(rng.normal(0, noise_r, 3), rng.normal(0, noise_t, 3)) @ T
        out.append(reg.Constraint(k, k + 1, T, np.eye(6) * 1e4, False))
    for i, j in loops:
        j = j % n
        out.append(reg.Constraint(i, j, _rel(truth[i], truth[j]), np.eye(6) * 1e4, True))
    return out


def test_pose_graph_returns_truth_on_noise_free_ring(ring_poses):
    truth = ring_poses(12)
    rng = np.random.default_rng(4)
    init = truth.copy()
    for k in range(1, 12):
        init[k] = cam.small_transform(rng.normal(0, 0.01, 3), rng.normal(0, 0.003, 3)) @ truth[k]
    cons = _ring_constraints(truth, loops=((0, 11), (0, 6), (3, 9)))
    # A wrong loop closure (5 mm off): uncertain, so the line process prunes it.
    cons.append(
        reg.Constraint(
            2, 8, cam.rigid(None, [0.005, 0.0, 0.0]) @ _rel(truth[2], truth[8]), np.eye(6) * 1e4, True
        )
    )
    res = reg.optimize_pose_graph(init, cons, max_correspondence_distance=0.0007)
    assert res.kept == (True,) * (len(cons) - 1) + (False,)
    for P, T in zip(res.poses, truth):
        dt, dr = cam.pose_difference(P, T)
        assert dt < 5e-6 and dr < 5e-5  # micrometres: Open3D re-optimises after pruning, to its own tolerance


def test_pose_graph_reduces_error_of_noisy_odometry(ring_poses):
    """Odometry with 0.1 mm / 0.03 deg noise per axis and step, three exact loop closures.

    Over 20 noise seeds the optimised / chained ratio was at most 0.81 (translation
    median), 0.83 (translation p90) and 0.55 (rotation median); seed 5 is one of them.
    """
    truth = ring_poses(16, radius=0.06)
    rng = np.random.default_rng(5)
    cons = _ring_constraints(truth, noise_t=0.0001, noise_r=0.0005, rng=rng, loops=((0, 15), (0, 8), (4, 12)))
    chained = reg.chain_poses(16, [c for c in cons if not c.uncertain], truth[0])
    res = reg.optimize_pose_graph(chained, cons, max_correspondence_distance=0.002)
    assert all(res.kept)
    e_chain = pose_errors(chained, truth)
    e_graph = pose_errors(res.poses, truth)
    assert e_graph["trans_mm_median"] < 0.9 * e_chain["trans_mm_median"]
    assert e_graph["trans_mm_p90"] < 0.9 * e_chain["trans_mm_p90"]
    assert e_graph["rot_deg_median"] < 0.7 * e_chain["rot_deg_median"]


def test_chain_poses_composes_relative_transforms(ring_poses):
    truth = ring_poses(6)
    cons = [reg.Constraint(k, k + 1, _rel(truth[k], truth[k + 1]), np.eye(6), False) for k in range(5)]
    cons[2] = reg.Constraint(3, 2, _rel(truth[3], truth[2]), np.eye(6), False)  # either direction
    np.testing.assert_allclose(reg.chain_poses(6, cons, truth[0]), truth, atol=1e-12)
    with pytest.raises(ValueError, match=r"do not reach frames \[5\]"):
        reg.chain_poses(6, cons[:4], truth[0])


def test_prior_information_is_a_conservative_model_of_the_kinematic_error():
    """Monte Carlo of arm-kinematics poses T @ E @ J (E: 0.3 deg about a random axis and 3 mm in a random
    direction, shared by both frames; J: 0.03 deg / 0.3 mm per axis per frame, as bench.synthetic draws
    them).

    Measured when written (2000 draws): per-axis RMS of the relative pose's error, rotation / translation,
    0.07 deg / 0.68 mm at 0 deg apart (heights differ) up to 0.15 deg / 1.47 mm at 45 deg; the model's
    per-axis sigmas 0.09 / 1.00 and 0.18 / 1.99.
    """
    rng = np.random.default_rng(6)
    cfg = reg.RegisterConfig()
    for beta in np.radians([0.0, 22.5, 45.0]):
        Ti = cam.look_at(np.array([0.065, 0.0, 0.0]), np.zeros(3))
        Tj = cam.look_at(np.array([0.065 * np.cos(beta), 0.065 * np.sin(beta), 0.02]), np.zeros(3))
        xs = []
        for _ in range(2000):
            ax, td = rng.normal(size=3), rng.normal(size=3)
            E = cam.small_transform(
                ax / np.linalg.norm(ax) * np.radians(0.3), td / np.linalg.norm(td) * 0.003
            )
            J = [
                cam.small_transform(rng.normal(0, np.radians(0.03), 3), rng.normal(0, 0.0003, 3))
                for _ in range(2)
            ]
            D = cam.invert(_rel(Ti @ E @ J[0], Tj @ E @ J[1])) @ _rel(Ti, Tj)  # Open3D's edge residual
            xs.append(np.r_[cam.rotvec_from_rotation(D[:3, :3]), D[:3, 3]])
        rms = np.sqrt(np.mean(np.square(xs), axis=0))
        sigma = 1.0 / np.sqrt(np.diag(reg.prior_information(Ti, Tj, cfg)))
        assert np.all(sigma[:3] >= rms[:3]) and np.all(sigma[3:] >= rms[3:])
        assert sigma[0] < 2 * rms[:3].max() and sigma[3] < 2 * rms[3:].max()
    # More hand-eye error, less information.
    loose = dataclasses.replace(cfg, prior_error_m=0.006)
    assert np.all(
        np.diag(reg.prior_information(Ti, Tj, loose))[3:] < np.diag(reg.prior_information(Ti, Tj, cfg))[3:]
    )


def test_fuse_relative_weights_by_information():
    Ta = np.eye(4)
    Tb = cam.small_transform([0.0, 0.01, 0.0], [0.002, 0.0, 0.0])
    info = np.eye(6) * 1e6
    T, H = reg.fuse_relative(Ta, info, Tb, info)
    half = cam.small_transform([0.0, 0.005, 0.0], [0.001, 0.0, 0.0])
    np.testing.assert_allclose(T, half, atol=1e-6)
    np.testing.assert_allclose(H, 2 * info)
    T, _ = reg.fuse_relative(Ta, info * 1e6, Tb, info)  # a far more certain first measurement wins
    np.testing.assert_allclose(T, Ta, atol=1e-7)


def test_line_process_distance_sets_mu_to_the_chi2_level():
    cons = [
        reg.Constraint(0, 1, np.eye(4), np.diag([1.0] * 5 + [4e6]), False),
        reg.Constraint(1, 2, np.eye(4), np.diag([1.0] * 5 + [16e6]), True),
    ]
    d = reg.line_process_distance(cons, 50.0, preference_loop_closure=2.0)
    assert 2.0 * d**2 * np.mean([4e6, 16e6]) == pytest.approx(50.0)
    assert reg.line_process_distance([], 50.0) == 0.0


def test_anchor_to_priors_removes_global_motion(ring_poses):
    truth = ring_poses(10)
    A = cam.small_transform([0.0, 0.1, 0.2], [0.01, 0.02, -0.03])
    out = reg.anchor_to_priors(np.einsum("ab,nbc->nac", A, truth), truth)
    np.testing.assert_allclose(out, truth, atol=1e-9)
