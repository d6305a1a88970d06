"""The per-cluster 3D Gaussian density of the counting stage.

Every detected seed centre is a unit impulse, smoothed by an isotropic 3D Gaussian; the density
at a point sums the impulses of the point's own cluster only.  `gaussian_density` is the fast
version (a matrix product per cluster, or a KD-tree for large clusters); `gaussian_density_brute`
is the plain definition it is tested against.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from reconstruct.check import check_labels, check_points, check_positive

# Largest number of (mask point, centre) pairs evaluated densely at once in
# `gaussian_density`; bounds the temporary memory to about 100 MB.
_DENSE_PAIRS = 1 << 22
# Clusters with more centres than this are evaluated with a KD-tree instead of
# densely (only contributions within the truncation radius exist either way).
_DENSE_MAX_CENTRES = 512
# Points per KD-tree query batch for such clusters (bounds the pair arrays).
_SPARSE_CHUNK = 1 << 15


class _ByCluster(NamedTuple):
    """Points and centres sorted by cluster: cluster ``k`` owns ``points[p_order[p_bounds[k] :
    p_bounds[k + 1]]]`` and ``centres[c_bounds[k] : c_bounds[k + 1]]``."""

    p_order: np.ndarray
    """Indices of the points that have centres in their cluster, grouped by cluster, each group
    in input order."""
    p_bounds: np.ndarray
    """(k + 1,) int: group boundaries in ``p_order``."""
    centres: np.ndarray
    """(n, 3) float64: the centres, grouped by cluster (stable)."""
    c_bounds: np.ndarray
    """(k + 1,) int: group boundaries in ``centres``."""


# --------------------------------------------------------------------------- #
# Density
# --------------------------------------------------------------------------- #
def gaussian_density(
    points: np.ndarray,
    point_groups: np.ndarray,
    centres: np.ndarray,
    centre_groups: np.ndarray,
    sigma: float,
    *,
    truncate: float = 4.0,
) -> np.ndarray:
    """Per-cluster density of unit impulses at ``centres``, smoothed by a 3D Gaussian.

    ``D(p) = sum_{c in cluster(p), |p - c| <= truncate * sigma} exp(-|p - c|^2 / (2 sigma^2))``

    The Gaussian's normalisation ``(2 pi sigma^2)^(-3/2)`` is left out: it
    scales all densities alike and so cannot move a maximum; without it a
    centre contributes 1 at its own position, so ``D`` reads as "number of
    detections nearby".  Contributions beyond ``truncate`` sigmas (4: below
    ``exp(-8) = 3.4e-4``) are dropped, as in ``scipy.ndimage.gaussian_filter``.

    Parameters
    ----------
    points : (m, 3) float, metres
        Where to evaluate ``D``.
    point_groups : (m,) int
        Cluster label of every point; only centres with the same label count.
    centres : (n, 3) float, metres
    centre_groups : (n,) int
    sigma : float, metres, > 0
    truncate : float, > 0

    Returns
    -------
    (m,) float64
    """
    pts = check_points(points, what="points")
    ctr = check_points(centres, what="centres")
    s = check_positive(sigma, what="sigma")
    cut = check_positive(truncate, what="truncate") * s
    pg = check_labels(point_groups, pts.shape[0], what="point_groups")
    cg = check_labels(centre_groups, ctr.shape[0], what="centre_groups")
    dens = np.zeros(pts.shape[0], dtype=np.float64)
    if pts.shape[0] == 0 or ctr.shape[0] == 0:
        return dens
    neg_half_inv_var = -0.5 / (s * s)
    groups = _by_cluster(pg, ctr, cg)
    for k in range(groups.p_bounds.size - 1):
        sel = groups.p_order[groups.p_bounds[k] : groups.p_bounds[k + 1]]
        if sel.size:
            C = groups.centres[groups.c_bounds[k] : groups.c_bounds[k + 1]]
            dens[sel] = _cluster_density(pts[sel], C, neg_half_inv_var, cut)
    return dens


def _cluster_density(P: np.ndarray, C: np.ndarray, neg_half_inv_var: float, cut: float) -> np.ndarray:
    """Density at ``P`` (m, 3) of the centres ``C`` (n, 3) of one cluster, densely or (for a
    large cluster) with KD-trees."""
    # Work relative to the cluster's first centre: mm-sized differences
    # keep full precision whatever the world offset.
    origin = C[0]
    evaluate = _dense_cluster_density if C.shape[0] <= _DENSE_MAX_CENTRES else _sparse_cluster_density
    return evaluate(P - origin, C - origin, neg_half_inv_var, cut)


def _by_cluster(pg: np.ndarray, ctr: np.ndarray, cg: np.ndarray) -> _ByCluster:
    """Group points (labels ``pg``) and centres (``ctr``, labels ``cg``) by cluster label."""
    labels, cg_inv = np.unique(cg, return_inverse=True)
    c_order = np.argsort(cg_inv, kind="stable")
    c_bounds = np.concatenate([[0], np.cumsum(np.bincount(cg_inv, minlength=labels.size))])

    pos = np.searchsorted(labels, pg)
    pos_clip = np.minimum(pos, labels.size - 1)
    has_centres = labels[pos_clip] == pg
    p_idx = np.flatnonzero(has_centres)
    p_lab = pos_clip[p_idx]
    # Stable, so each cluster's points keep input order; 16-bit labels sort by radix (O(n)).
    p_key = p_lab.astype(np.int16) if labels.size <= np.iinfo(np.int16).max else p_lab
    p_order = p_idx[np.argsort(p_key, kind="stable")]
    p_bounds = np.concatenate([[0], np.cumsum(np.bincount(p_lab, minlength=labels.size))])
    return _ByCluster(p_order, p_bounds, ctr[c_order], c_bounds)


def _dense_cluster_density(P: np.ndarray, Cl: np.ndarray, neg_half_inv_var: float, cut: float) -> np.ndarray:
    """Density at ``P`` (m, 3) of the centres ``Cl`` (n, 3) of one cluster, all pairs evaluated.

    The exponent ``-|p - c|^2 / (2 sigma^2) = k (|p|^2 + |c|^2 - 2 p.c)`` is one matrix product
    of ``(p, |p|^2, 1)`` and ``k (-2 c, 1, |c|^2)``: no (m, n, 3) difference array, and exact
    enough at the cluster's mm scale (coordinates relative to the cluster).
    """
    step = max(1, _DENSE_PAIRS // Cl.shape[0])
    out = np.empty(P.shape[0])
    B = np.column_stack([-2.0 * Cl, np.ones(len(Cl)), np.einsum("ij,ij->i", Cl, Cl)]) * neg_half_inv_var
    A = np.column_stack([P, np.einsum("ij,ij->i", P, P), np.ones(len(P))])
    lim = neg_half_inv_var * (cut * cut)  # the exponent at the cut-off
    for b0 in range(0, P.shape[0], step):
        e = A[b0 : b0 + step] @ B.T
        np.minimum(e, 0.0, out=e)
        far = e < lim
        np.exp(e, out=e)
        e[far] = 0.0
        out[b0 : b0 + step] = e.sum(axis=1)
    return out


def _sparse_cluster_density(P: np.ndarray, Cl: np.ndarray, neg_half_inv_var: float, cut: float) -> np.ndarray:
    """Density at ``P`` (m, 3) of the centres ``Cl`` (n, 3) of one large cluster: only the pairs
    within ``cut`` (found with KD-trees, in batches of ``_SPARSE_CHUNK`` points) are evaluated."""
    c_tree = cKDTree(Cl)
    out = np.empty(P.shape[0])
    for b0 in range(0, P.shape[0], _SPARSE_CHUNK):
        chunk = P[b0 : b0 + _SPARSE_CHUNK]
        pairs = cKDTree(chunk).sparse_distance_matrix(c_tree, cut, output_type="ndarray")
        d = pairs["v"]
        out[b0 : b0 + chunk.shape[0]] = np.bincount(
            pairs["i"],
            weights=np.exp(neg_half_inv_var * d * d),
            minlength=chunk.shape[0],
        )
    return out


# --------------------------------------------------------------------------- #
# Reference implementation (the test oracle)
# --------------------------------------------------------------------------- #
def gaussian_density_brute(
    P: np.ndarray,
    p_lab: np.ndarray,
    C: np.ndarray,
    c_lab: np.ndarray,
    sigma: float,
    truncate: float = 4.0,
) -> np.ndarray:
    """`gaussian_density` by its definition: every (point, centre) pair, O(m n) memory; for tests.

    Parameters
    ----------
    P : (m, 3) float, metres
    p_lab : (m,) int
    C : (n, 3) float, metres
    c_lab : (n,) int
    sigma : float, metres
    truncate : float

    Returns
    -------
    (m,) float64
        Sum over same-label centres within ``truncate * sigma`` of ``exp(-d^2 / (2 sigma^2))``.
    """
    d2 = ((P[:, None, :] - C[None, :, :]) ** 2).sum(axis=2)
    w = np.exp(-d2 / (2.0 * sigma**2))
    w[d2 > (truncate * sigma) ** 2] = 0.0
    w[p_lab[:, None] != c_lab[None, :]] = 0.0
    return w.sum(axis=1)
