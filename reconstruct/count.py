"""Seed counting: DBSCAN of 3D seed centres, Gaussian density, local maxima.

This is the counting stage of the paper (section "Counting", Algorithm 1
"Find Cluster Local Maxima"):

1. The per-frame 3D seed centres (one physical seed appears once per frame
   that segmented it, scattered by registration error) are clustered with
   DBSCAN; DBSCAN noise is dropped as spurious detections.
2. Each point ``p`` of a cluster's mask cloud ``M`` (the fused-cloud points
   that lie inside seed masks and belong to that cluster) gets the density
   ``D(p) = sum_c exp(-|p - c|^2 / (2 sigma^2))`` over the cluster's centres
   ``c``: every centre is a unit impulse smoothed by a 3D Gaussian.
3. Algorithm 1 (a non-maximum suppression) finds the local maxima of ``D`` in
   ``M`` within a radius; each maximum is one seed, and the count is the
   number of maxima over all clusters.

Everything here is a pure function over numpy arrays; all lengths are in
metres (world frame).  Distances are Euclidean, and "within ``r``" always
means ``distance <= r`` (in Algorithm 1 evaluated in float64 as
``sum(d**2) <= r**2``).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

__all__ = [
    "PAPER_SEED_DIAMETER_M",
    "CountConfig",
    "SeedCount",
    "TotalConfig",
    "TotalEstimate",
    "count_seeds",
    "estimate_total",
    "gaussian_density",
    "local_maxima",
    "local_maxima_indices",
    "write_seed_sites_ply",
]

logger = logging.getLogger(__name__)

PAPER_SEED_DIAMETER_M = 0.0033
"""Mean sorghum seed diameter reported by the paper (3.3 mm), in metres."""

# Neighbours fetched per surviving point by the k-nearest pre-filter of
# `local_maxima_indices` (the point itself included).  Any value gives the same
# result; it only trades query time against exact radius searches.
_PREFILTER_K = 8
# Fewest centres for which DBSCAN runs its neighbour search on several threads.
_DBSCAN_PARALLEL_MIN = 20_000
# Offsets (in cells) of the grids used by `_grid_prefilter`.
_GRID_SHIFTS = (0.0, 0.5)
# Largest number of (mask point, centre) pairs evaluated densely at once in
# `gaussian_density`; bounds the temporary memory to about 100 MB.
_DENSE_PAIRS = 1 << 22
# Clusters with more centres than this are evaluated with a KD-tree instead of
# densely (only contributions within the truncation radius exist either way).
_DENSE_MAX_CENTRES = 512
# Points per KD-tree query batch for such clusters (bounds the pair arrays).
_SPARSE_CHUNK = 1 << 15


# --------------------------------------------------------------------------- #
# Validation helpers
# --------------------------------------------------------------------------- #
def _as_points(name: str, a: object, *, dims: int = 3) -> np.ndarray:
    """Return ``a`` as a C-contiguous (n, dims) float64 array of finite values."""
    arr = np.asarray(a)
    if arr.ndim != 2 or arr.shape[1] != dims:
        raise ValueError(
            f"{name} must be an (n, {dims}) array of coordinates in metres; got shape {arr.shape}"
        )
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"{name} must be a numeric (float) array; got dtype {arr.dtype}")
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        rows = np.flatnonzero(bad)
        raise ValueError(
            f"{name} has {rows.size} row(s) with NaN or inf (first at row {rows[0]}: "
            f"{arr[rows[0]].tolist()}); drop or repair them before counting"
        )
    return arr


def _as_density(density: object, n: int) -> np.ndarray:
    arr = np.asarray(density)
    if arr.ndim != 1 or arr.shape[0] != n:
        raise ValueError(
            f"density must be a 1-D array with one value per point (n = {n}); got shape {arr.shape}"
        )
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"density must be numeric; got dtype {arr.dtype}")
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    bad = ~np.isfinite(arr)
    if bad.any():
        rows = np.flatnonzero(bad)
        raise ValueError(f"density has {rows.size} NaN or inf value(s) (first at index {rows[0]})")
    return arr


def _positive(name: str, value: object) -> float:
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive number; got {value!r}") from None
    if not math.isfinite(v) or v <= 0.0:
        raise ValueError(f"{name} must be a positive finite number; got {value!r}")
    return v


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
    pts = _as_points("points", points)
    dens = _as_density(density, pts.shape[0])
    r = _positive("radius", radius)
    n = pts.shape[0]
    if n == 0:
        return np.empty(0, dtype=np.int64)
    if groups is None:
        gi = np.zeros(n, dtype=np.int64)
    else:
        g = np.asarray(groups)
        if g.shape != (n,) or g.dtype.kind not in "iu":
            raise ValueError(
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
    pts = _as_points("points", points)
    ctr = _as_points("centres", centres)
    s = _positive("sigma", sigma)
    cut = _positive("truncate", truncate) * s
    pg = np.asarray(point_groups)
    cg = np.asarray(centre_groups)
    if pg.shape != (pts.shape[0],) or cg.shape != (ctr.shape[0],):
        raise ValueError(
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


# --------------------------------------------------------------------------- #
# Config and result
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class CountConfig:
    """Parameters of the counting stage.  Every length derives from one scale,
    ``seed_radius_m``; ``None`` means "derive from it" (see `resolved`)."""

    seed_radius_m: float = PAPER_SEED_DIAMETER_M / 2
    """Typical seed radius in metres; the paper's mean diameter 3.3 mm / 2."""

    dbscan_eps_m: float | None = None
    """DBSCAN neighbourhood radius in metres (neighbours at distance <= eps).
    None -> 0.6 x seed_radius_m (1.0 mm): wide enough to chain the
    detections of one seed (scattered by a registration error of a few
    tenths of a mm) into one cluster, narrow enough that the detections of
    touching seeds (2 radii apart) rarely chain.  Larger eps merges whole
    patches of a packed panicle surface into single clusters, and inside a
    cluster the surface mask points of touching seeds merge into one density
    peak (see the sweep in tests/test_count.py's module docstring)."""

    dbscan_min_samples: int = 3
    """DBSCAN core-point threshold, counting the point itself (as sklearn):
    3 means a seed must be detected in at least three frames within eps of
    each other; lone detections and stray pairs become noise (dropped as
    spurious) instead of extra one-seed clusters."""

    sigma_m: float | None = None
    """Standard deviation of the 3D Gaussian smoothing each centre, metres.
    None -> 0.75 x seed_radius_m (1.24 mm).  Mask points lie on the seed
    surface, up to a radius from the centres; a narrower Gaussian makes the
    density over one seed's surface multimodal (0.5 x radius over-counts by
    about 15 % on sphere-surface masks), while two touching seeds in one
    cluster keep two peaks as long as sqrt(sigma^2 + scatter^2) < radius."""

    nms_radius_m: float | None = None
    """Suppression radius r of Algorithm 1, metres.  None -> 1.6 x
    seed_radius_m (2.64 mm): below the 3.3 mm spacing of touching seeds, so
    neighbours survive, and wide enough to suppress secondary peaks on the
    far side of one seed's surface (1.2 x radius leaves several per seed)."""

    assign_radius_m: float | None = None
    """A mask point joins the cluster of its nearest non-noise centre if that
    centre is within this distance (metres), else it is dropped.  None ->
    dbscan_eps + seed_radius_m: a surface point of a seed lies about one
    radius from the seed's centre, plus the detections' scatter."""

    truncate: float = 4.0
    """Gaussian contributions beyond truncate x sigma are dropped (as in
    scipy.ndimage.gaussian_filter); 4 -> below exp(-8) = 3.4e-4."""

    cloud_with_centres: bool = False
    """If True, every cluster's cloud M holds its centres as well as its mask
    points.  False is the paper: M is the mask points, and centres only stand
    in for a cluster without any.  With True the density peaks (at the
    centres) are in M, so the maxima no longer depend on how the density
    falls off over the seed surface; on the synthetic lattices of
    tests/test_count.py it removes the over-count from multimodal surface
    densities (best there with sigma 0.5 and nms 1.4 seed radii)."""

    min_one_per_cluster: bool = True
    """A DBSCAN cluster holds at least one seed.  With the strict test of
    Algorithm 1 a cluster can yield no maximum when its top densities tie
    exactly (e.g. a cluster of two detections evaluated on its own centres:
    both have the same density); if True such a cluster counts one seed, at
    its first point in Algorithm-1 order.  False: the paper's bare rule."""

    workers: int = -1
    """Threads for KD-tree queries and DBSCAN (-1: all cores).  Results do not
    depend on it."""

    def __post_init__(self) -> None:
        _positive("seed_radius_m", self.seed_radius_m)
        for name in ("dbscan_eps_m", "sigma_m", "nms_radius_m", "assign_radius_m"):
            value = getattr(self, name)
            if value is not None:
                _positive(name, value)
        _positive("truncate", self.truncate)
        ms = self.dbscan_min_samples
        if isinstance(ms, bool) or not isinstance(ms, (int, np.integer)) or ms < 1:
            raise ValueError(f"dbscan_min_samples must be an integer >= 1; got {ms!r}")
        if isinstance(self.workers, bool) or not isinstance(self.workers, (int, np.integer)):
            raise ValueError(f"workers must be an integer (-1 for all cores); got {self.workers!r}")

    def resolved(self) -> CountConfig:
        """This config with every derived (None) length filled in; idempotent."""
        sr = float(self.seed_radius_m)
        eps = float(self.dbscan_eps_m) if self.dbscan_eps_m is not None else 0.6 * sr
        return dataclasses.replace(
            self,
            seed_radius_m=sr,
            dbscan_eps_m=eps,
            sigma_m=float(self.sigma_m) if self.sigma_m is not None else 0.75 * sr,
            nms_radius_m=(float(self.nms_radius_m) if self.nms_radius_m is not None else 1.6 * sr),
            assign_radius_m=(float(self.assign_radius_m) if self.assign_radius_m is not None else eps + sr),
        )

    def to_dict(self) -> dict[str, float | int | bool]:
        """The resolved config as a JSON-ready dict."""
        return dataclasses.asdict(self.resolved())


