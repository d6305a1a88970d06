"""TODO: module docstring."""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from reconstruct.check import InputError, check_points, check_positive
from reconstruct.constants import SEED_RADIUS_M
from reconstruct.count.density import gaussian_density
from reconstruct.count.maxima import local_maxima_indices

logger = logging.getLogger(__name__)

# Fewest centres for which DBSCAN runs its neighbour search on several threads.
_DBSCAN_PARALLEL_MIN = 20_000


# --------------------------------------------------------------------------- #
# Config and result
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class CountConfig:
    """Parameters of the counting stage.  Every length derives from one scale,
    ``seed_radius_m``; ``None`` means "derive from it" (see `resolved`)."""

    seed_radius_m: float = SEED_RADIUS_M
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
        check_positive(self.seed_radius_m, what="seed_radius_m")
        for name in ("dbscan_eps_m", "sigma_m", "nms_radius_m", "assign_radius_m"):
            value = getattr(self, name)
            if value is not None:
                check_positive(value, what=name)
        check_positive(self.truncate, what="truncate")
        ms = self.dbscan_min_samples
        if isinstance(ms, bool) or not isinstance(ms, (int, np.integer)) or ms < 1:
            raise InputError(f"dbscan_min_samples must be an integer >= 1; got {ms!r}")
        if isinstance(self.workers, bool) or not isinstance(self.workers, (int, np.integer)):
            raise InputError(f"workers must be an integer (-1 for all cores); got {self.workers!r}")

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
        raise InputError(f"config must be a CountConfig or None; got {type(config).__name__}")
    cfg = (config if config is not None else CountConfig()).resolved()
    ctr = check_points(centres, what="centres")
    mask = None if mask_points is None else check_points(mask_points, what="mask_points")
    n_mask = 0 if mask is None else mask.shape[0]
    n = ctr.shape[0]
    owner = None
    if mask_owner is not None:
        owner = np.asarray(mask_owner)
        if mask is None:
            raise InputError("mask_owner was given without mask_points")
        if owner.shape != (n_mask,) or owner.dtype.kind not in "iu":
            raise InputError(
                f"mask_owner must be an (m,) integer array with m = {n_mask} mask points; "
                f"got shape {owner.shape}, dtype {owner.dtype}"
            )
        if n_mask and (owner.min() < 0 or owner.max() >= n):
            raise InputError(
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
