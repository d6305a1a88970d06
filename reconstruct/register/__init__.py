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

import lazy_loader as _lazy

# Imported on first use, so that importing one module of the package does not import the others.
__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submod_attrs={
        "config": ["VARIANTS", "RegisterConfig", "variant"],
        "driver": ["EdgeResult", "Registration", "register"],
        "frames": ["RegFrame", "frame_from_depth", "make_frame"],
        "graph": ["GraphEdge", "frame_graph"],
        "icp": ["IcpCloud", "icp_clouds", "pairwise_icp", "prepare_icp_cloud"],
        "landmarks": [
            "LandmarkConfig",
            "Landmarks",
            "empty_landmarks",
            "fit_seed",
            "fit_seeds",
            "frame_landmarks",
        ],
        "matching": [
            "LandmarkFit",
            "RigidFit",
            "mutual_matches",
            "register_landmarks",
            "rigid_fit",
            "translation_vote",
        ],
        "pair": ["PairResult", "correction", "landmark_pair"],
        "posegraph": [
            "Constraint",
            "GraphResult",
            "anchor_to_priors",
            "chain_poses",
            "fuse_relative",
            "line_process_distance",
            "optimize_pose_graph",
            "prior_information",
        ],
        "shift": ["MaskShift", "ShiftResult", "mask_shift", "shift_search"],
        "silhouette": ["label_image", "silhouette_edges", "silhouette_incidence"],
    },
)