@dataclass(frozen=True, eq=False)
class SeedCount:
    """Result of `count_seeds` (arrays are read-only)."""

    count: int
    """Number of seeds: local maxima over all clusters."""
    n_clusters: int
    """Number of DBSCAN clusters (noise excluded)."""
    per_cluster_counts: tuple[int, ...]
    """Seeds per cluster, indexed by DBSCAN label 0 .. n_clusters - 1."""
    sites: np.ndarray
    """(count, 3) float64, metres: the seed sites (points of M at the maxima),
    ordered by cluster label, then in the order Algorithm 1 found them."""
    site_clusters: np.ndarray
    """(count,) int64: cluster label of every site."""
    labels: np.ndarray
    """(n,) int64: DBSCAN label per input centre, -1 for noise."""
    n_noise: int
    """Centres labelled noise by DBSCAN (dropped)."""
    n_mask_points: int
    """Mask points given (0 when mask_points was None)."""
    n_mask_assigned: int
    """Mask points that joined a cluster (the rest were farther than
    assign_radius_m from every non-noise centre)."""
    config: CountConfig
    """The resolved config that produced this count."""

    def to_json_dict(self) -> dict[str, object]:
        """JSON-ready content of ``count.json``."""
        return {
            "count": int(self.count),
            "clusters": int(self.n_clusters),
            "per_cluster_counts": [int(c) for c in self.per_cluster_counts],
            "n_noise": int(self.n_noise),
            "n_centres": int(self.labels.shape[0]),
            "n_mask_points": int(self.n_mask_points),
            "n_mask_assigned": int(self.n_mask_assigned),
            "config": self.config.to_dict(),
        }


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


