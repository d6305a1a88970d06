"""The capture rig: a calibrated, rectified stereo pair on a double ring of poses, and the arm's error.

:func:`make_rig` places the left camera of the pair on two rings around the panicle axis (about
5 cm between neighbouring poses), with the focal length chosen so that a seed spans the tier's
``seed_px`` on the panicle's near side.  :func:`kinematic_poses` corrupts the true poses as arm
kinematics would (a fixed hand-eye error plus small per-pose jitter); those go to ``poses.json``,
the truth to ``gt/poses_true.json``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from bench.synthetic.botany import PanicleModel
from bench.synthetic.config import SynthConfig, Tier
from reconstruct import camera as cam
from reconstruct.constants import SEED_DIAMETER_M


@dataclass(frozen=True)
class Rig:
    """Calibrated stereo rig and the capture trajectory."""

    K: np.ndarray
    """(3, 3) intrinsics of both cameras, pixels."""
    width: int
    """Image width, pixels."""
    height: int
    """Image height, pixels."""
    baseline: float
    """Distance of the right camera along the left camera's +x, metres."""
    poses_true: np.ndarray
    """(n, 4, 4) left-camera poses, camera-to-world."""

    @property
    def T_left_right(self) -> np.ndarray:
        """(4, 4) pose of the right camera in the left camera's frame (a pure translation)."""
        return cam.rigid(None, np.array([self.baseline, 0.0, 0.0]))


def make_rig(tier: Tier, model: PanicleModel) -> Rig:
    """Double ring of left-camera poses around the panicle axis, looking at it.

    Parameters
    ----------
    tier : ring spacing, ring offset, image size, seed size in pixels and baseline ratio.
    model : the panicle; its radius sets the working distance of the near surface, its height the
        rings' centre.

    The upper ring is turned by half a pose step; every camera looks at the axis, 0.3 of its ring's
    height offset from the panicle's centre.  The focal length makes a seed of the paper's mean
    diameter (``reconstruct.constants.SEED_DIAMETER_M``) span ``tier.seed_px`` at the near surface.
    """
    R_ring = tier.ring_radius_m
    near = R_ring - model.radius
    f = tier.seed_px * near / SEED_DIAMETER_M
    K = cam.make_K(f, f, (tier.width - 1) / 2.0, (tier.height - 1) / 2.0)
    b = tier.baseline_ratio * R_ring
    per_ring = tier.n_views // 2
    zc = model.z0 + model.height / 2.0
    poses = []
    for ring, dz in enumerate((-tier.ring_dz_m / 2.0, tier.ring_dz_m / 2.0)):
        for k in range(per_ring):
            phi = 2 * np.pi * (k + 0.5 * ring) / per_ring
            eye_rig = np.array([R_ring * np.cos(phi), R_ring * np.sin(phi), zc + dz])
            target = np.array([0.0, 0.0, zc + 0.3 * dz])
            T = cam.look_at(eye_rig, target)
            # The rig centre sits on the ring; the left camera is half a baseline to its left.
            T[:3, 3] = eye_rig - T[:3, 0] * (b / 2.0)
            poses.append(T)
    return Rig(K, tier.width, tier.height, b, np.stack(poses))


class KinematicPoses(NamedTuple):
    """What the arm reports, and the fixed error it makes."""

    poses: np.ndarray
    """(n, 4, 4) left-camera poses from arm kinematics, camera-to-world."""
    hand_eye_error: np.ndarray
    """(4, 4) the fixed hand-eye error ``E``, camera frame."""


def kinematic_poses(rng: np.random.Generator, poses_true: np.ndarray, config: SynthConfig) -> KinematicPoses:
    """Arm-kinematics poses: ``T_kin = T_true @ E @ J_i``.

    E is a fixed hand-eye error (a rotation of exactly ``hand_eye_rot_rad``
    about a random axis and a translation of norm ``hand_eye_trans_m`` in a
    random direction, camera frame); J_i is per-pose jitter with per-axis
    standard deviations ``jitter_rot_rad`` / ``jitter_trans_m``.

    Parameters
    ----------
    rng : the pose generator: E's axis and direction first, then each pose's jitter.
    poses_true : (n, 4, 4) true left-camera poses, camera-to-world.
    config : the error's size.
    """
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    tdir = rng.normal(size=3)
    tdir /= np.linalg.norm(tdir)
    E = cam.small_transform(axis * config.hand_eye_rot_rad, tdir * config.hand_eye_trans_m)
    out = []
    for T in poses_true:
        J = cam.small_transform(
            rng.normal(0, config.jitter_rot_rad, 3), rng.normal(0, config.jitter_trans_m, 3)
        )
        out.append(T @ E @ J)
    return KinematicPoses(np.stack(out), E)
