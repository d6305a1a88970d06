"""The paper's Algorithm 1 ("Find Cluster Local Maxima") over a point cloud with a density.

Contract (the one `local_maxima_indices` and `algorithm1_literal` share):

* all points start unvisited; repeatedly the unvisited point ``s`` with the highest density is
  taken (equal densities: lowest index first) and marked visited;
* its neighbours ``R`` are the *other* points of the whole cloud (visited or not, duplicates of
  ``s`` included) at Euclidean distance ``<= radius``, evaluated in float64 as
  ``sum((p - s)**2) <= radius**2``;
* ``s`` is a local maximum iff ``D(s) > D(p)`` for every ``p`` in ``R`` (strict; a point with no
  neighbour is a maximum);
* every point of ``R`` is marked visited, maximum or not.

Two deliberate readings of the pseudocode: the paper writes ``0 < |s - p| < r``; here the
boundary is included (``<=``) and a duplicate of ``s`` (distance 0, another index) counts as a
neighbour, so exact duplicates never both become maxima.

Why the fast version needs no visited set: with the strict comparison and neighbours taken from
all of ``M``, the visited bookkeeping never changes which points are maxima.  A strict local
maximum ``i`` cannot be marked visited by an earlier ``s`` (that ``s`` would be a neighbour with
``D(s) >= D(i)``), so it is always examined and accepted; every other point fails the test
whenever it is examined.  Algorithm 1 therefore returns exactly the points that are strictly
denser than all their neighbours, in the order of a stable sort by decreasing density.
`local_maxima_indices` computes that set: two cheap pre-filters (a grid with cells smaller than
the radius, then a k-nearest query) discard points that have a neighbour at least as dense, and
an exact KD-tree radius search decides the survivors.  `algorithm1_literal` is the line-by-line
transcription it is tested against.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from reconstruct.check import check_labels, check_points, check_positive, check_values

# Neighbours fetched per surviving point by the k-nearest pre-filter of
# `local_maxima_indices` (the point itself included).  Any value gives the same
# result; it only trades query time against exact radius searches.
_PREFILTER_K = 8
# Offsets (in cells) of the grids used by `_grid_prefilter`.
_GRID_SHIFTS = (0.0, 0.5)


class _Neighbourhood(NamedTuple):
    """The cloud, its densities and group indices, and a KD-tree over the points that may beat a
    candidate (see `_denser_index`)."""

    pts: np.ndarray
    """(n, 3) float64: the cloud."""
    dens: np.ndarray
    """(n,) float64: its densities."""
    groups: np.ndarray
    """(n,) int64: group index 0 .. k-1 per point."""
    radius: float
    """Suppression radius."""
    tree: cKDTree
    """KD-tree over ``tree_pts[sub]``."""
    tree_pts: np.ndarray
    """(n, 3) or (n, 4) float64: the points as the tree sees them (groups along a 4th axis)."""
    sub: np.ndarray
    """(t,) int64: indices of the points in the tree."""
    search_r: float
    """Radius of the KD-tree searches (slightly above ``radius``)."""
    workers: int
    """Threads for the KD-tree queries."""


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

    The contract (strict ``>``, neighbours at distance ``<= radius`` taken from the whole cloud,
    ties by lower index first) and why this fast version equals the pseudocode are in the module
    docstring.

    Parameters
    ----------
    points : (n, 3) float, metres
        The cloud ``M``.
    density : (n,) float
        ``D(p)`` for every point; any finite values (units irrelevant).
    radius : float, metres
        Suppression radius ``r`` (> 0).
    groups : (n,) int, optional
        Group (cluster) label per point.  When given, neighbours are only points of the same
        group, i.e. Algorithm 1 runs independently on every group; the indices are still
        returned in global density order.
    workers : int
        Threads for the KD-tree queries (-1: all cores).  Does not change the result.

    Returns
    -------
    (l,) int64
        Indices into ``points`` of the maxima, in the order Algorithm 1 finds them (decreasing
        density, ties by increasing index).
    """
    pts = check_points(points, what="points")
    dens = check_values(density, pts.shape[0], what="density")
    r = check_positive(radius, what="radius")
    n = pts.shape[0]
    if n == 0:
        return np.empty(0, dtype=np.int64)
    gi = _group_index(groups, n)
    # Every stage below only discards points that have another point of their
    # group within `r` at least as dense: such a point can never be a maximum.
    cand = np.flatnonzero(_grid_prefilter(pts, dens, gi, r))
    if cand.size == 0:
        return cand.astype(np.int64)
    nb = _denser_index(pts, dens, gi, r, cand, separate_groups=groups is not None, workers=workers)
    cand = _knn_prefilter(nb, cand)
    if cand.size:
        cand = _exact_pass(nb, cand)
    order = np.lexsort((cand, -dens[cand]))  # decreasing density, then index
    return cand[order].astype(np.int64, copy=False)


