"""TODO: module docstring."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from reconstruct.check import InputError, check_points, check_positive, check_values

# Neighbours fetched per surviving point by the k-nearest pre-filter of
# `local_maxima_indices` (the point itself included).  Any value gives the same
# result; it only trades query time against exact radius searches.
_PREFILTER_K = 8
# Offsets (in cells) of the grids used by `_grid_prefilter`.
_GRID_SHIFTS = (0.0, 0.5)


# --------------------------------------------------------------------------- #
# Algorithm 1
# --------------------------------------------------------------------------- #
def local_maxima_indices(
    points: np.ndarray,
    density: np.ndarray,
    radius: float,
    *,
    groups: np.ndarray | None = None,
    workers: int = -1,
) -> np.ndarray:
    """Indices of the local maxima found by the paper's Algorithm 1, in order found.

    Algorithm 1 ("Find Cluster Local Maxima"), with this exact contract:

    * all points start unvisited; repeatedly the unvisited point ``s`` with the
      highest density is taken (equal densities: lowest index first) and
      marked visited;
    * its neighbours ``R`` are the *other* points of the whole cloud (visited or
      not, duplicates of ``s`` included) at Euclidean distance ``<= radius``,
      evaluated in float64 as ``sum((p - s)**2) <= radius**2``;
    * ``s`` is a local maximum iff ``D(s) > D(p)`` for every ``p`` in ``R``
      (strict; a point with no neighbour is a maximum);
    * every point of ``R`` is marked visited, maximum or not.

    Two deliberate readings of the pseudocode: the paper writes
    ``0 < |s - p| < r``; here the boundary is included (``<=``) and a duplicate
    of ``s`` (distance 0, another index) counts as a neighbour, so exact
    duplicates never both become maxima.

    Implementation: with the strict comparison and neighbours taken from all of
    ``M``, the visited bookkeeping never changes which points are maxima.  A
    strict local maximum ``i`` cannot be marked visited by an earlier ``s``
    (that ``s`` would be a neighbour with ``D(s) >= D(i)``), so it is always
    examined and accepted; every other point fails the test whenever it is
    examined.  Algorithm 1 therefore returns exactly the points that are
    strictly denser than all their neighbours, in the order of a stable sort
    by decreasing density -- which is what this function computes: two cheap
    pre-filters (a grid with cells smaller than the radius, then a k-nearest
    query) discard points that have a neighbour at least as dense, and an
    exact KD-tree radius search decides the survivors.  ``tests/test_count.py``
    checks it against a literal transcription of the pseudocode.

    Parameters
    ----------
    points : (n, 3) float, metres
        The cloud ``M``.
    density : (n,) float
        ``D(p)`` for every point; any finite values (units irrelevant).
    radius : float, metres
        Suppression radius ``r`` (> 0).
    groups : (n,) int, optional
        Group (cluster) label per point.  When given, neighbours are only
        points of the same group, i.e. Algorithm 1 runs independently on every
        group; the indices are still returned in global density order.
    workers : int
        Threads for the KD-tree queries (-1: all cores).  Does not change the
        result.

    Returns
    -------
    (l,) int64
        Indices into ``points`` of the maxima, in the order Algorithm 1 finds
        them (decreasing density, ties by increasing index).
    """
    pts = check_points(points, what="points")
    dens = check_values(density, pts.shape[0], what="density")
    r = check_positive(radius, what="radius")
    n = pts.shape[0]
    if n == 0:
        return np.empty(0, dtype=np.int64)
    if groups is None:
        gi = np.zeros(n, dtype=np.int64)
    else:
        g = np.asarray(groups)
        if g.shape != (n,) or g.dtype.kind not in "iu":
            raise InputError(
                f"groups must be an (n,) integer array with n = {n}; got shape {g.shape}, dtype {g.dtype}"
            )
        gi = g.astype(np.int64, copy=False)
        if not (gi.min() >= 0 and gi.max() < n and np.bincount(gi).all()):  # not already 0 .. k-1
            _, gi = np.unique(g, return_inverse=True)
            gi = gi.astype(np.int64, copy=False)

    # Every stage below only discards points that have another point of their
    # group within `r` at least as dense: such a point can never be a maximum.
    alive = _grid_prefilter(pts, dens, gi, r)
    cand = np.flatnonzero(alive)
    if cand.size == 0:
        return cand.astype(np.int64)
    # Groups are separated along a 4th axis (4 r per group): points of other
    # groups are never within r, so the searches only return candidates'
    # own group.  Same-group differences along it are exactly 0.
    tree_pts = pts if groups is None else np.column_stack([pts, gi * (4.0 * r)])
    # Only a point at least as dense as a candidate of its group can beat one:
    # the tree holds those points alone (a quarter of a paper-tier cloud).
    floor = np.full(int(gi.max()) + 1, np.inf)
    np.minimum.at(floor, gi[cand], dens[cand])
    sub = np.flatnonzero(dens >= floor[gi])
    tree = cKDTree(tree_pts[sub], balanced_tree=False, compact_nodes=False)
    # KD-tree searches use a slightly larger radius; membership is then decided
    # by `_beaten`, so that "within r" has one definition everywhere.
    search_r = r * (1.0 + 1e-9)
    k = min(_PREFILTER_K, sub.size)
    if k > 1:
        _, nbr = tree.query(tree_pts[cand], k=k, distance_upper_bound=search_r, workers=workers)
        nbr = np.where(nbr < sub.size, sub[np.minimum(nbr, sub.size - 1)], cand[:, None])  # missing -> itself
        owner = np.broadcast_to(cand[:, None], nbr.shape)
        beaten = _beaten(pts, dens, gi, r, owner.ravel(), nbr.ravel()).reshape(nbr.shape)
        cand = cand[~beaten.any(axis=1)]
    if cand.size:
        # Exact pass over all neighbours.
        hits = tree.query_ball_point(tree_pts[cand], search_r, workers=workers, return_sorted=False)
        lens = np.fromiter((len(h) for h in hits), dtype=np.int64, count=cand.size)
        flat = sub[np.fromiter((j for h in hits for j in h), dtype=np.int64, count=int(lens.sum()))]
        owner = np.repeat(cand, lens)
        not_max = np.zeros(n, dtype=bool)
        not_max[owner[_beaten(pts, dens, gi, r, owner, flat)]] = True
        cand = cand[~not_max[cand]]
    order = np.lexsort((cand, -dens[cand]))  # decreasing density, then index
    return cand[order].astype(np.int64, copy=False)


def _beaten(
    pts: np.ndarray,
    dens: np.ndarray,
    groups: np.ndarray,
    radius: float,
    i: np.ndarray,
    j: np.ndarray,
) -> np.ndarray:
    """For index pairs (i, j): is ``j`` another point of ``i``'s group within
    ``radius`` of it with ``D(j) >= D(i)`` (so ``i`` is not a maximum)?"""
    diff = pts[j] - pts[i]
    within = np.einsum("ij,ij->i", diff, diff) <= radius * radius
    return within & (j != i) & (groups[j] == groups[i]) & (dens[j] >= dens[i])


def _grid_prefilter(pts: np.ndarray, dens: np.ndarray, groups: np.ndarray, radius: float) -> np.ndarray:
    """Boolean mask of the points that may still be local maxima.

    Cubic cells of side ``h < radius / sqrt(3)`` have a diagonal below the
    radius, so any two points sharing a cell (and a group) are neighbours; only
    a cell's unique densest point can be a maximum.  Two grids shifted by half
    a cell are used.  Returns all True when the cell keys would overflow
    int64 (the filter only speeds things up).
    """
    n = pts.shape[0]
    alive = np.ones(n, dtype=bool)
    if n < 2:
        return alive
    lo = pts.min(axis=0)
    # Margin for rounding in (x - lo) / h: a few ulps of the largest coordinate.
    slack = 64.0 * float(np.spacing(np.abs(pts).max()))
    h = (radius - slack) / math.sqrt(3.0) * (1.0 - 1e-9)
    if not h > 0.0:
        return alive
    scaled = (pts - lo) / h
    span = scaled.max(axis=0) + 2.0
    n_groups = float(groups.max()) + 1.0
    if float(np.prod(span)) * n_groups >= 2.0**62:
        return alive
    ext = span.astype(np.int64)
    for shift in _GRID_SHIFTS:
        q = np.floor(scaled + shift).astype(np.int64)
        key = ((groups * ext[0] + q[:, 0]) * ext[1] + q[:, 1]) * ext[2] + q[:, 2]
        order = np.argsort(key)  # order within a cell is irrelevant: not a stable sort (4x faster)
        ks = key[order]
        ds = dens[order]
        starts = np.flatnonzero(np.concatenate([[True], ks[1:] != ks[:-1]]))
        sizes = np.diff(np.append(starts, n))
        top = ds == np.repeat(np.maximum.reduceat(ds, starts), sizes)
        n_top = np.add.reduceat(top.astype(np.int64), starts)
        unique_top = np.empty(n, dtype=bool)
        unique_top[order] = top & (np.repeat(n_top, sizes) == 1)
        alive &= unique_top
    return alive


def local_maxima(points: np.ndarray, density: np.ndarray, radius: float) -> np.ndarray:
    """Local maxima of ``density`` over ``points`` (the paper's Algorithm 1).

    See `local_maxima_indices` for the exact contract (strict ``>``,
    neighbours at distance ``<= radius`` taken from the whole cloud, ties by
    lower index first).

    Parameters
    ----------
    points : (n, 3) float, metres
    density : (n,) float
    radius : float, metres, > 0

    Returns
    -------
    (l, 3) float64, metres
        The maxima in the order Algorithm 1 finds them; (0, 3) for empty input.
    """
    idx = local_maxima_indices(points, density, radius)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return pts[idx].copy()
