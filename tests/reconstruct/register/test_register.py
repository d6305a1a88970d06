"""Tests of reconstruct.register against closed-form or synthetic ground truth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from reconstruct import camera as cam
from reconstruct import register as reg
from reconstruct.evaluate import pose_errors

SEED_R = 0.00165


# ------------------------------------------------------------------ helpers


def _sphere_surface_points(rng, centres, radius, n_per, eye):
    """Points on the spheres' surfaces that face ``eye`` (what a depth camera at ``eye`` sees, roughly)."""
    d = rng.normal(size=(len(centres), n_per, 3))
    d /= np.linalg.norm(d, axis=2, keepdims=True)
    pts = centres[:, None, :] + radius * d
    facing = np.einsum("snk,snk->sn", d, eye - pts) > 0
    return pts[facing]


def _seed_cylinder(rng, n_seeds=120, radius=0.009, height=0.03):
    """Seed centres scattered on a cylinder surface (axis z), world frame, metres."""
    phi = rng.uniform(0, 2 * np.pi, n_seeds)
    z = rng.uniform(-height / 2, height / 2, n_seeds)
    return np.stack([radius * np.cos(phi), radius * np.sin(phi), z], axis=1)


def _ring(n, radius=0.1, z=0.0, phase=0.0):
    poses = []
    for k in range(n):
        a = 2 * np.pi * k / n + phase
        poses.append(
            cam.look_at(np.array([radius * np.cos(a), radius * np.sin(a), z]), np.array([0.0, 0.0, 0.0]))
        )
    return np.stack(poses)


def _rel(P_i, P_j):
    """Relative transform mapping frame i's camera frame into frame j's."""
    return cam.invert(P_j) @ P_i


def _motion_error(T, G):
    dt, dr = cam.pose_difference(T, G)
    return dt, np.degrees(dr)


# ------------------------------------------------------------------ config and input checks


def test_variants_are_configs_of_the_five_names():
    assert set(reg.VARIANTS) == {"ours", "no-shift", "no-final-opt", "full-cloud-icp", "arm-kinematics"}
    assert not reg.VARIANTS["no-shift"].use_shift_search and reg.VARIANTS["ours"].use_shift_search
    assert not reg.VARIANTS["no-final-opt"].use_pose_graph
    assert (
        reg.VARIANTS["full-cloud-icp"].icp_points == "full"
        and reg.VARIANTS["full-cloud-icp"].pair_method == "icp"
    )
    assert all(reg.VARIANTS[v].pair_method == "landmarks" for v in ("ours", "no-shift", "no-final-opt"))
    assert not reg.VARIANTS["arm-kinematics"].enabled
    # Thresholds follow the one scale.
    big = dataclasses.replace(reg.RegisterConfig(), seed_radius_m=2 * SEED_R)
    assert big.voxel_m == pytest.approx(2 * reg.RegisterConfig().voxel_m)
    assert big.icp_distances_m[-1] == pytest.approx(2 * reg.RegisterConfig().icp_distances_m[-1])
    with pytest.raises(ValueError, match="unknown registration variant 'bogus'"):
        reg.variant("bogus")


def test_config_and_frame_validation_messages():
    with pytest.raises(ValueError, match="icp_points must be 'seeds' or 'full'; got 'all'"):
        reg.RegisterConfig(icp_points="all")
    with pytest.raises(ValueError, match="same non-zero length"):
        reg.RegisterConfig(icp_distance_factors=(1.0, 0.5), icp_max_iterations=(10,))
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
    with pytest.raises(ValueError, match="pair_method must be 'landmarks' or 'icp'; got 'sift'"):
        reg.RegisterConfig(pair_method="sift")
    with pytest.raises(ValueError, match="match_gate_factors must be positive"):
        reg.RegisterConfig(match_gate_factors=())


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


# ------------------------------------------------------------------ frame graph