# --------------------------------------------------------------------------- #
# Counting
# --------------------------------------------------------------------------- #
def count_seeds(
    centres: np.ndarray,
    mask_points: np.ndarray | None,
    config: CountConfig | None = None,
    *,
    mask_owner: np.ndarray | None = None,
) -> SeedCount:
    """Count seeds from per-frame 3D seed centres and the fused seed-mask cloud.

    Steps (lengths from ``config.resolved()``):

    1. DBSCAN (sklearn, eps ``dbscan_eps_m``, ``dbscan_min_samples``) on the
       centres; noise (label -1) is dropped.
    2. The cloud ``M`` of each cluster.  With ``mask_owner`` a mask point
       belongs to the cluster of the detection it came from (dropped if that
       detection is noise).  Otherwise it joins the cluster of its nearest
       non-noise centre if that centre is within ``assign_radius_m`` (points
       farther from every centre are dropped).  A cluster that receives no
       mask point (all clusters, when ``mask_points`` is None) uses its own
       centres as ``M``; with ``cloud_with_centres`` every cluster adds them.
    3. Density at every point of ``M`` from its cluster's centres only
       (`gaussian_density`, sigma ``sigma_m``, truncated at ``truncate``
       sigmas).
    4. Algorithm 1 (`local_maxima_indices`) per cluster with radius
       ``nms_radius_m``; the count is the number of maxima over all clusters
       (see ``min_one_per_cluster`` for clusters without a strict maximum).

    Parameters
    ----------
    centres : (n, 3) float, metres, world frame
        Per-frame 3D seed centres; one physical seed appears once per frame
        that segmented it.
    mask_points : (m, 3) float, metres, or None
        Fused-cloud points inside seed masks.
    config : CountConfig, optional
    mask_owner : (m,) int, optional
        For every mask point, the row of ``centres`` of the detection (frame,
        instance) whose mask it lies in, when the caller knows it.

    Returns
    -------
    SeedCount

    Raises
    ------
    ValueError
        Wrong shapes, NaN / inf in ``centres`` or ``mask_points``, or a
        ``mask_owner`` that is not one valid row index per mask point.
    """
    from sklearn.cluster import DBSCAN  # heavy import, only needed here

    if config is not None and not isinstance(config, CountConfig):
        raise ValueError(f"config must be a CountConfig or None; got {type(config).__name__}")
    cfg = (config if config is not None else CountConfig()).resolved()
    ctr = _as_points("centres", centres)
    mask = None if mask_points is None else _as_points("mask_points", mask_points)
    n_mask = 0 if mask is None else mask.shape[0]
    n = ctr.shape[0]
    owner = None
    if mask_owner is not None:
        owner = np.asarray(mask_owner)
        if mask is None:
            raise ValueError("mask_owner was given without mask_points")
        if owner.shape != (n_mask,) or owner.dtype.kind not in "iu":
            raise ValueError(
                f"mask_owner must be an (m,) integer array with m = {n_mask} mask points; "
                f"got shape {owner.shape}, dtype {owner.dtype}"
            )
        if n_mask and (owner.min() < 0 or owner.max() >= n):
            raise ValueError(
                f"mask_owner must index rows of centres (0 .. {n - 1}); "
                f"got values in [{owner.min()}, {owner.max()}]"
            )
        owner = owner.astype(np.int64)

    def _empty(labels: np.ndarray, n_noise: int) -> SeedCount:
        return SeedCount(
            count=0,
            n_clusters=0,
            per_cluster_counts=(),
            sites=_readonly(np.empty((0, 3))),
            site_clusters=_readonly(np.empty(0, dtype=np.int64)),
            labels=_readonly(labels),
            n_noise=n_noise,
            n_mask_points=n_mask,
            n_mask_assigned=0,
            config=cfg,
        )

    if n == 0:
        logger.warning("count_seeds: no seed centres given; the count is 0")
        return _empty(np.empty(0, dtype=np.int64), 0)

    labels = (
        DBSCAN(
            eps=cfg.dbscan_eps_m,
            min_samples=int(cfg.dbscan_min_samples),
            # joblib's thread start-up costs ~40 ms: not worth it on small inputs.
            n_jobs=int(cfg.workers) if n >= _DBSCAN_PARALLEL_MIN else 1,
        )
        .fit_predict(ctr)
        .astype(np.int64)
    )
    n_noise = int(np.count_nonzero(labels < 0))
    n_clusters = int(labels.max()) + 1 if labels.size else 0
    if n_clusters == 0:
        logger.warning(
            "count_seeds: all %d centres are DBSCAN noise (eps %.4g m, min_samples %d); the count is 0",
            n,
            cfg.dbscan_eps_m,
            cfg.dbscan_min_samples,
        )
        return _empty(labels, n_noise)

    keep = labels >= 0
    kc = ctr[keep]
    kl = labels[keep]

    # The cloud M: assigned mask points (in input order), then centres: those of
    # clusters without mask points, or all of them with cloud_with_centres.
    if mask is None or mask.shape[0] == 0:
        m_idx = np.empty(0, dtype=np.int64)
        m_lab = np.empty(0, dtype=np.int64)
        m_dens = np.empty(0)
    elif owner is not None:
        m_idx = np.flatnonzero(labels[owner] >= 0)
        m_lab = labels[owner[m_idx]]
        m_dens = gaussian_density(mask[m_idx], m_lab, kc, kl, cfg.sigma_m, truncate=cfg.truncate)
    else:
        m_idx, m_lab = _assign_to_nearest(mask, kc, kl, cfg)
        m_dens = gaussian_density(mask[m_idx], m_lab, kc, kl, cfg.sigma_m, truncate=cfg.truncate)
    n_assigned = int(m_idx.size)
    has_mask = np.zeros(n_clusters, dtype=bool)
    has_mask[m_lab] = True
    fill = np.ones(kl.size, dtype=bool) if cfg.cloud_with_centres else ~has_mask[kl]
    M = np.concatenate([mask[m_idx] if mask is not None else np.empty((0, 3)), kc[fill]])
    M_lab = np.concatenate([m_lab, kl[fill]])
    c_dens = gaussian_density(kc[fill], kl[fill], kc, kl, cfg.sigma_m, truncate=cfg.truncate)
    dens = np.concatenate([m_dens, c_dens])
    idx = local_maxima_indices(M, dens, cfg.nms_radius_m, groups=M_lab, workers=cfg.workers)
    site_lab = M_lab[idx]

    per_cluster = np.bincount(site_lab, minlength=n_clusters)
    if cfg.min_one_per_cluster and (per_cluster == 0).any():
        missing = np.flatnonzero(per_cluster == 0)
        # First point of each such cluster in Algorithm-1 order
        # (decreasing density, ties by lower index).
        order = np.lexsort((np.arange(M.shape[0]), -dens))
        first = np.full(n_clusters, -1, dtype=np.int64)
        lab_in_order = M_lab[order]
        uniq, at = np.unique(lab_in_order, return_index=True)
        first[uniq] = order[at]
        extra = first[missing]
        logger.debug(
            "count_seeds: %d cluster(s) had no strict density maximum (exact ties); "
            "counting one seed in each",
            missing.size,
        )
        idx = np.concatenate([idx, extra])
        site_lab = np.concatenate([site_lab, missing])
        per_cluster[missing] = 1

    # Sites grouped by cluster, each group in the order found.
    by_cluster = np.argsort(site_lab, kind="stable")
    idx = idx[by_cluster]
    site_lab = site_lab[by_cluster]
    count = int(idx.size)
    logger.info(
        "count_seeds: %d seeds in %d clusters (%d centres, %d noise, %d/%d mask points used)",
        count,
        n_clusters,
        n,
        n_noise,
        n_assigned,
        n_mask,
    )
    return SeedCount(
        count=count,
        n_clusters=n_clusters,
        per_cluster_counts=tuple(int(c) for c in per_cluster),
        sites=_readonly(M[idx].copy()),
        site_clusters=_readonly(site_lab.astype(np.int64)),
        labels=_readonly(labels),
        n_noise=n_noise,
        n_mask_points=n_mask,
        n_mask_assigned=n_assigned,
        config=cfg,
    )


