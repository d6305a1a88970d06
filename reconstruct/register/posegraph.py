"""The pose graph: constraints between frames, their information, and the global optimisation.

:func:`optimize_pose_graph` runs Open3D's Levenberg-Marquardt over :class:`Constraint` edges,
odometry certain, loop closures uncertain (Open3D's line process, whose constant
:func:`line_process_distance` sets).  Without the graph (``no-final-opt``) the odometry constraints
are chained from frame 0 (:func:`chain_poses`).  Either way :func:`anchor_to_priors` returns the
poses in the priors' world frame, since a pose graph fixes them only up to one global rigid motion.

Why prior edges.  A constant hand-eye error E hardly changes relative rotations (by
``2 sin(beta / 2) |E|`` for frames beta apart) while it moves relative translations by millimetres.
Seed geometry is the opposite: the panicle is nearly a cylinder, so the rotation about its axis is
the pairwise step's weakest and most biased direction (stereo clouds bend towards their camera, see
:mod:`reconstruct.register.landmarks`), while translations come out well.  So every measured edge is
fused with the prior relative pose ``inv(T_j) @ T_i`` (:func:`prior_information`,
:func:`fuse_relative`), and all information matrices are in metres^-2 / rad^-2 so that the two kinds
of evidence weigh against each other.

Conventions: ``T_ij = inv(T_j) @ T_i`` maps frame i's camera frame into frame j's, as Open3D's edge
``transformation`` maps source into target.  Information matrices are Open3D's pose-graph
convention: its edge residual is ``log(inv(T_edge) @ T_ij)``, a perturbation in the source frame,
ordered (rotation, translation).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import open3d as o3d

from reconstruct import camera as cam
from reconstruct.check import InputError
from reconstruct.register.config import RegisterConfig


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
    ``max_correspondence_distance`` sets Open3D's line-process constant (:func:`line_process_distance`).
    Raises :class:`InputError` for a constraint that does not join two distinct nodes.
    """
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
            raise InputError(f"constraint ({c.i}, {c.j}) does not join two distinct nodes of 0..{n - 1}")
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
    :class:`InputError` when the constraints do not connect every node.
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
        raise InputError(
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


def prior_information(T_i: np.ndarray, T_j: np.ndarray, config: RegisterConfig | None = None) -> np.ndarray:
    """(6, 6) information of the prior relative pose ``inv(T_j) @ T_i`` (Open3D pose-graph convention).

    Error model of arm-kinematics poses ``T_true @ E @ J``: a constant hand-eye error E (rotation
    ``prior_rotation_error_rad``, translation ``prior_error_m``) and per-pose jitter J (``prior_jitter_rad``,
    ``prior_jitter_m`` per axis).  E cancels in a relative pose up to the conjugation
    ``inv(E) @ T_ij @ E``, whose rotation is off by about ``2 sin(beta / 2) |E_rot|`` and translation by
    ``2 sin(beta / 2) |E_t| + |E_rot| |t_ij|`` for frames beta apart and |t_ij| apart.  Those norms over
    ``sqrt(3)`` (per axis) plus the two poses' jitter (``sqrt(2)`` x) are the isotropic per-axis standard
    deviations of rotation and translation: ``diag(1 / s_r^2 (x3), 1 / s_t^2 (x3))``.
    """
    config = RegisterConfig() if config is None else config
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