def test_frame_graph_double_ring_has_ring_inter_ring_and_closure_edges():
    lower = _ring(12, radius=0.1, z=-0.02)
    upper = _ring(12, radius=0.1, z=0.02, phase=np.pi / 12)
    poses = np.concatenate([lower, upper])
    edges = reg.frame_graph(poses, k_nearest=4)
    kinds = {(e.i, e.j): e.kind for e in edges}
    for k in range(11):  # ring neighbours, both rings, are odometry
        assert kinds[(k, k + 1)] == "odometry"
        assert kinds[(12 + k, 13 + k)] == "odometry"
    assert kinds[(0, 11)] == "loop"  # ring closure
    assert kinds[(12, 23)] == "loop"
    assert kinds[(0, 12)] == "loop"  # the other ring
    assert kinds[(1, 12)] == "loop"
    assert all(e.i < e.j for e in edges)
    # Frames 11 and 12 are far apart (other side of the gap); the rings are joined by one odometry edge.
    odo = [(e.i, e.j) for e in edges if e.kind == "odometry"]
    assert len(odo) == 23
    assert (
        len(
            reg.chain_poses(
                24, [reg.Constraint(i, j, np.eye(4), np.eye(6), False) for i, j in odo], np.eye(4)
            )
        )
        == 24
    )


def test_frame_graph_is_connected_for_any_frame_order():
    rng = np.random.default_rng(3)
    poses = np.concatenate([_ring(10, z=-0.02), _ring(10, z=0.02, phase=0.3)])[rng.permutation(20)]
    edges = reg.frame_graph(poses)
    odo = [reg.Constraint(e.i, e.j, np.eye(4), np.eye(6), False) for e in edges if e.kind == "odometry"]
    reg.chain_poses(20, odo, np.eye(4))  # raises when not connected


# ------------------------------------------------------------------ shift search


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


def test_shift_search_recovers_lateral_prior_offset():
    rng = np.random.default_rng(1)
    centres = _seed_cylinder(rng, 150)
    K = cam.make_K(250.0, 250.0, 159.5, 119.5)
    T_i = cam.look_at(np.array([0.06, 0.0, 0.0]), np.zeros(3))
    T_j = cam.look_at(np.array([0.06 * np.cos(0.4), 0.06 * np.sin(0.4), 0.0]), np.zeros(3))
    frames = []
    T_v = cam.average_pose(T_i, T_j)
    offset = T_v[:3, :3] @ np.array([0.0013, -0.0009, 0.0])  # lateral in the virtual image plane
    for T_true, T_prior in ((T_i, T_i), (T_j, cam.rigid(None, offset) @ T_j)):
        pts_w = _sphere_surface_points(rng, centres, SEED_R, 400, T_true[:3, 3])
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


# ------------------------------------------------------------------ ICP


def test_icp_recovers_known_small_motion_of_seed_cloud():
    rng = np.random.default_rng(2)
    centres = _seed_cylinder(rng, 120)
    eye = np.array([0.06, 0.0, 0.0])
    T_cam = cam.look_at(eye, np.zeros(3))
    # Two independent samplings of the same visible seed surfaces.
    a_w = _sphere_surface_points(rng, centres, SEED_R, 600, eye)
    b_w = _sphere_surface_points(rng, centres, SEED_R, 600, eye)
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


def test_icp_correction_gate_measures_motion_at_the_cloud():
    pts = np.array([[0.0, 0.0, 0.1], [0.01, 0.0, 0.1], [0.0, 0.01, 0.1]])
    c = pts.mean(axis=0)
    # A rotation about the cloud's centroid moves the centroid by nothing.
    T = cam.rigid(None, c) @ cam.small_transform([0.0, 0.0, 0.1], [0, 0, 0]) @ cam.rigid(None, -c)
    dt, dr = reg.correction(np.eye(4), T, pts)
    assert dt == pytest.approx(0.0, abs=1e-12) and dr == pytest.approx(0.1)


# ------------------------------------------------------------------ pose graph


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


def test_pose_graph_returns_truth_on_noise_free_ring():
    truth = _ring(12)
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


def test_pose_graph_reduces_error_of_noisy_odometry():
    """Odometry with 0.1 mm / 0.03 deg noise per axis and step, three exact loop closures.

    Over 20 noise seeds the optimised / chained ratio was at most 0.81 (translation
    median), 0.83 (translation p90) and 0.55 (rotation median); seed 5 is one of them.
    """
    truth = _ring(16, radius=0.06)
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


def test_chain_poses_composes_relative_transforms():
    truth = _ring(6)
    cons = [reg.Constraint(k, k + 1, _rel(truth[k], truth[k + 1]), np.eye(6), False) for k in range(5)]
    cons[2] = reg.Constraint(3, 2, _rel(truth[3], truth[2]), np.eye(6), False)  # either direction
    np.testing.assert_allclose(reg.chain_poses(6, cons, truth[0]), truth, atol=1e-12)
    with pytest.raises(ValueError, match=r"do not reach frames \[5\]"):
        reg.chain_poses(6, cons[:4], truth[0])


