"""Seed landmarks matched between two frames and rigidly fitted (:func:`register_landmarks`).

Landmarks are matched by a translation vote around the initial guess (:func:`translation_vote`),
then by mutual nearest neighbours under shrinking gates (:func:`mutual_matches`), each round followed
by an anisotropic, Huber-weighted rigid fit (:func:`rigid_fit`) whose Gauss-Newton Hessian is the
edge's information.  The fits still carry a small rotation bias, opposite to seed-point ICP's; the
pose graph's ring closures and prior edges absorb it (:mod:`reconstruct.register.posegraph`).

Conventions: camera frames are OpenCV (x right, y down, z forward), metres; ``T`` maps frame i's
camera frame into frame j's.  Information matrices follow Open3D's pose graph: its edge residual is
``log(inv(T) @ T_est)``, a right perturbation expressed in the *source* frame i, ordered (rotation,
translation).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from reconstruct import camera as cam
from reconstruct.register.landmarks import Landmarks


class LandmarkFit(NamedTuple):
    """Rigid fit of frame i's landmarks onto frame j's (:func:`register_landmarks`).

    T : (4, 4) maps frame i's camera frame into frame j's.
    information : (6, 6) information of ``T``, Open3D pose-graph convention (see the module docstring).
    pairs : (k, 2) int64 indices into i's and j's landmarks of the final matches.
    rmse : float, RMS distance of the Huber inliers after the fit, metres.
    mahalanobis_rms : float, their RMS Mahalanobis distance (about 1 when the covariances fit).
    """

    T: np.ndarray
    information: np.ndarray
    pairs: np.ndarray
    rmse: float
    mahalanobis_rms: float


def mutual_matches(a: np.ndarray, b: np.ndarray, gate: float) -> np.ndarray:
    """(k, 2) int64 index pairs of mutual nearest neighbours between points a (m, 3) and b (n, 3) closer
    than ``gate``."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros((0, 2), np.int64)
    da, ia = cKDTree(b).query(a)
    _, ib = cKDTree(a).query(b)
    k = np.nonzero((ib[ia] == np.arange(len(a))) & (da < gate))[0]
    return np.c_[k, ia[k]].astype(np.int64)


def translation_vote(
    a: np.ndarray,
    b: np.ndarray,
    *,
    radius: float,
    gate: float,
    axis: np.ndarray | None = None,
    axial_radius: float = 0.0,
) -> tuple[np.ndarray, int]:
    """The translation t that brings the most points of ``a + t`` within ``gate`` of a point of b.

    Candidates are the offsets ``b_l - a_k`` whose component across ``axis`` is at most ``radius`` and
    along it at most ``axial_radius`` (no axis: a ball of ``radius``).  Each is scored by the number of
    mutual matches under ``gate``; ties go to the shortest.  Returns ``(t (3,), score)``; ``(0, 0)``
    when there is no candidate.

    Branch and bound, with the same result as scoring every candidate in order of length: a mutual
    match of ``a + t`` and b under ``gate`` is a pair whose offset ``b_l - a_k`` lies within ``gate``
    of t, so the number of offsets there (one ball query over all offsets) bounds a candidate's score
    from above.  Candidates are scored by decreasing bound and the search stops at the first bound
    below the best score (equal bounds are scored only while they could win the tie).
    """
    if len(a) == 0 or len(b) == 0:
        return np.zeros(3), 0
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    tb = cKDTree(b)
    ax = None if axis is None else np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    reach = radius if ax is None else math.hypot(radius, axial_radius)
    slack = 1e-9 * gate + 1e-15  # rounding of the two ways an offset is formed
    # Every offset within reach + gate: the candidates (within reach) and what bounds their scores.
    near = tb.query_ball_point(a, reach + gate + slack)
    n_near = np.fromiter((len(nb) for nb in near), np.int64, len(a))
    if not n_near.any():
        return np.zeros(3), 0
    offs = b[np.concatenate([nb for nb in near if nb]).astype(np.int64)] - np.repeat(a, n_near, axis=0)
    cand = _vote_candidates(offs, ax, radius, axial_radius)
    if not len(cand):
        return np.zeros(3), 0
    bound = cKDTree(offs).query_ball_point(cand, gate + slack, return_length=True)
    bound = np.minimum(bound, min(len(a), len(b)))
    best_k, best_n = _best_candidate(a, b, tb, cand, bound, gate)
    if best_k < 0:
        return np.zeros(3), 0
    return cand[best_k], best_n


