"""Point-to-plane ICP between two frames' clouds, the paper's pairwise step (``pair_method="icp"``).

:func:`prepare_icp_cloud` downsamples one frame's points (seed points or all of them) once;
:func:`icp_clouds` runs coarse-to-fine point-to-plane ICP (Open3D) between two prepared clouds
and derives the edge's information from its final correspondences (:func:`plane_information`).
Transforms map the source camera frame into the target camera frame; information matrices follow
Open3D's pose-graph convention (a perturbation in the source frame, rotation first).
"""

from __future__ import annotations

import contextlib
from typing import NamedTuple

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from reconstruct import camera as cam
from reconstruct.check import InputError, check_points, shape_text
from reconstruct.register.config import RegisterConfig
from reconstruct.register.pair import PairResult


class IcpCloud(NamedTuple):
    """A frame's cloud prepared for ICP (:func:`prepare_icp_cloud`).

    target : open3d PointCloud, voxel-downsampled, at most ``max_target_points``, with normals
        (the dense side: ICP's target, point-to-plane).
    source : open3d PointCloud, a random subset of ``target`` of at most ``max_points``
        (the sparse side: ICP's source; the cost of ICP grows with it).
    """

    target: object
    source: object


def _subset(pcd, n: int, seed: int):
    """``pcd`` itself when it has at most ``n`` points, else a random subset of ``n`` (generator ``seed``),
    in the points' order."""
    if len(pcd.points) <= n:
        return pcd
    keep = np.sort(np.random.default_rng(seed).choice(len(pcd.points), n, replace=False))
    return pcd.select_by_index(keep.tolist())


def prepare_icp_cloud(points: np.ndarray, config: RegisterConfig | None = None) -> IcpCloud:
    """Downsample one frame's points for ICP; see :class:`IcpCloud`.

    points : (n, 3) float, metres, camera frame.  Voxel size ``config.voxel_m``;
    the caps keep deterministic random subsets; normals from the neighbours
    within ``normal_radius_m`` (at most ``normal_max_nn``).
    """
    config = RegisterConfig() if config is None else config
    pts = np.asarray(points, dtype=np.float64)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    if config.voxel_m > 0 and len(pts):
        pcd = pcd.voxel_down_sample(config.voxel_m)
    pcd = _subset(pcd, config.max_target_points, 0)
    if len(pcd.points):
        pcd.estimate_normals(
            o3d.geometry.KDTreeSearchParamHybrid(radius=config.normal_radius_m, max_nn=config.normal_max_nn)
        )
    return IcpCloud(pcd, _subset(pcd, config.max_points, 1))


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
    """Open3D on one thread inside the block, so that ICP gives the same bytes in every run.

    Open3D's ICP sums correspondences on OpenMP threads in whatever order they finish, so on several
    threads its result differs in the last bit from run to run (see docs/notes/registration.md).
    """
    prev = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(1)
    try:
        yield
    finally:
        o3d.utility.set_max_threads(prev)


def icp_clouds(
    src: IcpCloud, dst: IcpCloud, T_init: np.ndarray, config: RegisterConfig | None = None
) -> PairResult:
    """Coarse-to-fine point-to-plane ICP of ``src.source`` onto ``dst.target`` (:func:`prepare_icp_cloud`).

    The information is :func:`plane_information` of the final correspondences (source points with a
    target within the final distance), with their RMS point-to-plane residual as standard deviation
    (floored at a tenth of that distance) and one independent measurement per occupied seed-radius voxel
    of the matched source points: stereo errors are correlated over a seed (block matching, and the
    depth smeared across the seed's edges), so its thousands of points are not independent.
    """
    config = RegisterConfig() if config is None else config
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
    src_pts: np.ndarray, dst_pts: np.ndarray, T_init: np.ndarray, config: RegisterConfig | None = None
) -> PairResult:
    """Point-to-plane ICP of two point sets, each in its own camera frame.

    src_pts, dst_pts : (n, 3) / (m, 3) float, metres (e.g. high-confidence seed points).
    T_init : (4, 4) initial guess of the source-to-target transform (the refined prior
    ``inv(T_j) @ T_i``).  Both sets are downsampled and get normals as in :func:`prepare_icp_cloud`;
    ICP runs at the distances ``config.icp_distances_m`` in turn (coarse to fine).

    Point-to-plane rather than point-to-point: a seed is a smooth, strongly
    curved ellipsoid seen by two cameras that sample its surface at different
    places; the tangent-plane residual does not pull source points onto the
    target's samples and converges in a few iterations.
    """
    config = RegisterConfig() if config is None else config
    src_pts = check_points(src_pts, what="src_pts")
    dst_pts = check_points(dst_pts, what="dst_pts")
    T_init = np.asarray(T_init, dtype=np.float64)
    if T_init.shape != (4, 4):
        raise InputError(f"T_init must be (4, 4); got shape {shape_text(T_init.shape)}")
    return icp_clouds(prepare_icp_cloud(src_pts, config), prepare_icp_cloud(dst_pts, config), T_init, config)