# ------------------------------------------------------------------ prior edges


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


# ------------------------------------------------------------------ pose errors


def test_pose_errors_are_invariant_to_a_global_rigid_motion():
    truth = np.concatenate([_ring(8, z=-0.01), _ring(8, z=0.01, phase=0.2)])
    A = cam.small_transform([0.3, -0.2, 1.0], [0.5, -1.0, 2.0])
    moved = np.einsum("ab,nbc->nac", A, truth)
    e = pose_errors(moved, truth)
    assert max(e.values()) < 1e-6
    # A known per-frame error: every camera rotated by 0.2 deg about its centre.
    rot = np.stack([T @ cam.small_transform([0.0, np.deg2rad(0.2), 0.0], [0, 0, 0]) for T in truth])
    e = pose_errors(rot, truth)
    assert e["trans_mm_median"] < 1e-6
    assert e["rot_deg_median"] == pytest.approx(0.2, abs=1e-6) and e["rot_deg_p90"] == pytest.approx(
        0.2, abs=1e-6
    )
    with pytest.raises(ValueError, match="n >= 3"):
        pose_errors(truth[:2], truth[:2])


def test_anchor_to_priors_removes_global_motion():
    truth = _ring(10)
    A = cam.small_transform([0.0, 0.1, 0.2], [0.01, 0.02, -0.03])
    out = reg.anchor_to_priors(np.einsum("ab,nbc->nac", A, truth), truth)
    np.testing.assert_allclose(out, truth, atol=1e-9)


# ------------------------------------------------------------------ end to end (tiny tier)


@pytest.fixture(scope="module")
def tiny_frames(tiny_panicle):
    p = tiny_panicle
    frames = [
        reg.frame_from_depth(
            p.load_gt_depth(fid), p.load_mask(fid), p.load_scores(fid), p.calib.K_left, T, name=fid
        )
        for fid, T in zip(p.frame_ids, p.poses)
    ]
    return frames, p.load_gt_poses()


def test_arm_kinematics_variant_returns_the_priors(tiny_frames):
    frames, _ = tiny_frames
    out = reg.register(frames, reg.VARIANTS["arm-kinematics"])
    np.testing.assert_array_equal(out.poses, np.stack([f.T_prior for f in frames]))
    assert out.results == ()


def test_register_tiny_gt_depth_beats_arm_kinematics(tiny_frames):
    """GT depth + GT masks, kinematic priors (hand-eye error 3 mm / 0.3 deg), tiny p000.

    Measured when written (seed 0, p000), camera-centre error median / p90 and rotation median:
    arm-kinematics 1.38 / 1.83 mm, 1.03 deg; ours (landmarks + prior edges) 0.049 / 0.063 mm, 0.26 deg
    (the prior edges keep most of the hand-eye rotation common to all cameras, which moves no centre);
    no-final-opt 0.058 / 0.15 mm.  (Seed-point ICP, ``pair_method="icp"``, reaches 0.018 mm, 0.009 deg
    here: on exact depth ICP is the better pairwise step; on stereo it is biased, see the stereo tests.)
    The assertions keep a wide margin.
    """
    frames, truth = tiny_frames
    arm = pose_errors(np.stack([f.T_prior for f in frames]), truth)
    ours = reg.register(frames, reg.VARIANTS["ours"])
    e_ours = pose_errors(ours.poses, truth)
    chain = reg.register(frames, reg.VARIANTS["no-final-opt"])
    e_chain = pose_errors(chain.poses, truth)
    assert arm["trans_mm_median"] > 1.0  # the priors really are off
    assert e_ours["trans_mm_median"] <= arm["trans_mm_median"] / 5
    assert e_ours["trans_mm_p90"] <= arm["trans_mm_p90"] / 5
    assert e_ours["rot_deg_median"] <= arm["rot_deg_median"] / 3
    assert e_ours["trans_mm_p90"] < e_chain["trans_mm_p90"]
    # Output in the priors' world frame: the centres stay within the prior error of the priors.
    d = np.linalg.norm(ours.poses[:, :3, 3] - np.stack([f.T_prior for f in frames])[:, :3, 3], axis=1)
    assert d.max() < 0.006
    assert len(ours.results) == len(ours.edges) and all(r.status == "accepted" for r in ours.results)
    assert all(r.kept for r in ours.results)
    assert set(ours.timings) == {"prepare", "shift", "pair", "graph", "total"}
    # The shift search improves the seed-mask overlap of the priors on every edge.
    assert all(r.shift.iou_after >= r.shift.iou_before for r in ours.results)
    assert np.mean([r.shift.iou_after - r.shift.iou_before for r in ours.results]) > 0.01