def _vote_candidates(
    offs: np.ndarray, ax: np.ndarray | None, radius: float, axial_radius: float
) -> np.ndarray:
    """The offsets (k, 3) within ``radius`` across the unit ``ax`` and ``axial_radius`` along it (no axis:
    within a ball of ``radius``), shortest first (ties: in input order)."""
    length = np.linalg.norm(offs, axis=1)
    if ax is not None:
        along = offs @ ax
        across = np.linalg.norm(offs - along[:, None] * ax, axis=1)
        is_cand = (across <= radius) & (np.abs(along) <= axial_radius)
    else:
        is_cand = length <= radius
    cand = offs[is_cand]
    return cand[np.argsort(length[is_cand], kind="stable")]


def _best_candidate(
    a: np.ndarray, b: np.ndarray, tb: cKDTree, cand: np.ndarray, bound: np.ndarray, gate: float
) -> tuple[int, int]:
    """Branch and bound of :func:`translation_vote`: ``(index into cand, score)`` of the best candidate.

    cand : (k, 3) candidates, shortest first; bound : (k,) upper bounds of their scores; tb : the tree
    of b.  ``(-1, 0)`` when no candidate scores.
    """
    ta = cKDTree(a)
    idx_a = np.arange(len(a))
    best_k, best_n = -1, 0
    for k in np.lexsort((np.arange(len(cand)), -bound)):
        if bound[k] < max(best_n, 1):
            break
        if bound[k] == best_n and k > best_k:
            continue  # can at most tie with a shorter candidate
        t = cand[k]
        da, ia = tb.query(a + t)  # mutual nearest neighbours of a + t and b, both trees built once
        _, ib = ta.query(b - t)
        n = int(np.count_nonzero((ib[ia] == idx_a) & (da < gate)))
        if n > best_n or (n == best_n and n > 0 and k < best_k):
            best_k, best_n = int(k), n
    return best_k, best_n


def _skew(v: np.ndarray) -> np.ndarray:
    """(k, 3, 3) cross-product matrices of the rows of v (k, 3): ``_skew(v)[k] @ x == cross(v[k], x)``."""
    z = np.zeros(len(v))
    return np.stack(
        [
            np.stack([z, -v[:, 2], v[:, 1]], 1),
            np.stack([v[:, 2], z, -v[:, 0]], 1),
            np.stack([-v[:, 1], v[:, 0], z], 1),
        ],
        1,
    )


def _normal_equations(T, a, b, cov_a, cov_b, huber):
    """Huber-weighted Gauss-Newton normal equations of :func:`rigid_fit` at ``T``: ``(H (6, 6), g (6,),
    residuals e = T @ a - b (k, 3), Mahalanobis lengths m (k,))``."""
    R = T[:3, :3]
    q = a @ R.T + T[:3, 3]
    W = np.linalg.inv(R @ cov_a @ R.T + cov_b)
    e = q - b
    We = (W @ e[:, :, None])[:, :, 0]
    m = np.sqrt(np.einsum("ni,ni->n", e, We))
    wgt = 1.0 / np.maximum(1.0, m / huber)
    # Right perturbation in frame i: q = R (a + w x a + v) + t, dq/d(w, v) = R [-skew(a) | I].
    J = np.concatenate([R @ -_skew(a), np.broadcast_to(R, (len(a), 3, 3))], axis=2)
    WJ = W @ J * wgt[:, None, None]
    H = np.tensordot(J, WJ, axes=([0, 1], [0, 1]))
    H = 0.5 * (H + H.T)
    g = np.tensordot(WJ, e, axes=([0, 1], [0, 1]))
    return H, g, e, m


