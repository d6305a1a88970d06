"""Global registration of per-frame point clouds (the paper's "Global Registration")."""

from reconstruct.register.config import VARIANTS, RegisterConfig, variant
from reconstruct.register.driver import EdgeResult, Registration, register
from reconstruct.register.frames import RegFrame, frame_from_depth, make_frame
from reconstruct.register.graph import GraphEdge, frame_graph
from reconstruct.register.icp import Cloud, icp_clouds, pairwise_icp, plane_information, prepare_cloud
from reconstruct.register.landmarks import (
    LandmarkConfig,
    Landmarks,
    boundary_distance,
    empty_landmarks,
    fit_seed,
    fit_seeds,
    frame_landmarks,
    label_image,
    pixels_from_points,
    silhouette_edges,
    silhouette_incidence,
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
from reconstruct.register.shift import MaskShift, ShiftResult, mask_shift, shift_search, splat_mask

__all__ = [
    "LandmarkConfig",
    "Landmarks",
    "empty_landmarks",
    "pixels_from_points",
    "label_image",
    "boundary_distance",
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
    "splat_mask",
    "shift_search",
    "PairResult",
    "correction",
    "landmark_pair",
    "Cloud",
    "prepare_cloud",
    "plane_information",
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