def _group_index(groups: np.ndarray | None, n: int) -> np.ndarray:
    """(n,) int64 group index 0 .. k-1 per point from arbitrary integer labels (all 0 without)."""
    if groups is None:
        return np.zeros(n, dtype=np.int64)
    g = np.asarray(groups)
    gi = check_labels(g, n, what="groups")
    if not (gi.min() >= 0 and gi.max() < n and np.bincount(gi).all()):  # not already 0 .. k-1
        _, gi = np.unique(g, return_inverse=True)
        gi = gi.astype(np.int64, copy=False)
    return gi


def _denser_index(
    pts: np.ndarray,
    dens: np.ndarray,
    gi: np.ndarray,
    r: float,
    cand: np.ndarray,
    *,
    separate_groups: bool,
    workers: int,
) -> _Neighbourhood:
    """A KD-tree over the points that may beat a candidate: those at least as dense as the least
    dense candidate of their group (a small part of a dense cloud)."""
    # Groups are separated along a 4th axis (4 r per group): points of other
    # groups are never within r, so the searches only return candidates'
    # own group.  Same-group differences along it are exactly 0.
    tree_pts = np.column_stack([pts, gi * (4.0 * r)]) if separate_groups else pts
    floor = np.full(int(gi.max()) + 1, np.inf)
    np.minimum.at(floor, gi[cand], dens[cand])
    sub = np.flatnonzero(dens >= floor[gi])
    tree = cKDTree(tree_pts[sub], balanced_tree=False, compact_nodes=False)
    # KD-tree searches use a slightly larger radius; membership is then decided
    # by `_beaten`, so that "within r" has one definition everywhere.
    return _Neighbourhood(pts, dens, gi, r, tree, tree_pts, sub, r * (1.0 + 1e-9), workers)


def _knn_prefilter(nb: _Neighbourhood, cand: np.ndarray) -> np.ndarray:
    """The candidates none of whose ``_PREFILTER_K - 1`` nearest tree points beats them."""
    k = min(_PREFILTER_K, nb.sub.size)
    if k <= 1:
        return cand
    _, nbr = nb.tree.query(nb.tree_pts[cand], k=k, distance_upper_bound=nb.search_r, workers=nb.workers)
    sub = nb.sub
    nbr = np.where(nbr < sub.size, sub[np.minimum(nbr, sub.size - 1)], cand[:, None])  # missing -> itself
    owner = np.broadcast_to(cand[:, None], nbr.shape)
    beaten = _beaten(nb, owner.ravel(), nbr.ravel()).reshape(nbr.shape)
    return cand[~beaten.any(axis=1)]


def _exact_pass(nb: _Neighbourhood, cand: np.ndarray) -> np.ndarray:
    """The candidates that no tree point within the radius beats (all neighbours examined)."""
    hits = nb.tree.query_ball_point(nb.tree_pts[cand], nb.search_r, workers=nb.workers, return_sorted=False)
    lens = np.fromiter((len(h) for h in hits), dtype=np.int64, count=cand.size)
    flat = nb.sub[np.fromiter((j for h in hits for j in h), dtype=np.int64, count=int(lens.sum()))]
    owner = np.repeat(cand, lens)
    not_max = np.zeros(nb.pts.shape[0], dtype=bool)
    not_max[owner[_beaten(nb, owner, flat)]] = True
    return cand[~not_max[cand]]