class RigidFit(NamedTuple):
    """Result of :func:`rigid_fit`.

    T : (4, 4) the fitted transform; information : (6, 6) the Huber-weighted Gauss-Newton Hessian in
    Open3D's pose-graph convention (right perturbation in frame i, rotation first); residuals : (k, 3)
    ``T @ a - b``, metres; mahalanobis : (k,) their Mahalanobis lengths.
    """

    T: np.ndarray
    information: np.ndarray
    residuals: np.ndarray
    mahalanobis: np.ndarray


def rigid_fit(
    a: np.ndarray,
    b: np.ndarray,
    cov_a: np.ndarray,
    cov_b: np.ndarray,
    T_init: np.ndarray,
    *,
    huber: float = 2.0,
    iterations: int = 10,
) -> RigidFit:
    """Anisotropic, Huber-weighted rigid fit ``b ≈ T @ a`` (Gauss-Newton on SE(3) from ``T_init``).

    a, b : (k, 3) matched points; cov_a, cov_b : (k, 3, 3) their covariances (the residual of pair k
    has covariance ``R cov_a R^T + cov_b``).  See :class:`RigidFit`.
    """
    T = np.asarray(T_init, dtype=np.float64).copy()
    for _ in range(int(iterations)):
        H, g, _, _ = _normal_equations(T, a, b, cov_a, cov_b, huber)
        dx = -np.linalg.solve(H + 1e-12 * np.trace(H) * np.eye(6), g)
        T = T @ cam.small_transform(dx[:3], dx[3:])
        if np.linalg.norm(dx[:3]) < 1e-10 and np.linalg.norm(dx[3:]) < 1e-11:
            break
    H, _, e, m = _normal_equations(T, a, b, cov_a, cov_b, huber)
    return RigidFit(T, H, e, m)


def register_landmarks(
    la: Landmarks,
    lb: Landmarks,
    T_init: np.ndarray,
    *,
    vote_radius: float,
    gates: tuple[float, ...],
    vote_depth: float = 0.0,
    huber: float = 2.0,
    min_matches: int = 8,
) -> LandmarkFit | None:
    """Match frame i's landmarks ``la`` to frame j's ``lb`` and fit ``T`` (i -> j); None when too few match.

    The translation vote (:func:`translation_vote`: ``vote_radius`` across frame j's optical axis,
    ``vote_depth`` along it, gate ``gates[0]``) corrects ``T_init``; then for each gate in turn the mutual
    nearest neighbours under it are fitted (:func:`rigid_fit`).  All lengths in metres.
    """
    T = np.asarray(T_init, dtype=np.float64).copy()
    if len(la) < min_matches or len(lb) < min_matches:
        return None
    if vote_radius > 0:
        t, n = translation_vote(
            cam.transform(T, la.centres),
            lb.centres,
            radius=vote_radius,
            gate=gates[0],
            axis=np.array([0.0, 0.0, 1.0]),
            axial_radius=max(vote_depth, vote_radius),
        )
        if n < min_matches:
            return None
        T = cam.rigid(None, t) @ T
    pairs = np.zeros((0, 2), np.int64)
    H = np.zeros((6, 6))
    e = np.zeros((0, 3))
    m = np.zeros(0)
    for gate in gates:
        pairs = mutual_matches(cam.transform(T, la.centres), lb.centres, gate)
        if len(pairs) < min_matches:
            return None
        i, j = pairs[:, 0], pairs[:, 1]
        T, H, e, m = rigid_fit(la.centres[i], lb.centres[j], la.cov[i], lb.cov[j], T, huber=huber)
    inl = m <= huber
    if not inl.any():
        return None
    rmse = float(np.sqrt(np.mean(np.sum(e[inl] ** 2, axis=1))))
    return LandmarkFit(T, H, pairs, rmse, float(np.sqrt(np.mean(m[inl] ** 2))))
