"""Global registration of per-frame point clouds (the paper's "Global Registration").

Steps, each a pure function over numpy arrays, chained by :func:`register`
(:mod:`reconstruct.register.driver`):

1. **Frame graph** (:func:`frame_graph`, :mod:`~reconstruct.register.graph`), from the prior camera
   centres alone: odometry between consecutive close frames, loop closures to the k nearest frames
   (the other ring, the ring closure).
2. **Seed-mask IoU shift search** (:func:`shift_search`, :mod:`~reconstruct.register.shift`): the
   seed points of two neighbouring frames are placed in the world with their prior (arm-kinematics)
   poses, projected into a virtual camera at the average of the two poses and splatted into binary
   seed masks; the integer pixel shift that maximises the masks' IoU becomes a correction of frame
   j's prior: a translation parallel to the virtual image plane at the seeds' median depth.
3. **Pairwise measurement** of each edge's relative pose, from the refined prior (``pair_method``):

   * ``landmarks`` (default): one sphere fitted per high-confidence seed and frame from its interior
     depth and its silhouette rays (:mod:`~reconstruct.register.landmarks`,
     :mod:`~reconstruct.register.silhouette`), matched between the frames by a translation vote (one
     seed radius across the optical axis, ``vote_depth_factor`` x the prior error along it) and
     mutual nearest neighbours, and rigidly fitted with per-landmark covariances
     (:mod:`~reconstruct.register.matching`, :func:`landmark_pair`);
   * ``icp``: point-to-plane ICP, coarse to fine, on the seed points (``icp_points="seeds"``, the
     paper's formulation) or on every point (``full-cloud-icp``) (:func:`icp_clouds`,
     :mod:`~reconstruct.register.icp`).

   A measurement with too few matches / too low a fitness, or an implausibly large correction of the
   prior (:func:`correction`), is rejected: a loop closure is dropped, an odometry edge falls back to
   its prior.
4. **Pose-graph optimisation** (:func:`optimize_pose_graph`, Open3D Levenberg-Marquardt,
   :mod:`~reconstruct.register.posegraph`), odometry edges certain, loop closures uncertain (Open3D's
   line process, ``loop_prune_chi2``).  Every edge's measurement is fused with its **prior relative
   pose** (``use_prior_edges``, :func:`prior_information`, :func:`fuse_relative`; why: see
   :mod:`~reconstruct.register.posegraph`).  Without the graph (``no-final-opt``) the odometry edges
   are chained from frame 0 (:func:`chain_poses`).

Every distance threshold derives from one scale, the seed radius (:attr:`RegisterConfig.seed_radius_m`),
as Open3D's reconstruction system derives its own from one voxel size; the prior's error model from the
expected hand-eye error (``prior_error_m``, ``prior_rotation_error_rad``).  The paper's ablation variants
are configs (:data:`VARIANTS`).  Measurements of the variants: docs/notes/registration.md.

Conventions: OpenCV cameras (x right, y down, z forward), poses ``T_world_cam`` camera-to-world (4, 4),
metres.  A pairwise transform ``T_ij`` maps points of frame i's camera frame into frame j's camera frame
(``T_ij = inv(T_j) @ T_i``), as Open3D's edge ``transformation`` maps source into target.  Information
matrices are Open3D's pose-graph convention: its edge residual is ``log(inv(T_edge) @ T_ij)``, a
perturbation in the source frame, ordered (rotation, translation).

Output frame: a pose graph fixes poses only up to one global rigid motion.  :func:`register` returns
poses in the world frame of the priors by applying the rigid transform that best aligns the refined
camera centres with the prior camera centres (Umeyama, no scale; :func:`anchor_to_priors`).
"""

from reconstruct.register.config import VARIANTS, RegisterConfig, variant
from reconstruct.register.driver import EdgeResult, Registration, register
from reconstruct.register.frames import RegFrame, frame_from_depth, make_frame
from reconstruct.register.graph import GraphEdge, frame_graph
from reconstruct.register.icp import IcpCloud, icp_clouds, pairwise_icp, prepare_icp_cloud
from reconstruct.register.landmarks import (
    LandmarkConfig,
    Landmarks,
    empty_landmarks,
    fit_seed,
    fit_seeds,
    frame_landmarks,
)
from reconstruct.register.matching import (
    LandmarkFit,
    RigidFit,
    mutual_matches,
    register_landmarks,
    rigid_fit,
    translation_vote,
)
from reconstruct.register.pair import PairResult, correction, landmark_pair
from reconstruct.register.posegraph import (
    Constraint,
    GraphResult,
    anchor_to_priors,
    chain_poses,
    fuse_relative,
    line_process_distance,
    optimize_pose_graph,
    prior_information,
)
from reconstruct.register.shift import MaskShift, ShiftResult, mask_shift, shift_search
from reconstruct.register.silhouette import label_image, silhouette_edges, silhouette_incidence

__all__ = [
    "LandmarkConfig",
    "Landmarks",
    "empty_landmarks",
    "label_image",
    "silhouette_edges",
    "silhouette_incidence",
    "fit_seed",
    "fit_seeds",
    "frame_landmarks",
    "LandmarkFit",
    "mutual_matches",
    "translation_vote",
    "RigidFit",
    "rigid_fit",
    "register_landmarks",
    "RegisterConfig",
    "VARIANTS",
    "variant",
    "RegFrame",
    "make_frame",
    "frame_from_depth",
    "GraphEdge",
    "frame_graph",
    "MaskShift",
    "mask_shift",
    "ShiftResult",
    "shift_search",
    "PairResult",
    "correction",
    "landmark_pair",
    "IcpCloud",
    "prepare_icp_cloud",
    "icp_clouds",
    "pairwise_icp",
    "Constraint",
    "GraphResult",
    "optimize_pose_graph",
    "chain_poses",
    "anchor_to_priors",
    "prior_information",
    "fuse_relative",
    "line_process_distance",
    "EdgeResult",
    "Registration",
    "register",
]