def _beaten(nb: _Neighbourhood, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """For index pairs (i, j): is ``j`` another point of ``i``'s group within the radius of it
    with ``D(j) >= D(i)`` (so ``i`` is not a maximum)?"""
    diff = nb.pts[j] - nb.pts[i]
    within = np.einsum("ij,ij->i", diff, diff) <= nb.radius * nb.radius
    return within & (j != i) & (nb.groups[j] == nb.groups[i]) & (nb.dens[j] >= nb.dens[i])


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
        alive &= _unique_densest_in_cell(key, dens)
    return alive


def _unique_densest_in_cell(key: np.ndarray, dens: np.ndarray) -> np.ndarray:
    """(n,) bool: the point is the only one of its cell (``key``) with the cell's top density."""
    n = key.shape[0]
    order = np.argsort(key)  # order within a cell is irrelevant: not a stable sort (faster)
    ks = key[order]
    ds = dens[order]
    starts = np.flatnonzero(np.concatenate([[True], ks[1:] != ks[:-1]]))
    sizes = np.diff(np.append(starts, n))
    top = ds == np.repeat(np.maximum.reduceat(ds, starts), sizes)
    n_top = np.add.reduceat(top.astype(np.int64), starts)
    unique_top = np.empty(n, dtype=bool)
    unique_top[order] = top & (np.repeat(n_top, sizes) == 1)
    return unique_top


def local_maxima(points: np.ndarray, density: np.ndarray, radius: float) -> np.ndarray:
    """Local maxima of ``density`` over ``points`` (the paper's Algorithm 1).

    See the module docstring for the exact contract (strict ``>``, neighbours at distance
    ``<= radius`` taken from the whole cloud, ties by lower index first).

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


# --------------------------------------------------------------------------- #
# Reference implementation (the test oracle)
# --------------------------------------------------------------------------- #
def algorithm1_literal(M: np.ndarray, D: np.ndarray, r: float) -> list[int]:
    """The paper's Algorithm 1, transcribed line by line: the oracle of `local_maxima_indices`.

    A ``while U`` loop over the unvisited set, O(n^2) time; for tests only.  The readings fixed by
    the contract of `local_maxima` (``docs/design.md``, "Public Python API"): line 5 takes the *other* points
    (index != s) at distance <= r (the paper prints ``0 < |s - p| < r``); ``max_{p in U} D(p)``
    breaks ties by the lower index; an empty R makes s a maximum.

    Parameters
    ----------
    M : (n, 3) float
        The cloud.
    D : (n,) float
        Density per point.
    r : float
        Suppression radius.

    Returns
    -------
    list of int
        Indices of the maxima ``L``, in the order found.
    """
    M = np.asarray(M, dtype=float)
    D = np.asarray(D, dtype=float)
    k = len(M)
    U = np.ones(k, dtype=bool)  # 1: U <- M
    L: list[int] = []  #            L <- {}
    while U.any():  # 2: while U != {}
        in_U = np.flatnonzero(U)
        s = int(in_U[np.argmax(D[in_U])])  # 3: s <- argmax_{p in U} D(p) (first = lowest index)
        U[s] = False  # 4: U <- U \ {s}
        d2 = ((M - M[s]) ** 2).sum(axis=1)
        R_ = d2 <= r * r  # 5: R <- {p in M : |s - p| <= r, p != s}
        R_[s] = False
        if not R_.any() or D[s] > D[R_].max():  # 6-7: m <- argmax_R D; if D(s) > D(m)
            L.append(s)  # 8: L <- L u {s}
        U[R_] = False  # 10: U <- U \ R
    return L