def test_shift_search_lets_every_edge_be_matched_when_the_prior_is_far_off(tiny_frames):
    """GT depth, tiny p000, priors with a second hand-eye error (0.3 deg, 3 mm; rng seed 0) on top.

    Measured when written: arm-kinematics 3.17 mm median; ours matches 32 of 32 edges, 0.051 mm;
    no-shift 22 of 32 (the rest keep only their prior edge), 0.068 mm.  The landmark vote reaches one
    seed radius across the optical axis; the shift search brings the prior that close.
    """
    frames, truth = tiny_frames
    rng = np.random.default_rng(0)
    ax, td = rng.normal(size=3), rng.normal(size=3)
    E2 = cam.small_transform(ax / np.linalg.norm(ax) * np.radians(0.3), td / np.linalg.norm(td) * 0.003)
    far = [dataclasses.replace(f, T_prior=f.T_prior @ E2) for f in frames]
    ours = reg.register(far, reg.VARIANTS["ours"])
    no_shift = reg.register(far, reg.VARIANTS["no-shift"])
    n_ours = sum(r.status == "accepted" for r in ours.results)
    n_ns = sum(r.status == "accepted" for r in no_shift.results)
    assert n_ours >= 0.95 * len(ours.results) and n_ns <= 0.85 * len(no_shift.results)
    arm = pose_errors(np.stack([f.T_prior for f in far]), truth)["trans_mm_median"]
    e_ours = pose_errors(ours.poses, truth)["trans_mm_median"]
    assert e_ours <= arm / 20 and e_ours <= pose_errors(no_shift.poses, truth)["trans_mm_median"]


def test_variant_switches_take_effect(tiny_frames):
    frames, truth = tiny_frames
    frames, truth = frames[:5], truth[:5]  # part of one ring: quick
    no_shift = reg.register(frames, reg.VARIANTS["no-shift"])
    assert no_shift.results and all(r.shift is None for r in no_shift.results)
    for r in no_shift.results:  # without the shift search ICP starts from the plain prior
        e = r.edge
        np.testing.assert_allclose(r.T_init, cam.invert(frames[e.j].T_prior) @ frames[e.i].T_prior)
    ours = reg.register(frames, reg.VARIANTS["ours"])
    full = reg.register(frames, reg.VARIANTS["full-cloud-icp"])
    assert all(r.shift is not None for r in full.results)
    for a, b in zip(ours.results, full.results):  # same shift search, different ICP points
        np.testing.assert_array_equal(a.T_init, b.T_init)
        assert not np.array_equal(a.pair.T, b.pair.T)
    n_seed = len(reg.prepare_icp_cloud(frames[0].seed_points(0.5)).target.points)
    n_all = len(reg.prepare_icp_cloud(frames[0].points).target.points)
    assert n_all > n_seed
    arm = pose_errors(np.stack([f.T_prior for f in frames]), truth)["trans_mm_median"]
    for out in (no_shift, full, ours):
        assert pose_errors(out.poses, truth)["trans_mm_median"] < arm / 5


# ------------------------------------------------------------------ end to end on stereo clouds (tiny tier)


@pytest.fixture(scope="module")
def tiny_stereo_frames(tiny_panicle):
    """SGBM frame clouds of tiny p000 (the pipeline's stereo and dataset masks), as the pipeline
    registers them."""
    from reconstruct.frames import frame_clouds
    from reconstruct.pipeline import PipelineConfig

    p = tiny_panicle
    clouds = frame_clouds(p, PipelineConfig())
    frames = [
        reg.make_frame(
            c.points,
            c.instance.astype(np.int64),
            c.score,
            p.calib.K_left,
            p.calib.width,
            p.calib.height,
            T,
            pixels=c.pixels,
            name=fid,
        )
        for c, fid, T in zip(clouds, p.frame_ids, p.poses)
    ]
    return frames, p.load_gt_poses()


