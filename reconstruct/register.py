"""Global registration of per-frame point clouds (the paper's "Global Registration").

Steps, each a pure function over numpy arrays, chained by :func:`register`:

1. **Seed-mask IoU shift search** (:func:`shift_search`): the seed points of
   two neighbouring frames are placed in the world with their prior
   (arm-kinematics) poses, projected into a virtual camera at the average
   of the two poses and splatted into binary seed masks; the integer pixel
   shift that maximises the masks' IoU becomes a correction of frame j's
   prior: a translation parallel to the virtual image plane at the seeds'
   median depth.
2. **Pairwise measurement** of each edge's relative pose, from the refined
   prior (``pair_method``):

   * ``landmarks`` (default): one sphere fitted per high-confidence seed and
     frame from its interior depth and its silhouette rays, matched between
     the frames by a translation vote (one seed radius across the optical
     axis, ``vote_depth_factor`` x the prior error along it) and mutual
     nearest neighbours, and rigidly fitted with per-landmark covariances
     (:mod:`reconstruct.landmarks`, :func:`landmark_pair`);
   * ``icp``: point-to-plane ICP, coarse to fine, on the seed points
     (``icp_points="seeds"``, the paper's formulation) or on every point
     (``full-cloud-icp``) (:func:`icp_clouds`).

   A measurement with too few matches / too low a fitness, or an implausibly
   large correction of the prior, is rejected: a loop closure is dropped, an
   odometry edge falls back to its prior.
3. **Pose-graph optimisation** (:func:`optimize_pose_graph`, Open3D
   Levenberg-Marquardt), odometry edges certain, loop closures uncertain
   (Open3D's line process, ``loop_prune_chi2``).  Every edge's measurement
   is fused with its **prior relative pose** (``use_prior_edges``,
   :func:`prior_information`, :func:`fuse_relative`).  Without the graph
   (``no-final-opt``) the odometry edges are chained from frame 0
   (:func:`chain_poses`).

Why prior edges.  A constant hand-eye error E hardly changes relative
rotations (by ``2 sin(beta / 2) |E|``, 0.12-0.23 deg here) while it moves
relative translations by millimetres.  Seed geometry is the opposite: the
panicle is nearly a cylinder, so the rotation about its axis is the pairwise
step's weakest and most biased direction (stereo clouds bend towards their
camera, see :mod:`reconstruct.landmarks`), while translations come out
well.  All information matrices are in metres^-2 / rad^-2 so that the two
kinds of evidence weigh against each other; both models were checked against
the truth on the tiny tier (median squared Mahalanobis error per edge, 6 dof:
landmarks 3.7-4.4, priors 2.4-3.1, against 5.35 for calibrated ones).

Measured (SGBM stereo clouds from ``panicle reconstruct``, dataset masks and
kinematic priors, seed 0; camera-centre error after the best rigid alignment,
:func:`pose_errors`; median / p90 mm, median / p90 deg; one shared core)::

    tier  variant          p000                  p001                  p002
    tiny  arm-kinematics   1.38 1.83 1.03 1.09   1.55 2.22 1.65 1.71   2.48 2.88 0.32 0.35
    tiny  ours             0.055 0.083 0.26 0.32  0.075 0.091 0.24 0.27  0.062 0.084 0.20 0.24
    tiny  no-shift         0.055 0.083 0.26 0.32  0.075 0.091 0.24 0.27  0.059 0.082 0.20 0.24
    tiny  no-final-opt     0.086 0.15 0.27 0.33   0.089 0.17 0.24 0.30   0.096 0.14 0.22 0.29
    tiny  full-cloud-icp   0.27 0.39 0.23 0.42    0.25 0.31 0.18 0.38    0.30 0.43 0.31 0.51
    small arm-kinematics   1.35 1.67 0.39 0.42    1.61 1.93 0.64 0.69    2.49 2.87 0.27 0.31
    small ours             0.107 0.21 0.18 0.21   0.108 0.21 0.14 0.17   0.103 0.19 0.15 0.18
    small no-shift         0.106 0.21 0.18 0.21   0.108 0.21 0.14 0.17   0.104 0.19 0.15 0.18
    small no-final-opt     0.24 0.42 0.20 0.25    0.23 0.48 0.19 0.26    0.17 0.33 0.17 0.22
    small full-cloud-icp   0.36 0.60 0.13 0.21    0.50 0.70 0.16 0.27    0.58 0.72 0.17 0.30

Before (seed-point ICP, Open3D's point-count information, no prior edges):
ours 0.66 / 0.37 / 1.93 mm on tiny, 0.50 / 0.65 / 0.55 mm on small.  The two
changes are complementary; tiny, median mm, p000 / p001 / p002: seed ICP
without prior edges (information as now) 0.44 / 0.36 / 0.36, seed ICP + prior
edges 0.25 / 0.25 / 0.27, landmarks without prior edges 0.33 / 0.26 / 0.26,
landmarks + prior edges (ours) 0.055 / 0.075 / 0.062.  Neighbouring views of
ours agree to 0.06-0.07 mm at the seeds (median displacement of the seeds
between the estimated and true relative poses; arm-kinematics 1.3-1.7 mm).
The remaining rotation error is mostly the hand-eye rotation common to all
cameras, which the prior edges keep and which moves no camera centre.

The shift search matters when the prior is farther off than the landmark
vote reaches across the optical axis (one seed radius): at the default
hand-eye error it changes nothing here (no-shift = ours above), with a
hand-eye error of 0.5 deg / 6 mm (``bench.synth`` with
``hand_eye_trans_m=0.006, hand_eye_rot_rad=0.0087``), tiny, arm-kinematics
2.77 / 3.15 / 4.82 mm: ours 0.053 / 0.074 / 0.064 mm (all edges matched),
no-shift 0.053 / 0.073 / 4.07 mm (p002: 5 of 32 edges matched).  On GT
depth seed ICP is the better pairwise step (0.018 mm against 0.049 mm for
ours, tiny p000); on stereo it is the worse one.

Time (tiny, 16 frames, 32 edges; small, 48 frames, 96 edges; one shared core):
ours 1.1-2.6 s (4.3 s with the first call's imports) / 10-12 s (landmarks
0.04 / 0.12 s per frame, matching 10 / 50 ms per edge), full-cloud-icp
4-10 s / 12-13 s.

The frame graph (:func:`frame_graph`) comes from the prior camera centres
alone: odometry between consecutive close frames, loop closures to the k
nearest frames (the other ring, the ring closure).

Every distance threshold is derived from one scale, the seed radius
(:attr:`RegisterConfig.seed_radius_m`), as Open3D's reconstruction system
derives its own from one voxel size; the prior's error model from the
expected hand-eye error (``prior_error_m``, ``prior_rotation_error_rad``).

Conventions: OpenCV cameras (x right, y down, z forward), poses
``T_world_cam`` camera-to-world (4, 4), metres.  A pairwise transform
``T_ij`` maps points of frame i's camera frame into frame j's camera frame
(``T_ij = inv(T_j) @ T_i``), as Open3D's edge ``transformation`` maps source
into target.  Information matrices are Open3D's pose-graph convention: its
edge residual is ``log(inv(T_edge) @ T_ij)``, a perturbation in the source
frame, ordered (rotation, translation).

Output frame: a pose graph fixes poses only up to one global rigid motion.
:func:`register` returns poses in the world frame of the priors by applying
the rigid transform that best aligns the refined camera centres with the
prior camera centres (Umeyama, no scale; :func:`anchor_to_priors`).
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np

from reconstruct import camera as cam
from reconstruct import landmarks as lmk
from reconstruct.landmarks import LandmarkConfig

log = logging.getLogger(__name__)

SEED_RADIUS_M = 0.00165
"""Mean sorghum seed radius (the paper: 3.3 mm diameter), metres."""


# ------------------------------------------------------------------ config


@dataclass(frozen=True)
class RegisterConfig:
    """Registration settings.  Distances are multiples of ``seed_radius_m``.

    The ablation variants of the paper are instances of this class
    (:data:`VARIANTS`), not branches in the code.
    """

    enabled: bool = True
    """False: no registration at all, the priors are returned (variant ``arm-kinematics``)."""
    use_shift_search: bool = True
    """Refine each edge's prior relative pose by the seed-mask IoU shift search before the pairwise step
    (False: ``no-shift``)."""
    use_pose_graph: bool = True
    """Optimise all edges jointly in a pose graph; False chains the odometry edges' pairwise results from
    frame 0 without a final optimisation (``no-final-opt``)."""
    pair_method: Literal["landmarks", "icp"] = "landmarks"
    """How an edge's relative pose is measured: ``landmarks`` = seed landmarks (one sphere fitted per seed
    from interior depth and silhouette rays, :mod:`reconstruct.landmarks`) matched and rigidly fitted;
    ``icp`` = point-to-plane ICP on ``icp_points`` (the paper's formulation; ``full-cloud-icp``)."""
    icp_points: Literal["seeds", "full"] = "seeds"
    """Points fed to ICP (``pair_method="icp"``): ``seeds`` = seed points with score >= ``min_confidence``;
    ``full`` = every point of the frame (``full-cloud-icp``).  The shift search always uses the seed points."""
    min_confidence: float = 0.5
    """Lowest instance confidence of a seed used for landmarks, ICP and the shift search, in [0, 1]."""
    seed_radius_m: float = SEED_RADIUS_M
    """The one length scale every threshold below derives from, metres."""
    landmarks: LandmarkConfig = field(default_factory=LandmarkConfig)
    """Per-seed landmark fitting (``pair_method="landmarks"``); its lengths are in ``seed_radius_m``."""
    vote_radius_factor: float = 1.0
    """Landmark matching starts with a translation vote within this many seed radii of the initial guess
    across the target camera's optical axis (1.0 -> 1.65 mm).  Seeds sit about two radii apart on the
    panicle's surface, so a larger radius could lock onto an alignment shifted by one seed; bringing the
    prior that close laterally is the shift search's job."""
    vote_depth_factor: float = 1.5
    """Half-length of the vote along the target camera's optical axis, in ``prior_error_m`` (1.5 -> 4.5 mm):
    the shift search leaves the depth error of the prior alone, and a depth offset cannot map the
    surface's seeds onto their neighbours."""
    match_gate_factors: tuple[float, ...] = (0.6, 0.6, 0.6)
    """Mutual-nearest-neighbour gates of the landmark match-and-fit rounds, in seed radii (0.6 -> 1 mm)."""
    min_matches: int = 8
    """Fewest landmark matches for an edge's measurement to be used."""
    voxel_factor: float = 0.15
    """Voxel size for downsampling each frame's cloud, in seed radii (0.15 -> 0.25 mm).  Voxel grids are
    aligned with each camera, so their centroids bias two views differently: keep it small."""
    max_points: int = 6000
    """Largest number of ICP source points per frame after downsampling (a deterministic random subset)."""
    max_target_points: int = 20000
    """Largest number of ICP target points (with normals) per frame after downsampling."""
    normal_radius_factor: float = 0.7
    """Radius of the neighbourhood for point-to-plane normals, in seed radii (0.7 -> 1.2 mm)."""
    normal_max_nn: int = 20
    """Most neighbours (nearest first) within ``normal_radius_m`` used for a normal."""
    icp_distance_factors: tuple[float, ...] = (1.2, 0.4, 0.15)
    """Coarse-to-fine ICP maximum correspondence distances, in seed radii (2.0 -> 0.66 -> 0.25 mm).
    The last one also selects the correspondences of ICP's information matrix."""
    icp_max_iterations: tuple[int, ...] = (20, 20, 30)
    """ICP iterations per level of ``icp_distance_factors`` (same length)."""
    min_fitness: float = 0.2
    """A pairwise result whose fitness is below this is rejected (ICP: inlier fraction of the source;
    landmarks: matched fraction of the smaller landmark set, typically 0.6-0.85)."""
    correction_factor: float = 2.0
    """A pairwise result is rejected when it moves the source away from its initial pose by more than this x
    ``prior_error_m`` (translation at the source centroid) or this x ``prior_error_m`` / median depth
    (rotation, radians): a larger correction is not a plausible fix of the prior but a wrong local minimum
    or a wrong landmark match."""
    prior_error_m: float = 0.003
    """Expected translation error of the hand-eye calibration behind the priors (~3 mm), metres.
    Sets the shift search radius when ``shift_radius_px`` is None, and the prior edges' covariance."""
    use_prior_edges: bool = True
    """The pose graph also holds, for every edge, the prior relative pose ``inv(T_j) @ T_i`` with the
    covariance of the kinematic error model (:func:`prior_information`).  A constant hand-eye error E
    barely changes relative rotations (by ``2 sin(beta / 2) |E|`` for frames beta apart), so the priors pin
    the rotation about the panicle's axis that seed geometry constrains worst; the measured edges fix
    the translations, which the priors get wrong by millimetres."""
    prior_rotation_error_rad: float = 0.005
    """Expected rotation error of the hand-eye calibration (0.3 deg), radians."""
    prior_jitter_m: float = 0.0003
    """Expected per-pose translation noise of the arm kinematics (per axis), metres."""
    prior_jitter_rad: float = 0.0005
    """Expected per-pose rotation noise of the arm kinematics (per axis), radians."""
    shift_radius_factor: float = 1.5
    """Shift search radius = this x ``prior_error_m`` at the seeds' median depth, in pixels."""
    shift_radius_px: int | None = None
    """Fixed shift search radius in pixels; None derives it (see ``shift_radius_factor``)."""
    shift_pixel_factor: float = 0.25
    """Pixel size of the shift search's virtual camera at the seeds' depth, in seed radii (0.25 -> 0.41 mm);
    coarser than the frame's own pixels only where those are finer (the search's cost grows with pixels)."""
    shift_close_px: int = 1
    """Iterations of a 3x3 binary closing applied to each splatted mask (fills splatting holes)."""
    k_nearest: int = 4
    """Edges from each frame to its k nearest other frames (by prior camera centre), as loop closures."""
    odometry_factor: float = 1.75
    """Consecutive frames are odometry neighbours when their centres are closer than this x the median
    nearest-neighbour spacing."""
    loop_factor: float = 2.5
    """k-nearest edges longer than this x the median nearest-neighbour spacing are not made."""
    node_init: Literal["odometry", "priors"] = "priors"
    """Initial node poses of the pose graph: the priors (default; the priors are within ~``prior_error_m``
    everywhere, while one poor odometry edge would shift every pose chained after it) or the measured
    odometry chained from frame 0 (Open3D's multiway-registration example)."""
    edge_prune_threshold: float = 0.25
    """Open3D line-process weight below which an uncertain (loop-closure) edge is pruned."""
    loop_prune_chi2: float = 1.0e4
    """Squared Mahalanobis residual (6 dof) at which a loop closure's line-process weight falls to 0.25
    (Open3D's default prune threshold): the line-process constant mu is set to this.  Large, because the
    information matrices leave out systematic errors (ICP's rotation bias: at 100 on tiny and 1000 on
    small, full-cloud-icp lost ring closures and ended 1.4-6.6 mm off); gross outliers are caught by
    ``correction_factor`` first."""
    preference_loop_closure: float = 1.0
    """Open3D's weight of loop-closure edges relative to odometry edges."""
    graph_max_iterations: int = 100
    """Levenberg-Marquardt iterations of the pose-graph optimisation."""

    @property
    def voxel_m(self) -> float:
        """Downsampling voxel size, metres."""
        return self.voxel_factor * self.seed_radius_m

    @property
    def normal_radius_m(self) -> float:
        """Normal-estimation radius, metres."""
        return self.normal_radius_factor * self.seed_radius_m

    @property
    def vote_radius_m(self) -> float:
        """Landmark translation-vote radius, metres."""
        return self.vote_radius_factor * self.seed_radius_m

    @property
    def vote_depth_m(self) -> float:
        """Landmark translation-vote half-length along the optical axis, metres."""
        return self.vote_depth_factor * self.prior_error_m

    @property
    def match_gates_m(self) -> tuple[float, ...]:
        """Landmark matching gates, metres."""
        return tuple(f * self.seed_radius_m for f in self.match_gate_factors)

    @property
    def icp_distances_m(self) -> tuple[float, ...]:
        """Coarse-to-fine ICP correspondence distances, metres."""
        return tuple(f * self.seed_radius_m for f in self.icp_distance_factors)

    def __post_init__(self) -> None:
        if self.icp_points not in ("seeds", "full"):
            raise ValueError(f"icp_points must be 'seeds' or 'full'; got {self.icp_points!r}")
        if self.node_init not in ("odometry", "priors"):
            raise ValueError(f"node_init must be 'odometry' or 'priors'; got {self.node_init!r}")
        if len(self.icp_distance_factors) == 0 or len(self.icp_distance_factors) != len(
            self.icp_max_iterations
        ):
            raise ValueError(
                f"icp_distance_factors and icp_max_iterations need the same non-zero length; "
                f"got {len(self.icp_distance_factors)} and {len(self.icp_max_iterations)}"
            )
        if not 0.0 <= self.min_confidence <= 1.0:
            raise ValueError(f"min_confidence must be in [0, 1]; got {self.min_confidence}")
        if self.seed_radius_m <= 0 or self.voxel_factor < 0:
            raise ValueError(
                f"seed_radius_m must be > 0 and voxel_factor >= 0; got {self.seed_radius_m}, {self.voxel_factor}"
            )
        if self.max_points < 3 or self.max_target_points < self.max_points:
            raise ValueError(
                f"need 3 <= max_points <= max_target_points; got {self.max_points}, {self.max_target_points}"
            )
        if self.k_nearest < 0:
            raise ValueError(f"k_nearest must be >= 0; got {self.k_nearest}")
        if self.pair_method not in ("landmarks", "icp"):
            raise ValueError(f"pair_method must be 'landmarks' or 'icp'; got {self.pair_method!r}")
        if len(self.match_gate_factors) == 0 or min(self.match_gate_factors) <= 0:
            raise ValueError(
                f"match_gate_factors must be positive and non-empty; got {self.match_gate_factors}"
            )
        if self.min_matches < 3:
            raise ValueError(f"min_matches must be >= 3; got {self.min_matches}")
        if (
            min(self.prior_error_m, self.prior_rotation_error_rad, self.prior_jitter_m, self.prior_jitter_rad)
            < 0
        ):
            raise ValueError(
                "prior_error_m, prior_rotation_error_rad, prior_jitter_m and prior_jitter_rad must be >= 0"
            )


VARIANTS: dict[str, RegisterConfig] = {
    "ours": RegisterConfig(),
    "no-shift": RegisterConfig(use_shift_search=False),
    "no-final-opt": RegisterConfig(use_pose_graph=False),
    "full-cloud-icp": RegisterConfig(pair_method="icp", icp_points="full"),
    "arm-kinematics": RegisterConfig(enabled=False),
}
"""The paper's ablation variants (Sec. "3D Reconstruction Quality") as configs."""


# ------------------------------------------------------------------ input


@dataclass(frozen=True)
class RegFrame:
    """What registration needs of one frame (build with :func:`make_frame`).

    Attributes
    ----------
    points : (n, 3) float64, metres, in this frame's LEFT camera frame.
    instance : (n,) int64, seed instance id of each point, 0 = not a seed.
    score : (n,) float64, confidence of each point's instance in [0, 1] (ignored where instance is 0).
    K : (3, 3) float64, left camera matrix, pixels.
    width, height : int, image size in pixels.
    T_prior : (4, 4) float64, prior pose T_world_cam (arm kinematics), camera-to-world.
    pixels : (n, 2) int64 ``(row, col)`` of each point in the left image, or None: the rounded
        projections of the points (exact for clouds back-projected from pixel centres).
    """

    points: np.ndarray
    instance: np.ndarray
    score: np.ndarray
    K: np.ndarray
    width: int
    height: int
    T_prior: np.ndarray
    pixels: np.ndarray | None = None

    def seed_points(self, min_confidence: float) -> np.ndarray:
        """(m, 3) camera-frame points of seeds whose score is >= ``min_confidence``."""
        keep = (self.instance > 0) & (self.score >= min_confidence)
        return self.points[keep]


def make_frame(
    points, instance, score, K, width: int, height: int, T_prior, *, pixels=None, name: str = "frame"
) -> RegFrame:
    """Validate and convert one frame's arrays into a :class:`RegFrame`.

    ``pixels`` : optional (n, 2) int ``(row, col)`` of each point in the left image (a stereo
    ``FrameCloud.pixels``); None derives them from the points (see :class:`RegFrame`).
    ``name`` is used in error messages (e.g. the frame id).  Raises
    ``ValueError`` naming the array, its shape and what was expected.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"{name}: points must be (n, 3) float; got shape {pts.shape}")
    n = len(pts)
    inst = np.asarray(instance)
    if inst.shape != (n,) or not np.issubdtype(inst.dtype, np.integer):
        raise ValueError(
            f"{name}: instance must be (n,) = ({n},) integers; got shape {inst.shape}, dtype {inst.dtype}"
        )
    sc = np.asarray(score, dtype=np.float64)
    if sc.shape != (n,):
        raise ValueError(f"{name}: score must be (n,) = ({n},); got shape {sc.shape}")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"{name}: K must be a (3, 3) camera matrix with fx, fy > 0; got shape {K.shape}")
    T = np.asarray(T_prior, dtype=np.float64)
    err = cam.rigidity_error(T)
    if err > 1e-5:
        raise ValueError(
            f"{name}: T_prior must be a rigid (4, 4) transform; got shape {T.shape}, rigidity error {err:.2g}"
        )
    if not np.all(np.isfinite(pts)):
        raise ValueError(f"{name}: points contain NaN or inf; drop invalid points before registration")
    if int(width) <= 0 or int(height) <= 0:
        raise ValueError(f"{name}: width and height must be positive; got {width}, {height}")
    pix = None
    if pixels is not None:
        pix = np.asarray(pixels)
        if pix.shape != (n, 2) or not np.issubdtype(pix.dtype, np.integer):
            raise ValueError(
                f"{name}: pixels must be (n, 2) = ({n}, 2) integer (row, col); "
                f"got shape {pix.shape}, dtype {pix.dtype}"
            )
        pix = pix.astype(np.int64)
    return RegFrame(pts, inst.astype(np.int64), sc, K, int(width), int(height), T, pix)


def frame_from_depth(
    depth, mask, scores: dict[int, float] | None, K, T_prior, *, name: str = "frame"
) -> RegFrame:
    """A :class:`RegFrame` from a depth image and a seed instance mask of the same camera.

    depth : (h, w) float, z metres, 0 or NaN = no data.  mask : (h, w) int instance ids, 0 = background.
    scores : instance id -> confidence (None: 1.0 for every instance; an instance missing from it scores 0).
    """
    depth = np.asarray(depth)
    mask = np.asarray(mask)
    if depth.ndim != 2 or depth.shape != mask.shape:
        raise ValueError(
            f"{name}: depth and mask must be (h, w) images of one size; got {depth.shape} and {mask.shape}"
        )
    pts, px = cam.backproject_depth(depth, np.asarray(K, dtype=np.float64))  # px: (n, 2) (row, col)
    inst = mask[px[:, 0], px[:, 1]].astype(np.int64)
    if scores is None:
        sc = np.where(inst > 0, 1.0, 0.0)
    else:
        keys = np.fromiter((int(k) for k in scores), np.int64, len(scores))
        vals = np.fromiter((float(v) for v in scores.values()), np.float64, len(scores))
        order = np.argsort(keys)
        keys, vals = keys[order], vals[order]
        sc = np.zeros(len(inst))
        if len(keys):
            pos = np.clip(np.searchsorted(keys, inst), 0, len(keys) - 1)
            hit = keys[pos] == inst
            sc[hit] = vals[pos[hit]]
    return make_frame(pts, inst, sc, K, depth.shape[1], depth.shape[0], T_prior, pixels=px, name=name)


# ------------------------------------------------------------------ graph


class GraphEdge(NamedTuple):
    """One edge of the frame graph: source ``i``, target ``j``, ``kind`` 'odometry' (certain) or 'loop' (uncertain)."""

    i: int
    j: int
    kind: str


def frame_graph(
    poses: np.ndarray, *, k_nearest: int = 4, odometry_factor: float = 1.75, loop_factor: float = 2.5
) -> list[GraphEdge]:
    """Edges between frames, derived from the prior camera centres only.

    * Odometry (certain): consecutive frames ``(i, i + 1)`` whose centres are
      closer than ``odometry_factor`` x the median nearest-neighbour spacing
      (neighbours along a ring).
    * Loop closures (uncertain): each frame to its ``k_nearest`` nearest other
      frames within ``loop_factor`` x that spacing (the other ring, the ring
      closure), unless already an edge.
    * Connectivity: while the odometry edges leave several components, the
      closest pair of frames between two components becomes an odometry edge,
      so that the odometry edges always form a connected spanning graph
      (needed to chain poses from frame 0).

    poses : (n, 4, 4) camera-to-world.  Returns edges with ``i < j``, sorted.
    """
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"poses must be (n, 4, 4); got shape {poses.shape}")
    n = len(poses)
    if n < 2:
        return []
    c = poses[:, :3, 3]
    D = np.linalg.norm(c[:, None, :] - c[None, :, :], axis=2)
    np.fill_diagonal(D, np.inf)
    spacing = float(np.median(D.min(axis=1)))
    kinds: dict[tuple[int, int], str] = {}
    for i in range(n - 1):
        if D[i, i + 1] <= odometry_factor * spacing:
            kinds[(i, i + 1)] = "odometry"
    # Union-find over odometry edges; join components by their closest pair.
    parent = list(range(n))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for i, j in kinds:
        parent[find(i)] = find(j)
    while True:
        roots = np.array([find(a) for a in range(n)])
        if len(np.unique(roots)) == 1:
            break
        cross = roots[:, None] != roots[None, :]
        Dm = np.where(cross, D, np.inf)
        i, j = np.unravel_index(int(np.argmin(Dm)), Dm.shape)
        i, j = int(min(i, j)), int(max(i, j))
        kinds[(i, j)] = "odometry"
        parent[find(i)] = find(j)
    if k_nearest > 0:
        order = np.argsort(D, axis=1, kind="stable")[:, :k_nearest]
        for i in range(n):
            for j in order[i]:
                j = int(j)
                if D[i, j] > loop_factor * spacing:
                    continue
                key = (min(i, j), max(i, j))
                kinds.setdefault(key, "loop")
    return [GraphEdge(i, j, k) for (i, j), k in sorted(kinds.items())]


# ------------------------------------------------------------------ shift search


class MaskShift(NamedTuple):
    """Best integer shift of mask a onto mask b: ``a[v, u]`` moves to ``(v + dv, u + du)``."""

    du: int
    dv: int
    iou_before: float
    iou_after: float


def mask_shift(mask_a: np.ndarray, mask_b: np.ndarray, radius: int) -> MaskShift:
    """The integer shift within ``|du|, |dv| <= radius`` that maximises IoU(shift(a), b).

    mask_a, mask_b : (h, w) bool of one size.  Pixels shifted outside the
    array are not lost: the IoU is that of the two masks on an unbounded
    plane, ``I / (|a| + |b| - I)``, with the intersections I(du, dv) for all
    shifts from one FFT cross-correlation (zero-padded by ``radius``, so
    exact).  Ties go to the shift nearest zero, then the first in row-major
    order of (dv, du).
    """
    from scipy import fft as sfft

    a = np.asarray(mask_a, dtype=bool)
    b = np.asarray(mask_b, dtype=bool)
    if a.shape != b.shape or a.ndim != 2:
        raise ValueError(f"mask_a and mask_b must be 2-D of one shape; got {a.shape} and {b.shape}")
    radius = int(radius)
    if radius < 0:
        raise ValueError(f"radius must be >= 0; got {radius}")
    na, nb = int(a.sum()), int(b.sum())
    if na == 0 or nb == 0:
        return MaskShift(0, 0, 0.0, 0.0)
    h, w = a.shape
    H = sfft.next_fast_len(h + radius, real=True)
    W = sfft.next_fast_len(w + radius, real=True)
    A = sfft.rfft2(a.astype(np.float64), s=(H, W))
    B = sfft.rfft2(b.astype(np.float64), s=(H, W))
    corr = sfft.irfft2(np.conj(A) * B, s=(H, W))  # corr[dv, du] = sum_x a(x - d) b(x)
    d = np.arange(-radius, radius + 1)
    inter = np.rint(corr[np.ix_(d % H, d % W)])
    iou = inter / (na + nb - inter)
    dist = np.add.outer(d**2, d**2)
    best = np.lexsort((dist.ravel(), -iou.ravel()))[0]
    dv, du = np.unravel_index(best, iou.shape)
    return MaskShift(int(d[du]), int(d[dv]), float(iou[radius, radius]), float(iou[dv, du]))


class ShiftResult(NamedTuple):
    """Outcome of :func:`shift_search` for the edge (i, j).

    du, dv : int, best shift of frame i's mask onto frame j's, in pixels of the virtual camera
        (frame i's K scaled by 1 / s, see :func:`shift_search`).
    iou_before, iou_after : float, IoU of the two masks at zero and at the best shift.
    T_correction : (4, 4) world-frame translation to left-multiply onto frame j's prior
        (``T_j_refined = T_correction @ T_j``) that cancels the shift.
    radius_px : int, the search radius used.
    depth_m : float, median depth of the seed points in the virtual camera.
    pixel_m : float, size of a virtual-camera pixel at ``depth_m``, metres.
    """

    du: int
    dv: int
    iou_before: float
    iou_after: float
    T_correction: np.ndarray
    radius_px: int
    depth_m: float
    pixel_m: float


def splat_mask(
    points_world: np.ndarray,
    K: np.ndarray,
    T_world_cam: np.ndarray,
    origin: tuple[int, int],
    shape: tuple[int, int],
) -> np.ndarray:
    """(h, w) bool mask of the pixels hit by world points in camera ``T_world_cam``.

    The mask covers image pixels ``[origin[0], origin[0] + h) x [origin[1], origin[1] + w)``
    (rows, cols); a point lands in pixel ``(round(v), round(u))``.
    """
    uv, _ = cam.project_world(points_world, K, T_world_cam)
    uv = uv[np.isfinite(uv).all(axis=1)]
    col = np.rint(uv[:, 0]).astype(np.int64) - origin[1]
    row = np.rint(uv[:, 1]).astype(np.int64) - origin[0]
    ok = (row >= 0) & (row < shape[0]) & (col >= 0) & (col < shape[1])
    out = np.zeros(shape, dtype=bool)
    out[row[ok], col[ok]] = True
    return out


def shift_search(
    frame_i: RegFrame, frame_j: RegFrame, config: RegisterConfig = RegisterConfig()
) -> ShiftResult:
    """Refine the prior relative pose of two neighbouring frames by maximising seed-mask IoU.

    Each frame's seed points (score >= ``config.min_confidence``, from its own
    depth) are moved into the world with its prior pose and projected into a
    virtual camera at the average of the two prior poses, splatted into a
    binary mask and closed (``shift_close_px``).  The virtual camera is frame
    i's K scaled by ``1 / s`` so that a pixel spans ``shift_pixel_factor``
    seed radii at the seeds' median depth (s >= 1: never finer than frame
    i's own pixels); its raster covers frame i's image plus the search
    radius.  :func:`mask_shift` finds the integer shift (du, dv) of frame i's
    mask that best overlaps frame j's within the search radius.

    Correction (documented choice): the shift is read as a translation of
    frame j's camera parallel to the virtual image plane at the seeds'
    median depth z: j's content sits ``delta = R_v @ (du z / fx', dv z / fy', 0)``
    off in the world (fx', fy' of the virtual camera), so ``T_correction``
    translates frame j's pose by ``-delta``.  Depth errors (along the virtual
    optical axis) and rotations are left to ICP.
    """
    seeds_i = frame_i.seed_points(config.min_confidence)
    seeds_j = frame_j.seed_points(config.min_confidence)
    T_v = cam.average_pose(frame_i.T_prior, frame_j.T_prior)
    Pi = cam.transform(frame_i.T_prior, seeds_i)
    Pj = cam.transform(frame_j.T_prior, seeds_j)
    K = frame_i.K
    _, z_i = cam.project_world(Pi, K, T_v)
    _, z_j = cam.project_world(Pj, K, T_v)
    z = np.concatenate([z_i, z_j])
    z = z[z > 0]
    if not (z_i > 0).any() or not (z_j > 0).any():
        return ShiftResult(0, 0, 0.0, 0.0, np.eye(4), 0, float("nan"), float("nan"))
    z_med = float(np.median(z))
    f = 0.5 * (K[0, 0] + K[1, 1])
    s = max(1.0, config.shift_pixel_factor * config.seed_radius_m * f / z_med)
    Kv = K.copy()
    Kv[:2] /= s
    radius = config.shift_radius_px
    if radius is None:
        radius = int(math.ceil(config.shift_radius_factor * config.prior_error_m * (f / s) / z_med))
    pad = radius + config.shift_close_px + 1
    origin = (-pad, -pad)
    shape = (int(math.ceil(frame_i.height / s)) + 2 * pad, int(math.ceil(frame_i.width / s)) + 2 * pad)
    masks = [splat_mask(P, Kv, T_v, origin, shape) for P in (Pi, Pj)]
    rows, cols = np.nonzero(masks[0] | masks[1])
    if len(rows) == 0:
        return ShiftResult(0, 0, 0.0, 0.0, np.eye(4), int(radius), z_med, z_med / Kv[0, 0])
    m = config.shift_close_px + 1  # crop to the masks' bounding box (FFT cost), keeping room for the closing
    r0, r1 = max(rows.min() - m, 0), rows.max() + m + 1
    c0, c1 = max(cols.min() - m, 0), cols.max() + m + 1
    masks = [mk[r0:r1, c0:c1] for mk in masks]
    if config.shift_close_px > 0:
        from scipy import ndimage

        masks = [
            ndimage.binary_closing(mk, structure=np.ones((3, 3), bool), iterations=config.shift_close_px)
            for mk in masks
        ]
    ms = mask_shift(masks[0], masks[1], radius)
    delta_cam = np.array([ms.du * z_med / Kv[0, 0], ms.dv * z_med / Kv[1, 1], 0.0])
    delta_world = T_v[:3, :3] @ delta_cam
    return ShiftResult(
        ms.du,
        ms.dv,
        ms.iou_before,
        ms.iou_after,
        cam.rigid(None, -delta_world),
        int(radius),
        z_med,
        z_med / Kv[0, 0],
    )


# ------------------------------------------------------------------ ICP


class PairResult(NamedTuple):
    """Pairwise measurement of an edge (ICP or seed landmarks).

    T : (4, 4) float64, maps the source camera frame into the target camera frame.
    information : (6, 6) float64, information of ``T`` in metres^-2 / rad^-2, Open3D pose-graph
        convention (a perturbation in the source frame, rotation first); zero when the step failed.
    fitness : float, ICP: fraction of source points with a correspondence within the final distance;
        landmarks: fraction of the smaller landmark set that matched.
    rmse : float, RMS distance of those correspondences, metres.
    """

    T: np.ndarray
    information: np.ndarray
    fitness: float
    rmse: float


class Cloud(NamedTuple):
    """A frame's cloud prepared for ICP (:func:`prepare_cloud`).

    target : open3d PointCloud, voxel-downsampled, at most ``max_target_points``, with normals
        (the dense side: ICP's target, point-to-plane).
    source : open3d PointCloud, a random subset of ``target`` of at most ``max_points``
        (the sparse side: ICP's source; the cost of ICP grows with it).
    """

    target: object
    source: object


def _subset(pcd, n: int, seed: int):
    if len(pcd.points) <= n:
        return pcd
    keep = np.sort(np.random.default_rng(seed).choice(len(pcd.points), n, replace=False))
    return pcd.select_by_index(keep.tolist())


def prepare_cloud(points: np.ndarray, config: RegisterConfig = RegisterConfig()) -> Cloud:
    """Downsample one frame's points for ICP; see :class:`Cloud`.

    points : (n, 3) float, metres, camera frame.  Voxel size ``config.voxel_m``;
    the caps keep deterministic random subsets; normals from the neighbours
    within ``normal_radius_m`` (at most ``normal_max_nn``).
    """
    import open3d as o3d

    pts = np.asarray(points, dtype=np.float64)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    if config.voxel_m > 0 and len(pts):
        pcd = pcd.voxel_down_sample(config.voxel_m)
    pcd = _subset(pcd, config.max_target_points, 0)
    if len(pcd.points):
        pcd.estimate_normals(
            o3d.geometry.KDTreeSearchParamHybrid(radius=config.normal_radius_m, max_nn=config.normal_max_nn)
        )
    return Cloud(pcd, _subset(pcd, config.max_points, 1))


def plane_information(
    points: np.ndarray, normals: np.ndarray, sigma: float, n_independent: float | None = None
) -> np.ndarray:
    """(6, 6) Gauss-Newton information of point-to-plane residuals, Open3D pose-graph convention.

    points : (k, 3) matched source points and normals : (k, 3) their targets' normals, both in the source
    frame; sigma : residual standard deviation, metres.  Rows ``g_k = [p_k x n_k, n_k]`` (the derivative
    of ``n . (T exp(xi) p - q)`` for a perturbation xi in the source frame), information
    ``sum g_k g_k^T / sigma^2``, scaled by ``n_independent / k`` when given (correlated residuals:
    ``n_independent`` independent measurements among the k).
    """
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    N = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    if len(P) == 0:
        return np.zeros((6, 6))
    g = np.concatenate([np.cross(P, N), N], axis=1)
    info = g.T @ g / sigma**2
    if n_independent is not None:
        info *= float(n_independent) / len(P)
    return info


@contextlib.contextmanager
def _open3d_one_thread():
    """Open3D on one thread inside the block: its ICP sums correspondences on OpenMP threads in
    whatever order they finish, so on several threads the result differs in the last bit from run
    to run (measured: a different pose hash in each of three processes; one thread: the same, and
    no slower on two cores)."""
    import open3d as o3d

    prev = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(1)
    try:
        yield
    finally:
        o3d.utility.set_max_threads(prev)


def icp_clouds(
    src: Cloud, dst: Cloud, T_init: np.ndarray, config: RegisterConfig = RegisterConfig()
) -> PairResult:
    """Coarse-to-fine point-to-plane ICP of ``src.source`` onto ``dst.target`` (clouds from :func:`prepare_cloud`).

    The information is :func:`plane_information` of the final correspondences (source points with a
    target within the final distance), with their RMS point-to-plane residual as standard deviation
    (floored at a tenth of that distance) and one independent measurement per occupied seed-radius voxel
    of the matched source points: stereo errors are correlated over a seed (block matching, and the
    depth smeared across the seed's edges), so its thousands of points are not independent.
    """
    import open3d as o3d
    from scipy.spatial import cKDTree

    reg = o3d.pipelines.registration
    T = np.asarray(T_init, dtype=np.float64).copy()
    s, d = src.source, dst.target
    if len(s.points) < 3 or len(d.points) < 3:
        return PairResult(T, np.zeros((6, 6)), 0.0, float("inf"))
    est = reg.TransformationEstimationPointToPlane()
    res = None
    with _open3d_one_thread():
        for dist, iters in zip(config.icp_distances_m, config.icp_max_iterations):
            crit = reg.ICPConvergenceCriteria(
                relative_fitness=1e-7, relative_rmse=1e-7, max_iteration=int(iters)
            )
            res = reg.registration_icp(s, d, dist, T, est, crit)
            T = np.asarray(res.transformation).copy()
    fine = config.icp_distances_m[-1]
    S = np.asarray(s.points)
    D = np.asarray(d.points)
    nn, idx = cKDTree(D).query(cam.transform(T, S), distance_upper_bound=fine)
    hit = np.isfinite(nn)
    if hit.sum() < 6:
        return PairResult(T, np.zeros((6, 6)), float(res.fitness), float(res.inlier_rmse))
    A = S[hit]
    Nj = np.asarray(d.normals)[idx[hit]]
    Ni = Nj @ T[:3, :3]  # target normals in the source frame
    r = np.einsum("ij,ij->i", cam.transform(T, A) - D[idx[hit]], Nj)
    sigma = max(float(np.sqrt(np.mean(r**2))), 0.1 * fine)
    cells = len(np.unique(np.floor(A / config.seed_radius_m).astype(np.int64), axis=0))
    info = plane_information(A, Ni, sigma, n_independent=cells)
    return PairResult(T, info, float(res.fitness), float(res.inlier_rmse))


def pairwise_icp(
    src_pts: np.ndarray, dst_pts: np.ndarray, T_init: np.ndarray, config: RegisterConfig = RegisterConfig()
) -> PairResult:
    """Point-to-plane ICP of two point sets, each in its own camera frame.

    src_pts, dst_pts : (n, 3) / (m, 3) float, metres (e.g. high-confidence seed points).
    T_init : (4, 4) initial guess of the source-to-target transform (the refined prior
    ``inv(T_j) @ T_i``).  Both sets are downsampled and get normals as in :func:`prepare_cloud`;
    ICP runs at the distances ``config.icp_distances_m`` in turn (coarse to fine).

    Point-to-plane rather than point-to-point: a seed is a smooth, strongly
    curved ellipsoid seen by two cameras that sample its surface at different
    places; the tangent-plane residual does not pull source points onto the
    target's samples and converges in a few iterations (on a synthetic seed
    cloud it recovers a 1 mm / 0.5 deg motion to about 0.01 mm / 0.01 deg).
    """
    for name, p in (("src_pts", src_pts), ("dst_pts", dst_pts)):
        p = np.asarray(p)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"{name} must be (n, 3) float; got shape {p.shape}")
    T_init = np.asarray(T_init, dtype=np.float64)
    if T_init.shape != (4, 4):
        raise ValueError(f"T_init must be (4, 4); got shape {T_init.shape}")
    return icp_clouds(prepare_cloud(src_pts, config), prepare_cloud(dst_pts, config), T_init, config)


# ------------------------------------------------------------------ pose graph


class Constraint(NamedTuple):
    """A relative-pose measurement: ``T`` maps frame i's camera frame into frame j's (``inv(P_j) @ P_i``)."""

    i: int
    j: int
    T: np.ndarray
    information: np.ndarray
    uncertain: bool


class GraphResult(NamedTuple):
    """Optimised node poses (n, 4, 4) camera-to-world in the frame of the initial poses (node 0 stays where it
    was), and, per constraint in input order, whether it survived pruning."""

    poses: np.ndarray
    kept: tuple[bool, ...]


def optimize_pose_graph(
    init_poses: np.ndarray,
    constraints: list[Constraint],
    *,
    max_correspondence_distance: float,
    edge_prune_threshold: float = 0.25,
    preference_loop_closure: float = 1.0,
    max_iterations: int = 100,
) -> GraphResult:
    """Levenberg-Marquardt pose-graph optimisation (Open3D), node 0 fixed.

    init_poses : (n, 4, 4) initial camera-to-world node poses.  Certain
    constraints are odometry, uncertain ones loop closures that Open3D's line
    process may prune (weight < ``edge_prune_threshold``).
    ``max_correspondence_distance`` should be the final ICP distance.
    """
    import open3d as o3d

    reg = o3d.pipelines.registration
    init_poses = np.asarray(init_poses, dtype=np.float64)
    n = len(init_poses)
    if not constraints:
        return GraphResult(init_poses.copy(), ())
    pg = reg.PoseGraph()
    for P in init_poses:
        pg.nodes.append(reg.PoseGraphNode(P))
    for c in constraints:
        if not (0 <= c.i < n and 0 <= c.j < n) or c.i == c.j:
            raise ValueError(f"constraint ({c.i}, {c.j}) does not join two distinct nodes of 0..{n - 1}")
        pg.edges.append(
            reg.PoseGraphEdge(
                c.i,
                c.j,
                np.asarray(c.T, dtype=np.float64),
                np.asarray(c.information, dtype=np.float64),
                uncertain=bool(c.uncertain),
            )
        )
    option = reg.GlobalOptimizationOption(
        max_correspondence_distance=float(max_correspondence_distance),
        edge_prune_threshold=float(edge_prune_threshold),
        preference_loop_closure=float(preference_loop_closure),
        reference_node=0,
    )
    criteria = reg.GlobalOptimizationConvergenceCriteria()
    criteria.max_iteration = int(max_iterations)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        reg.global_optimization(pg, reg.GlobalOptimizationLevenbergMarquardt(), criteria, option)
    poses = np.stack([np.asarray(node.pose) for node in pg.nodes])
    remaining = {(e.source_node_id, e.target_node_id) for e in pg.edges}
    kept = tuple((c.i, c.j) in remaining for c in constraints)
    return GraphResult(poses, kept)


def chain_poses(n: int, constraints: list[Constraint], T0: np.ndarray) -> np.ndarray:
    """Poses (n, 4, 4) from chaining relative transforms outward from node 0 (breadth first).

    Node 0 gets ``T0``; a node reached over constraint (i, j) gets
    ``P_j = P_i @ inv(T)`` (or ``P_i = P_j @ T`` the other way).  Raises
    ``ValueError`` when the constraints do not connect every node.
    """
    poses: list[np.ndarray | None] = [None] * n
    poses[0] = np.asarray(T0, dtype=np.float64)
    adj: dict[int, list[tuple[int, np.ndarray]]] = {k: [] for k in range(n)}
    for c in constraints:
        adj[c.i].append((c.j, cam.invert(c.T)))  # P_j = P_i @ inv(T)
        adj[c.j].append((c.i, np.asarray(c.T)))  # P_i = P_j @ T
    queue = [0]
    while queue:
        a = queue.pop(0)
        for b, step in adj[a]:
            if poses[b] is None:
                poses[b] = poses[a] @ step
                queue.append(b)
    missing = [k for k, p in enumerate(poses) if p is None]
    if missing:
        raise ValueError(
            f"odometry constraints do not reach frames {missing[:5]}{'...' if len(missing) > 5 else ''}"
        )
    return np.stack(poses)


def anchor_to_priors(poses: np.ndarray, priors: np.ndarray) -> np.ndarray:
    """Move poses rigidly so their camera centres best fit the priors' (Umeyama, no scale).

    poses, priors : (n, 4, 4) camera-to-world.  With fewer than 3 frames the
    first pose is aligned onto the first prior instead.
    """
    poses = np.asarray(poses, dtype=np.float64)
    priors = np.asarray(priors, dtype=np.float64)
    if len(poses) >= 3:
        A = cam.umeyama(poses[:, :3, 3], priors[:, :3, 3])
    else:
        A = priors[0] @ cam.invert(poses[0])
    return np.einsum("ab,nbc->nac", A, poses)


# ------------------------------------------------------------------ errors


def pose_errors(est: np.ndarray, true: np.ndarray) -> dict[str, float]:
    """Pose errors after the best global rigid alignment of ``est`` onto ``true``.

    est, true : (n, 4, 4) camera-to-world, n >= 3.  The alignment A is Umeyama
    (no scale) of the estimated onto the true camera centres; then for each
    frame the translation error is the centre distance and the rotation error
    the angle of ``R_true.T @ (A @ T_est).R``.
    Returns ``trans_mm_median``, ``trans_mm_p90`` (millimetres) and ``rot_deg_median``, ``rot_deg_p90`` (degrees).
    """
    est = np.asarray(est, dtype=np.float64)
    true = np.asarray(true, dtype=np.float64)
    if est.shape != true.shape or est.ndim != 3 or est.shape[1:] != (4, 4) or len(est) < 3:
        raise ValueError(
            f"est and true must be (n, 4, 4) of one shape with n >= 3; got {est.shape} and {true.shape}"
        )
    A = cam.umeyama(est[:, :3, 3], true[:, :3, 3])
    aligned = np.einsum("ab,nbc->nac", A, est)
    d = np.array([cam.pose_difference(a, t) for a, t in zip(aligned, true)])
    t_mm = d[:, 0] * 1000.0
    r_deg = np.degrees(d[:, 1])
    return {
        "trans_mm_median": float(np.median(t_mm)),
        "trans_mm_p90": float(np.percentile(t_mm, 90)),
        "rot_deg_median": float(np.median(r_deg)),
        "rot_deg_p90": float(np.percentile(r_deg, 90)),
    }


# ------------------------------------------------------------------ driver


def correction(T_init: np.ndarray, T: np.ndarray, src_points: np.ndarray) -> tuple[float, float]:
    """How far ``T`` moves a source cloud from where ``T_init`` puts it.

    Returns ``(translation m, rotation rad)`` of ``T @ inv(T_init)``, the
    translation measured at the centroid of ``T_init @ src_points`` (so a pure
    rotation about the cloud does not count as a translation).
    """
    D = np.asarray(T, dtype=np.float64) @ cam.invert(T_init)
    _, angle = cam.pose_difference(D, np.eye(4))
    if len(src_points) == 0:
        return float(np.linalg.norm(D[:3, 3])), angle
    c = cam.transform(T_init, np.asarray(src_points)).mean(axis=0)
    return float(np.linalg.norm(cam.transform(D, c[None])[0] - c)), angle


class EdgeResult(NamedTuple):
    """Per-edge outcome of :func:`register`.

    edge : the :class:`GraphEdge`.
    shift : the :class:`ShiftResult`, None when the shift search is disabled.
    T_init : (4, 4) initial guess of the pairwise step (the refined prior relative pose).
    pair : the :class:`PairResult` of the pairwise measurement (landmarks or ICP).
    status : ``accepted`` (measurement used), ``fallback`` (measurement rejected on an odometry edge; ``T_init``
        chained, the prior edge used in the graph) or ``rejected`` (rejected on a loop closure; edge unused).
    kept : the edge's measured constraint survived the pose graph's pruning (for ``no-final-opt``: it was chained).
    """

    edge: GraphEdge
    shift: ShiftResult | None
    T_init: np.ndarray
    pair: PairResult
    status: str
    kept: bool


class Registration(NamedTuple):
    """Result of :func:`register`.

    poses : (n, 4, 4) refined camera-to-world poses, in the priors' world frame.
    edges : the frame graph (:func:`frame_graph`).
    results : per-edge results, in the order of ``edges`` (empty when registration is disabled).
    timings : seconds per stage: ``prepare`` (landmarks or ICP clouds), ``shift``, ``pair`` (landmark fits
        or ICP), ``graph``, ``total``.
    """

    poses: np.ndarray
    edges: tuple[GraphEdge, ...]
    results: tuple[EdgeResult, ...]
    timings: dict[str, float]


def prior_information(
    T_i: np.ndarray, T_j: np.ndarray, config: RegisterConfig = RegisterConfig()
) -> np.ndarray:
    """(6, 6) information of the prior relative pose ``inv(T_j) @ T_i`` (Open3D pose-graph convention).

    Error model of arm-kinematics poses ``T_true @ E @ J``: a constant hand-eye error E (rotation
    ``prior_rotation_error_rad``, translation ``prior_error_m``) and per-pose jitter J (``prior_jitter_rad``,
    ``prior_jitter_m`` per axis).  E cancels in a relative pose up to the conjugation
    ``inv(E) @ T_ij @ E``, whose rotation is off by about ``2 sin(beta / 2) |E_rot|`` and translation by
    ``2 sin(beta / 2) |E_t| + |E_rot| |t_ij|`` for frames beta apart and |t_ij| apart.  Those norms over
    ``sqrt(3)`` (per axis) plus the two poses' jitter (``sqrt(2)`` x) are the isotropic per-axis standard
    deviations of rotation and translation: ``diag(1 / s_r^2 (x3), 1 / s_t^2 (x3))``.
    """
    T_ij = cam.invert(T_j) @ T_i
    _, beta = cam.pose_difference(T_i, T_j)
    f = 2.0 * math.sin(0.5 * beta)
    # The hand-eye terms bound an error vector's norm; spread over three axes (1 / sqrt(3)).
    s_r = f * config.prior_rotation_error_rad / math.sqrt(3.0) + math.sqrt(2.0) * config.prior_jitter_rad
    s_t = (
        f * config.prior_error_m + config.prior_rotation_error_rad * float(np.linalg.norm(T_ij[:3, 3]))
    ) / math.sqrt(3.0) + math.sqrt(2.0) * config.prior_jitter_m
    s_r = max(s_r, 1e-9)
    s_t = max(s_t, 1e-12)
    return np.diag([1.0 / s_r**2] * 3 + [1.0 / s_t**2] * 3)


def fuse_relative(
    T_a: np.ndarray, info_a: np.ndarray, T_b: np.ndarray, info_b: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Information-weighted mean of two measurements of one relative pose, linearised at ``T_a``.

    T_a, T_b : (4, 4); info_a, info_b : (6, 6) Open3D pose-graph convention.  With
    ``xi = log(inv(T_a) @ T_b)`` (rotation vector, translation) the mean is
    ``T_a @ exp((info_a + info_b)^-1 info_b xi)``; returns ``(T, info_a + info_b)``.  To first order
    this is what a pose graph makes of the two as separate edges.
    """
    D = cam.invert(T_a) @ T_b
    xi = np.concatenate([cam.rotvec_from_rotation(D[:3, :3]), D[:3, 3]])
    H = np.asarray(info_a, dtype=np.float64) + np.asarray(info_b, dtype=np.float64)
    dx = np.linalg.solve(H + 1e-12 * np.trace(H) * np.eye(6), np.asarray(info_b) @ xi)
    return T_a @ cam.small_transform(dx[:3], dx[3:]), H


def line_process_distance(
    constraints: list[Constraint], chi2: float, preference_loop_closure: float = 1.0
) -> float:
    """The ``max_correspondence_distance`` that makes Open3D's line-process constant mu equal ``chi2``.

    Open3D sets ``mu = preference_loop_closure * d^2 * mean(information[5, 5])`` over all edges (with its
    point-count information matrices, d is then a distance); an uncertain edge whose squared
    Mahalanobis residual is ``r2`` gets the weight ``(mu / (mu + r2))^2``, so with information matrices in
    metres^-2 mu is the residual at which a loop closure's weight falls to 0.25.
    """
    if not constraints:
        return 0.0
    mean55 = float(np.mean([c.information[5, 5] for c in constraints]))
    if mean55 <= 0 or preference_loop_closure <= 0:
        return 0.0
    return math.sqrt(chi2 / (preference_loop_closure * mean55))


def landmark_pair(
    src: lmk.Landmarks, dst: lmk.Landmarks, T_init: np.ndarray, config: RegisterConfig = RegisterConfig()
) -> PairResult:
    """An edge's :class:`PairResult` from seed landmarks (:func:`reconstruct.landmarks.register_landmarks`).

    ``fitness`` is the fraction of the smaller landmark set that matched, ``rmse`` the inliers' RMS
    distance; a failed match (fewer than ``min_matches``) returns ``T_init`` with zero information.
    """
    fit = lmk.register_landmarks(
        src,
        dst,
        T_init,
        vote_radius=config.vote_radius_m,
        gates=config.match_gates_m,
        vote_depth=config.vote_depth_m,
        huber=config.landmarks.huber,
        min_matches=config.min_matches,
    )
    if fit is None:
        return PairResult(np.asarray(T_init, dtype=np.float64).copy(), np.zeros((6, 6)), 0.0, float("inf"))
    return PairResult(fit.T, fit.information, len(fit.pairs) / max(min(len(src), len(dst)), 1), fit.rmse)


def _map(fn, items, workers: int) -> list:
    """``[fn(x) for x in items]``, on ``workers`` threads when > 1 (same results: each call is independent)."""
    items = list(items)
    if workers <= 1 or len(items) < 2:
        return [fn(x) for x in items]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=int(workers)) as ex:
        return list(ex.map(fn, items))


def register(
    frames: list[RegFrame], config: RegisterConfig = RegisterConfig(), *, workers: int = 1
) -> Registration:
    """Register all frames of one panicle (see the module docstring for the steps).

    frames : :class:`RegFrame` per frame, in capture order.
    workers : threads for the per-frame landmarks and the per-edge measurements (independent NumPy /
    SciPy work that mostly releases the GIL: registration of a paper-tier panicle 13.2 -> 8.0 s on 2
    cores).  The result does not depend on it; the ``shift`` and ``pair`` timings are then summed over
    threads.  ICP (``pair_method="icp"``) stays on one thread: Open3D's reductions, run from two threads
    at once, differ in the last bit.

    For every edge of :func:`frame_graph` (over the prior poses): the prior
    relative pose ``inv(T_j) @ T_i`` is refined by :func:`shift_search`
    (``use_shift_search``), then measured (``pair_method``): seed landmarks
    matched and fitted (:func:`landmark_pair`) or ICP on the prepared clouds
    (seed points or all points, ``icp_points``).  A measurement with too few
    matches or too low a fitness, or an implausibly large correction of the
    initial guess (``min_fitness``, ``correction_factor``), is rejected: a loop
    closure is then dropped, an odometry edge falls back to its initial guess
    (for chaining; in the graph the prior edge stands in for it, or without
    prior edges the initial guess with :func:`prior_information`).  With
    ``use_pose_graph`` the graph is optimised over the measured edges
    (odometry certain, loop closures uncertain) and, with ``use_prior_edges``,
    one prior edge per frame pair; otherwise the odometry constraints are
    chained from frame 0.  Either way the poses are finally anchored to the
    priors (:func:`anchor_to_priors`), so they are in the dataset's world frame.
    """
    t_start = time.perf_counter()
    if not frames:
        raise ValueError("register needs at least one frame; got none")
    priors = np.stack([f.T_prior for f in frames])
    edges = tuple(
        frame_graph(
            priors,
            k_nearest=config.k_nearest,
            odometry_factor=config.odometry_factor,
            loop_factor=config.loop_factor,
        )
    )
    timings = {"prepare": 0.0, "shift": 0.0, "pair": 0.0, "graph": 0.0}
    if not config.enabled or len(frames) < 2:
        timings["total"] = time.perf_counter() - t_start
        return Registration(priors.copy(), edges, (), timings)

    t0 = time.perf_counter()
    if config.pair_method == "landmarks":
        marks = _map(
            lambda f: lmk.frame_landmarks(
                f.points,
                f.instance,
                f.pixels,
                f.K,
                f.width,
                f.height,
                seed_radius=config.seed_radius_m,
                config=config.landmarks,
                keep=f.score >= config.min_confidence,
            ),
            frames,
            workers,
        )
        anchors = [m.centres for m in marks]
        measure = lambda e, T: landmark_pair(marks[e.i], marks[e.j], T, config)  # noqa: E731
    else:
        workers = 1  # Open3D ICP: one thread (see _open3d_one_thread)
        pts = [
            f.seed_points(config.min_confidence) if config.icp_points == "seeds" else f.points for f in frames
        ]
        clouds = _map(lambda p: prepare_cloud(p, config), pts, workers)
        anchors = [np.asarray(c.source.points) for c in clouds]
        measure = lambda e, T: icp_clouds(clouds[e.i], clouds[e.j], T, config)  # noqa: E731
    depth = [float(np.median(a[:, 2])) if len(a) else float("nan") for a in anchors]
    timings["prepare"] = time.perf_counter() - t0

    def measure_edge(e: GraphEdge):
        """The edge's shift search, initial guess and measurement (independent of every other edge)."""
        fi, fj = frames[e.i], frames[e.j]
        t0 = time.perf_counter()
        T_j = fj.T_prior
        sr = None
        if config.use_shift_search:
            sr = shift_search(fi, fj, config)
            T_j = sr.T_correction @ T_j
        T_init = cam.invert(T_j) @ fi.T_prior
        t1 = time.perf_counter()
        pr = measure(e, T_init)
        return sr, T_init, pr, t1 - t0, time.perf_counter() - t1

    measured = _map(measure_edge, edges, workers)

    shifts: list[ShiftResult | None] = []
    inits: list[np.ndarray] = []
    pairs: list[PairResult] = []
    status: list[str] = []
    constraints: list[Constraint] = []  # one per edge: measured (fused with its prior), or a fallback
    owner: list[int] = []  # edge index of each constraint
    chain: list[Constraint] = []  # the odometry constraints, for chaining
    for k, (e, (sr, T_init, pr, dt_shift, dt_pair)) in enumerate(zip(edges, measured)):
        fi, fj = frames[e.i], frames[e.j]
        timings["shift"] += dt_shift
        timings["pair"] += dt_pair
        dt, dr = correction(T_init, pr.T, anchors[e.i])
        max_rot = (
            config.correction_factor * config.prior_error_m / depth[e.j] if np.isfinite(depth[e.j]) else 0.0
        )
        ok = (
            pr.fitness >= config.min_fitness
            and np.all(np.isfinite(pr.information))
            and pr.information.any()
            and dt <= config.correction_factor * config.prior_error_m
            and dr <= max_rot
        )
        T_prior = cam.invert(fj.T_prior) @ fi.T_prior
        info_prior = prior_information(fi.T_prior, fj.T_prior, config)
        c = None
        if ok:
            T, info = pr.T, pr.information
            if config.use_prior_edges:
                T, info = fuse_relative(T, info, T_prior, info_prior)
            c = Constraint(e.i, e.j, T, info, e.kind != "odometry")
            status.append("accepted")
        elif e.kind == "odometry":
            c = Constraint(e.i, e.j, T_prior if config.use_prior_edges else T_init, info_prior, False)
            status.append("fallback")
        else:
            if config.use_prior_edges:
                c = Constraint(e.i, e.j, T_prior, info_prior, False)
            status.append("rejected")
        if c is not None:
            constraints.append(c)
            owner.append(k)
            if e.kind == "odometry":
                chain.append(c)
        shifts.append(sr)
        inits.append(T_init)
        pairs.append(pr)

    t0 = time.perf_counter()
    chained = chain_poses(len(frames), chain, priors[0])
    kept = [False] * len(edges)
    if config.use_pose_graph:
        init = chained if config.node_init == "odometry" else priors
        gr = optimize_pose_graph(
            init,
            constraints,
            max_correspondence_distance=line_process_distance(
                constraints, config.loop_prune_chi2, config.preference_loop_closure
            ),
            edge_prune_threshold=config.edge_prune_threshold,
            preference_loop_closure=config.preference_loop_closure,
            max_iterations=config.graph_max_iterations,
        )
        poses = gr.poses
        for k, flag in zip(owner, gr.kept):
            kept[k] = bool(flag) and status[k] == "accepted"
    else:
        poses = chained
        chained_edges = {(c.i, c.j) for c in chain}
        kept = [(e.i, e.j) in chained_edges for e in edges]
    poses = anchor_to_priors(poses, priors)
    timings["graph"] = time.perf_counter() - t0

    results = tuple(
        EdgeResult(e, s, T, p, st, kp)
        for e, s, T, p, st, kp in zip(edges, shifts, inits, pairs, status, kept)
    )
    timings["total"] = time.perf_counter() - t_start
    log.info(
        "registered %d frames (%s): %d edges, %d accepted, %d fallback, %d rejected, in %.2f s",
        len(frames),
        config.pair_method,
        len(edges),
        status.count("accepted"),
        status.count("fallback"),
        status.count("rejected"),
        timings["total"],
    )
    return Registration(poses, edges, results, timings)


def variant(name: str) -> RegisterConfig:
    """The :class:`RegisterConfig` of a named ablation variant (see :data:`VARIANTS`)."""
    if name not in VARIANTS:
        raise ValueError(f"unknown registration variant {name!r}; choose one of {', '.join(VARIANTS)}")
    return VARIANTS[name]


__all__ = [
    "SEED_RADIUS_M",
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
    "splat_mask",
    "shift_search",
    "PairResult",
    "Cloud",
    "prepare_cloud",
    "plane_information",
    "icp_clouds",
    "pairwise_icp",
    "landmark_pair",
    "Constraint",
    "GraphResult",
    "optimize_pose_graph",
    "chain_poses",
    "anchor_to_priors",
    "prior_information",
    "line_process_distance",
    "pose_errors",
    "correction",
    "EdgeResult",
    "Registration",
    "register",
]
