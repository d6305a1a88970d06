"""Tests of reconstruct.register.driver: register end to end on the tiny tier (depth and stereo)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from reconstruct import camera as cam
from reconstruct import register as reg
from reconstruct.config import PipelineConfig
from reconstruct.evaluate import pose_errors
from reconstruct.frames import frame_clouds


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


# ------------------------------------------------------------------ on stereo clouds


@pytest.fixture(scope="module")
def tiny_stereo_frames(tiny_panicle):
    """SGBM frame clouds of tiny p000 (the pipeline's stereo and dataset masks), as the pipeline
    registers them."""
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
