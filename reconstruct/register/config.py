"""Registration settings (:class:`RegisterConfig`) and the paper's ablation variants (:data:`VARIANTS`).

Every distance threshold derives from one scale, the seed radius (``seed_radius_m``), as Open3D's
reconstruction system derives its own from one voxel size; the prior's error model derives from the
expected hand-eye error (``prior_error_m``, ``prior_rotation_error_rad``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from reconstruct.check import InputError
from reconstruct.constants import SEED_RADIUS_M
from reconstruct.register.landmarks import LandmarkConfig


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
    from interior depth and silhouette rays, :mod:`reconstruct.register.landmarks`) matched and rigidly
    fitted; ``icp`` = point-to-plane ICP on ``icp_points`` (the paper's formulation; ``full-cloud-icp``)."""
    icp_points: Literal["seeds", "full"] = "seeds"
    """Points fed to ICP (``pair_method="icp"``): ``seeds`` = seed points with score >= ``min_confidence``;
    ``full`` = every point of the frame (``full-cloud-icp``).  The shift search always uses the seed
    points."""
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
    landmarks: matched fraction of the smaller landmark set)."""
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
    covariance of the kinematic error model (:func:`~reconstruct.register.posegraph.prior_information`).
    A constant hand-eye error E barely changes relative rotations (by ``2 sin(beta / 2) |E|`` for frames
    beta apart), so the priors pin the rotation about the panicle's axis that seed geometry constrains
    worst; the measured edges fix the translations, which the priors get wrong by millimetres."""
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
    information matrices leave out systematic errors (ICP's rotation bias), so a smaller value prunes
    good ring closures; gross outliers are caught by ``correction_factor`` first."""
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
            raise InputError(f"icp_points must be 'seeds' or 'full'; got {self.icp_points!r}")
        if self.node_init not in ("odometry", "priors"):
            raise InputError(f"node_init must be 'odometry' or 'priors'; got {self.node_init!r}")
        if len(self.icp_distance_factors) == 0 or len(self.icp_distance_factors) != len(
            self.icp_max_iterations
        ):
            raise InputError(
                f"icp_distance_factors and icp_max_iterations need the same non-zero length; "
                f"got {len(self.icp_distance_factors)} and {len(self.icp_max_iterations)}"
            )
        if not 0.0 <= self.min_confidence <= 1.0:
            raise InputError(f"min_confidence must be in [0, 1]; got {self.min_confidence}")
        if self.seed_radius_m <= 0 or self.voxel_factor < 0:
            raise InputError(
                "seed_radius_m must be > 0 and voxel_factor >= 0; "
                f"got {self.seed_radius_m}, {self.voxel_factor}"
            )
        if self.max_points < 3 or self.max_target_points < self.max_points:
            raise InputError(
                f"need 3 <= max_points <= max_target_points; got {self.max_points}, {self.max_target_points}"
            )
        if self.k_nearest < 0:
            raise InputError(f"k_nearest must be >= 0; got {self.k_nearest}")
        if self.pair_method not in ("landmarks", "icp"):
            raise InputError(f"pair_method must be 'landmarks' or 'icp'; got {self.pair_method!r}")
        if len(self.match_gate_factors) == 0 or min(self.match_gate_factors) <= 0:
            raise InputError(
                f"match_gate_factors must be positive and non-empty; got {self.match_gate_factors}"
            )
        if self.min_matches < 3:
            raise InputError(f"min_matches must be >= 3; got {self.min_matches}")
        if (
            min(self.prior_error_m, self.prior_rotation_error_rad, self.prior_jitter_m, self.prior_jitter_rad)
            < 0
        ):
            raise InputError(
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


def variant(name: str) -> RegisterConfig:
    """The :class:`RegisterConfig` of a named ablation variant (see :data:`VARIANTS`)."""
    if name not in VARIANTS:
        raise InputError(f"unknown registration variant {name!r}; choose one of {', '.join(VARIANTS)}")
    return VARIANTS[name]
