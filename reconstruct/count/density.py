"""TODO: module docstring."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from reconstruct.check import InputError, check_points, check_positive

# Largest number of (mask point, centre) pairs evaluated densely at once in
# `gaussian_density`; bounds the temporary memory to about 100 MB.
_DENSE_PAIRS = 1 << 22
# Clusters with more centres than this are evaluated with a KD-tree instead of
# densely (only contributions within the truncation radius exist either way).
_DENSE_MAX_CENTRES = 512
# Points per KD-tree query batch for such clusters (bounds the pair arrays).
_SPARSE_CHUNK = 1 << 15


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
    pg = np.asarray(point_groups)
    cg = np.asarray(centre_groups)
    if pg.shape != (pts.shape[0],) or cg.shape != (ctr.shape[0],):
        raise InputError(
            "point_groups / centre_groups must hold one label per point / centre; "
            f"got {pg.shape} for {pts.shape[0]} points, {cg.shape} for {ctr.shape[0]} centres"
        )
    dens = np.zeros(pts.shape[0], dtype=np.float64)
    if pts.shape[0] == 0 or ctr.shape[0] == 0:
        return dens
    neg_half_inv_var = -0.5 / (s * s)
    cut2 = cut * cut

    labels, cg_inv = np.unique(cg, return_inverse=True)
    c_order = np.argsort(cg_inv, kind="stable")
    c_sorted = ctr[c_order]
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

    for k in range(labels.size):
        a0, a1 = p_bounds[k], p_bounds[k + 1]
        if a1 == a0:
            continue
        sel = p_order[a0:a1]
        C = c_sorted[c_bounds[k] : c_bounds[k + 1]]
        # Work relative to the cluster's first centre: mm-sized differences
        # keep full precision whatever the world offset.
        origin = C[0]
        Cl = C - origin
        P = pts[sel] - origin
        if C.shape[0] <= _DENSE_MAX_CENTRES:
            step = max(1, _DENSE_PAIRS // C.shape[0])
            out = np.empty(P.shape[0])
            # The exponent -|p - c|^2 / (2 sigma^2) = k (|p|^2 + |c|^2 - 2 p.c) as one matrix
            # product of (p, |p|^2, 1) and k (-2 c, 1, |c|^2): no (m, n, 3) difference array, and
            # exact enough at the cluster's mm scale.
            B = (
                np.column_stack([-2.0 * Cl, np.ones(len(Cl)), np.einsum("ij,ij->i", Cl, Cl)])
                * neg_half_inv_var
            )
            A = np.column_stack([P, np.einsum("ij,ij->i", P, P), np.ones(len(P))])
            lim = neg_half_inv_var * cut2  # the exponent at the cut-off
            for b0 in range(0, P.shape[0], step):
                e = A[b0 : b0 + step] @ B.T
                np.minimum(e, 0.0, out=e)
                far = e < lim
                np.exp(e, out=e)
                e[far] = 0.0
                out[b0 : b0 + step] = e.sum(axis=1)
            dens[sel] = out
        else:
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
            dens[sel] = out
    return dens