def test_register_tiny_stereo_ours_beats_the_ablations(tiny_stereo_frames):
    """SGBM clouds of tiny p000, kinematic priors.  Camera-centre error, median / p90 (mm):

    measured when written (seed 0): arm-kinematics 1.38 / 1.83 (rotation 1.03 deg); ours 0.055 / 0.083
    (0.26 deg); no-final-opt 0.086 / 0.15; full-cloud-icp 0.27 / 0.39 (ICP's rotation bias, see below,
    survives its information); no-shift equals ours here (every edge's prior is within the landmark
    vote's reach).  Seed-point ICP without prior edges, as this module had it: 0.66 / 1.17.
    Assertions keep a factor of ~2 of margin.
    """
    frames, truth = tiny_stereo_frames
    arm = pose_errors(np.stack([f.T_prior for f in frames]), truth)
    e = {
        name: pose_errors(reg.register(frames, reg.VARIANTS[name]).poses, truth)
        for name in ("ours", "no-final-opt", "full-cloud-icp")
    }
    assert arm["trans_mm_median"] > 1.0
    assert e["ours"]["trans_mm_median"] <= arm["trans_mm_median"] / 10
    assert e["ours"]["trans_mm_p90"] <= arm["trans_mm_p90"] / 10
    assert e["ours"]["rot_deg_median"] <= arm["rot_deg_median"] / 2.5
    for other in ("no-final-opt", "full-cloud-icp"):
        assert e["ours"]["trans_mm_median"] < e[other]["trans_mm_median"]
        assert e["ours"]["trans_mm_p90"] < e[other]["trans_mm_p90"]
        assert e[other]["trans_mm_median"] < arm["trans_mm_median"] / 2
    assert e["full-cloud-icp"]["trans_mm_median"] > 2 * e["ours"]["trans_mm_median"]


def test_stereo_landmark_edges_are_unbiased_where_icp_is_not(tiny_stereo_frames):
    """Per-edge rotation about the panicle's axis on SGBM clouds (the direction ICP slides in).

    Measured when written, the 7 odometry edges (45 deg apart) of tiny p000's lower ring: seed ICP
    under-rotates every one (-2.21 -1.43 -2.91 -0.95 -2.26 -1.34 -0.77 deg); the landmark fits
    (+0.06 +1.69 -0.13 +0.42 +1.01 +0.96 +0.60 deg) have less than half its median error.
    """
    frames, truth = tiny_stereo_frames
    sub = list(range(8))  # the lower ring
    fr = [frames[k] for k in sub]
    tr = truth[sub]
    lm = reg.register(fr, dataclasses.replace(reg.VARIANTS["ours"], use_prior_edges=False))
    icp = reg.register(
        fr, dataclasses.replace(reg.VARIANTS["ours"], pair_method="icp", use_prior_edges=False)
    )

    def spin(r):
        # Rotation error about the world z axis (the panicle's) of frame j placed by the measured edge.
        Pj = tr[r.edge.i] @ cam.invert(r.pair.T)
        return np.degrees(cam.rotvec_from_rotation(Pj[:3, :3] @ tr[r.edge.j][:3, :3].T)[2])

    odo = lambda out: [r for r in out.results if r.edge.kind == "odometry" and r.status == "accepted"]  # noqa: E731
    s_icp = np.array([spin(r) for r in odo(icp)])
    s_lm = np.array([spin(r) for r in odo(lm)])
    assert len(s_icp) >= 6 and len(s_lm) >= 6
    # ICP: one sign on (nearly) every edge, and large.
    assert max(np.mean(s_icp > 0), np.mean(s_icp < 0)) >= 0.85 and np.median(np.abs(s_icp)) > 0.8
    assert np.median(np.abs(s_lm)) < 0.6 * np.median(np.abs(s_icp))


@pytest.mark.parametrize("variant", ["ours", "no-final-opt", "full-cloud-icp"])
def test_register_on_threads_gives_the_same_result(tiny_frames, variant):
    """Registration on 2 threads gives the same bytes as on one, and so does a second run (Open3D's
    ICP, left on several OpenMP threads, differed in the last bit from call to call)."""
    frames, _ = tiny_frames
    frames = frames[:6]
    one = reg.register(frames, reg.VARIANTS[variant])
    two = reg.register(frames, reg.VARIANTS[variant], workers=2)
    again = reg.register(frames, reg.VARIANTS[variant])
    np.testing.assert_array_equal(one.poses, two.poses)
    np.testing.assert_array_equal(one.poses, again.poses)
    assert [r.status for r in one.results] == [r.status for r in two.results]
    for a, b in zip(one.results, two.results):
        np.testing.assert_array_equal(a.pair.T, b.pair.T)
        np.testing.assert_array_equal(a.T_init, b.T_init)