def _assign_to_nearest(
    mask: np.ndarray, kc: np.ndarray, kl: np.ndarray, cfg: CountConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Indices into ``mask`` of the points within ``assign_radius_m`` of a
    non-noise centre, and the cluster label of that nearest centre."""
    a = cfg.assign_radius_m
    dist, nearest = cKDTree(kc).query(
        mask, k=1, distance_upper_bound=np.nextafter(a, np.inf), workers=cfg.workers
    )
    ok = np.flatnonzero(np.isfinite(dist))
    return ok.astype(np.int64), kl[nearest[ok]].astype(np.int64)


# --------------------------------------------------------------------------- #
# Output
# --------------------------------------------------------------------------- #
def write_seed_sites_ply(path: str | os.PathLike[str], sites: np.ndarray) -> Path:
    """Write seed sites as an ASCII PLY point cloud (``x, y, z`` as float).

    The file is written to a temporary file in the same folder and moved into
    place with `os.replace`, so readers never see a partial file.

    Parameters
    ----------
    path : str or PathLike
        Destination ``.ply``; its folder must exist.
    sites : (k, 3) float, metres

    Returns
    -------
    Path
        ``path``.
    """
    pts = _as_points("sites", sites).astype(np.float32)
    dest = Path(path)
    if not dest.parent.is_dir():
        raise ValueError(f"cannot write {dest}: folder {dest.parent} does not exist")
    header = (
        "ply\n"
        "format ascii 1.0\n"
        "comment seed sites from reconstruct.count (metres)\n"
        f"element vertex {pts.shape[0]}\n"
        "property float x\n"
        "property float y\n"
        "property float z\n"
        "end_header\n"
    )
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent)
    try:
        with os.fdopen(fd, "w", encoding="ascii", newline="\n") as fh:
            fh.write(header)
            # %.9g round-trips float32 exactly.
            np.savetxt(fh, pts, fmt="%.9g", delimiter=" ")
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; make it an ordinary file
        os.replace(tmp, dest)
    except Exception:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return dest


# --------------------------------------------------------------------------- #
# Hidden seeds: completing the visible count with the envelope volume
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class TotalConfig:
    """Parameters of `estimate_total` (the hidden-seed completion of a count).

    Every length is in units of the measured seed spacing, so nothing here
    depends on the variety's seed size."""

    height_bin_spacings: float = 1.0
    """Height of one envelope bin along the panicle axis, in seed spacings."""
    sectors: int = 12
    """Angular sectors around the axis (30 degrees each): the envelope may be
    non-circular in cross-section."""
    envelope_percentile: float = 95.0
    """The envelope radius of a bin is this percentile of the radial distances
    of the bin's seed-surface points (not the maximum: stray points)."""
    shell_spacings: float = 1.0
    """Thickness of the outer shell the counted seeds are taken to fill, in
    seed spacings: one layer."""
    cell_spacings3: float = 1.0
    """Volume one hidden seed takes inside the shell, in seed spacings cubed:
    neighbours one spacing apart within a layer, layers one spacing apart."""
    min_sites: int = 8
    """Fewer counted seeds than this: no spacing can be measured; the total is
    the visible count."""

    def __post_init__(self) -> None:
        for name in ("height_bin_spacings", "shell_spacings", "cell_spacings3"):
            _positive(name, getattr(self, name))
        if not 0.0 < float(self.envelope_percentile) <= 100.0:
            raise ValueError(f"envelope_percentile must be in (0, 100]; got {self.envelope_percentile!r}")
        for name in ("sectors", "min_sites"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1; got {v!r}")


@dataclass(frozen=True)
class TotalEstimate:
    """Result of `estimate_total`."""

    total: float
    """Estimated number of seeds, hidden ones included."""
    visible: int
    """The count it completes (local maxima of `count_seeds`)."""
    spacing_m: float
    """Median nearest-neighbour distance between the counted seed sites."""
    envelope_volume_m3: float
    """Volume the seeds' cells fill: the envelope of the seed centres widened by half a spacing."""
    shell_volume_m3: float
    """Volume of its outer shell, ``shell_spacings`` spacings thick (the outer layer's cells)."""
    factor: float
    """``total / visible``."""
    note: str = ""
    """Why the total is just the visible count, when it is."""

    def to_json_dict(self) -> dict[str, object]:
        return {
            "total": float(self.total),
            "visible": int(self.visible),
            "factor": float(self.factor),
            "spacing_m": float(self.spacing_m),
            "envelope_volume_m3": float(self.envelope_volume_m3),
            "shell_volume_m3": float(self.shell_volume_m3),
            "note": self.note,
        }


def estimate_total(
    sites: np.ndarray,
    surface_points: np.ndarray,
    axis_point: np.ndarray,
    axis_dir: np.ndarray,
    config: TotalConfig | None = None,
) -> TotalEstimate:
    """Complete a visible seed count with the seeds hidden inside the panicle.

    Cameras see the outer layer of a packed panicle; the interior seeds are
    never segmented, and their share varies with the panicle's size and
    compactness (on the synthetic small tier 5 % to 37 % of all seeds). A
    count of the visible seeds alone therefore tracks the true count only as
    far as that share is constant. This completion keeps the counted seeds
    for the outer layer and fills the space inside it at the packing the
    measured spacing implies:

    1. the seed spacing ``d`` is the median nearest-neighbour distance of the
       counted sites, and the seed radius is ``d / 2``;
    2. the envelope is measured from the seed-surface points in cylindrical
       coordinates about the panicle axis: per bin of ``height_bin_spacings
       * d`` along the axis and per angular sector, the
       ``envelope_percentile``-th percentile of the radial distance, less one
       seed radius (the envelope of the seed *centres*);
    3. the volume ``V`` the seeds' cells fill (that envelope widened by half
       a spacing, the reach of a cell beyond its centre) and the volume
       ``V_shell`` of its outer shell ``shell_spacings * d`` thick (the outer
       layer's cells) are summed over the bins (each a cylindrical sector);
    4. the counted seeds are the shell's; every hidden seed takes a cell of
       ``cell_spacings3 * d**3`` inside it, so
       ``total = visible + (V - V_shell) / (cell_spacings3 * d**3)``.

    The interior term does not scale with the visible count, so it does not
    inherit the count's detection rate (0.65-0.81 of the visible seeds on the
    small tier, varying by panicle).  An earlier version, ``visible * V /
    V_shell`` (the shell's counted density throughout), did.  On five synthetic small-tier sets
    (``panicle synth --tier small --seed 0..4``, own segmentation, ours) the
    10-split RMSE of the linear fit to the true count was 70 / 34 / 55 / 66 /
    56 seeds with it and 57 / 28 / 55 / 75 / 53 with this one (one 2D view:
    119 / 71 / 61 / 91 / 123); pooled over the 50 panicles 44.5 and 45.3 (one
    2D view 86): as good for the fit.  The reason for this form is the
    geometry: on the layered cylinders of tests/test_total.py it is within
    2 % of the lattice count, the earlier one within 12 %.

    Bins without surface points (never seen) contribute nothing, so the total
    is a lower bound where the cameras miss part of the panicle. A panicle
    whose interior is sparser than the packing (the generator thins the inner
    layers of large panicles) is over-counted, and the visible count itself
    misses a fifth to a third of the visible seeds, so the total is a predictor to
    calibrate with a linear fit on panicles of known count, as the paper does
    with its count, rather than an absolute number.

    Parameters
    ----------
    sites : (k, 3) float, metres
        Counted seed sites (`SeedCount.sites`).
    surface_points : (m, 3) float, metres
        Fused-cloud points inside seed masks.
    axis_point, axis_dir : (3,) float
        A point on the panicle axis and its direction (see
        `reconstruct.camera.ring_axis`).
    config : TotalConfig, optional
    """
    cfg = config if config is not None else TotalConfig()
    S = _as_points("sites", sites)
    M = _as_points("surface_points", surface_points)
    c = np.asarray(axis_point, dtype=np.float64).reshape(3)
    a = np.asarray(axis_dir, dtype=np.float64).reshape(3)
    if not (np.isfinite(c).all() and np.isfinite(a).all()) or np.linalg.norm(a) == 0:
        raise ValueError(
            f"axis_point and axis_dir must be finite with a non-zero direction; got {c.tolist()}, {a.tolist()}"
        )
    a = a / np.linalg.norm(a)
    k = S.shape[0]
    if k < cfg.min_sites or M.shape[0] == 0:
        why = f"{k} counted seeds (< {cfg.min_sites})" if k < cfg.min_sites else "no seed-surface points"
        logger.warning("estimate_total: %s; the total is the visible count", why)
        return TotalEstimate(float(k), k, math.nan, math.nan, math.nan, 1.0, note=why)
    spacing = float(np.median(cKDTree(S).query(S, k=2)[0][:, 1]))
    r_seed = 0.5 * spacing
    e1 = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    X = M - c
    z, rho = X @ a, np.hypot(X @ e1, X @ e2)
    theta = np.arctan2(X @ e2, X @ e1)
    dz = cfg.height_bin_spacings * spacing
    zb = np.floor((z - z.min()) / dz).astype(np.int64)
    tb = np.minimum((theta + np.pi) / (2.0 * np.pi) * cfg.sectors, cfg.sectors - 1).astype(np.int64)
    key = zb * cfg.sectors + tb
    order = np.argsort(key, kind="stable")
    ks, rs = key[order], rho[order]
    _, start = np.unique(ks, return_index=True)
    env = np.array([np.percentile(part, cfg.envelope_percentile) for part in np.split(rs, start[1:])])
    env_c = np.clip(env - r_seed, 0.0, None)
    # The seeds' cells reach half a spacing beyond the centres; the outer layer's cells are the shell.
    outer = env_c + 0.5 * spacing
    inner = np.clip(outer - cfg.shell_spacings * spacing, 0.0, None)
    wedge = 0.5 * (2.0 * np.pi / cfg.sectors) * dz
    V = float(np.sum(wedge * outer**2))
    V_shell = float(np.sum(wedge * (outer**2 - inner**2)))
    if V <= V_shell:  # no room inside the outer layer
        logger.warning(
            "estimate_total: the envelope is thinner than one seed; the total is the visible count"
        )
        return TotalEstimate(float(k), k, spacing, V, V_shell, 1.0, note="envelope thinner than one seed")
    total = k + (V - V_shell) / (cfg.cell_spacings3 * spacing**3)
    return TotalEstimate(total, k, spacing, V, V_shell, total / k)
