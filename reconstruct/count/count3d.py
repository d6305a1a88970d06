"""The paper's 3D seed count: DBSCAN of per-frame seed centres, a 3D Gaussian density, Algorithm 1.

One physical seed is detected once per frame that segments it, so the per-frame 3D centres of a
seed form a tight blob.  `count_seeds` counts the blobs' density peaks:

1. DBSCAN (sklearn) on the centres groups the detections of a seed, or of a few touching seeds,
   into clusters; noise (lone detections) is dropped.
2. Each cluster gets a cloud ``M``: the fused seed-mask points that belong to it (by the
   detection they came from, or by the nearest centre), or its own centres when it has none.
3. The density at every point of ``M`` is the Gaussian-smoothed impulse density of the
   cluster's centres (`gaussian_density`).
4. Algorithm 1 (`local_maxima_indices`) runs per cluster; its maxima are the seed sites, and
   their number is the count.

Every length derives from one scale, the seed radius (`CountConfig`).  How the defaults were
chosen is recorded in docs/notes/counting.md.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree
from sklearn.cluster import DBSCAN

from reconstruct.check import InputError, check_labels, check_points
from reconstruct.count.config import CountConfig
from reconstruct.count.density import gaussian_density
from reconstruct.count.maxima import local_maxima_indices

logger = logging.getLogger(__name__)

# Fewest centres for which DBSCAN runs its neighbour search on several threads.
_DBSCAN_PARALLEL_MIN = 20_000


# --------------------------------------------------------------------------- #
# Config and result
# --------------------------------------------------------------------------- #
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


class _ClusterCloud(NamedTuple):
    """The cloud ``M`` of every cluster, stacked: the assigned mask points (in input order), then
    the centres that stand in for (or, with ``cloud_with_centres``, join) them."""

    points: np.ndarray
    """(k, 3) float64, metres: ``M`` of all clusters."""
    labels: np.ndarray
    """(k,) int64: cluster label per point."""
    n_from_mask: int
    """The first ``n_from_mask`` rows are mask points, the rest centres."""
    centres: np.ndarray
    """(c, 3) float64: the non-noise centres (the density's impulses)."""
    centre_labels: np.ndarray
    """(c,) int64: their cluster labels."""


def _readonly(a: np.ndarray) -> np.ndarray:
    """``a``, made read-only in place (a result's arrays must not change under its user)."""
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

    The steps are listed in the module docstring; every length comes from ``config.resolved()``.
    A mask point belongs to the cluster of its detection when ``mask_owner`` is given (dropped if
    that detection is noise), else to the cluster of its nearest non-noise centre within
    ``assign_radius_m`` (`assign_to_nearest`).  A cluster without mask points (every cluster when
    ``mask_points`` is None) uses its own centres as ``M``.

    Parameters
    ----------
    centres : (n, 3) float, metres, world frame
        Per-frame 3D seed centres; one physical seed appears once per frame that segmented it.
    mask_points : (m, 3) float, metres, or None
        Fused-cloud points inside seed masks.
    config : CountConfig, optional
    mask_owner : (m,) int, optional
        For every mask point, the row of ``centres`` of the detection (frame, instance) whose
        mask it lies in, when the caller knows it.

    Returns
    -------
    SeedCount

    Raises
    ------
    InputError
        Wrong shapes, NaN / inf in ``centres`` or ``mask_points``, or a ``mask_owner`` that is
        not one valid row index per mask point.
    """
    cfg, ctr, mask, owner = _checked_inputs(centres, mask_points, config, mask_owner)
    n_mask = 0 if mask is None else mask.shape[0]
    labels = _dbscan_labels(ctr, cfg) if ctr.shape[0] else np.empty(0, dtype=np.int64)
    n_clusters = int(labels.max()) + 1 if labels.size else 0
    if n_clusters == 0:
        _warn_no_clusters(labels, cfg)
        return _empty_count(labels, n_mask, cfg)
    cloud = _cluster_cloud(ctr, labels, n_clusters, mask, owner, cfg)
    density = _cloud_density(cloud, cfg)
    idx = local_maxima_indices(
        cloud.points, density, cfg.nms_radius_m, groups=cloud.labels, workers=cfg.workers
    )
    if cfg.min_one_per_cluster:
        idx = _with_one_site_per_bare_cluster(idx, cloud.labels, density, n_clusters)
    # Sites grouped by cluster, each group in the order found.
    idx = idx[np.argsort(cloud.labels[idx], kind="stable")]
    return _seed_count(idx, cloud, labels, n_clusters, n_mask, cfg)


def _checked_inputs(
    centres: np.ndarray,
    mask_points: np.ndarray | None,
    config: CountConfig | None,
    mask_owner: np.ndarray | None,
) -> tuple[CountConfig, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """The resolved config, the centres, the mask points and the owners (int64), checked."""
    if config is not None and not isinstance(config, CountConfig):
        raise InputError(f"config must be a CountConfig or None; got {type(config).__name__}")
    cfg = (config if config is not None else CountConfig()).resolved()
    ctr = check_points(centres, what="centres")
    mask = None if mask_points is None else check_points(mask_points, what="mask_points")
    if mask_owner is None:
        return cfg, ctr, mask, None
    if mask is None:
        raise InputError("mask_owner was given without mask_points")
    # One row of ``centres`` per mask point.
    owner = check_labels(mask_owner, mask.shape[0], what="mask_owner", upper=ctr.shape[0])
    return cfg, ctr, mask, owner


def _dbscan_labels(ctr: np.ndarray, cfg: CountConfig) -> np.ndarray:
    """(n,) int64 DBSCAN label per centre, -1 for noise."""
    dbscan = DBSCAN(
        eps=cfg.dbscan_eps_m,
        min_samples=int(cfg.dbscan_min_samples),
        # joblib's thread start-up costs tens of ms: not worth it on small inputs.
        n_jobs=int(cfg.workers) if ctr.shape[0] >= _DBSCAN_PARALLEL_MIN else 1,
    )
    return dbscan.fit_predict(ctr).astype(np.int64)


def _warn_no_clusters(labels: np.ndarray, cfg: CountConfig) -> None:
    """Say why the count is 0: no centres, or all of them DBSCAN noise."""
    if labels.size == 0:
        logger.warning("count_seeds: no seed centres given; the count is 0")
    else:
        logger.warning(
            "count_seeds: all %d centres are DBSCAN noise (eps %.4g m, min_samples %d); the count is 0",
            labels.shape[0],
            cfg.dbscan_eps_m,
            cfg.dbscan_min_samples,
        )


def _cluster_cloud(
    ctr: np.ndarray,
    labels: np.ndarray,
    n_clusters: int,
    mask: np.ndarray | None,
    owner: np.ndarray | None,
    cfg: CountConfig,
) -> _ClusterCloud:
    """Every cluster's cloud ``M``: its mask points, and its centres where it has none (or always,
    with ``cloud_with_centres``)."""
    keep = labels >= 0
    kc = ctr[keep]
    kl = labels[keep]
    if mask is None or mask.shape[0] == 0:
        m_idx = np.empty(0, dtype=np.int64)
        m_lab = np.empty(0, dtype=np.int64)
    elif owner is not None:
        m_idx = np.flatnonzero(labels[owner] >= 0)
        m_lab = labels[owner[m_idx]]
    else:
        m_idx, m_lab = assign_to_nearest(mask, kc, kl, cfg.assign_radius_m, workers=cfg.workers)
    has_mask = np.zeros(n_clusters, dtype=bool)
    has_mask[m_lab] = True
    fill = np.ones(kl.size, dtype=bool) if cfg.cloud_with_centres else ~has_mask[kl]
    points = np.concatenate([mask[m_idx] if mask is not None else np.empty((0, 3)), kc[fill]])
    return _ClusterCloud(points, np.concatenate([m_lab, kl[fill]]), int(m_idx.size), kc, kl)


def assign_to_nearest(
    points: np.ndarray,
    centres: np.ndarray,
    centre_labels: np.ndarray,
    radius: float,
    *,
    workers: int = -1,
) -> tuple[np.ndarray, np.ndarray]:
    """The points within ``radius`` of a centre, and the label of the nearest such centre.

    Parameters
    ----------
    points : (m, 3) float64, metres
        Mask points.
    centres : (c, 3) float64, metres
        Non-noise centres.
    centre_labels : (c,) int
        Cluster label per centre.
    radius : float, metres
        Largest distance (inclusive) from a point to its nearest centre.
    workers : int
        Threads for the KD-tree query (-1: all cores).

    Returns
    -------
    index : (k,) int64
        Rows of ``points`` that have a centre within ``radius``, increasing.
    labels : (k,) int64
        The label of each such point's nearest centre.
    """
    dist, nearest = cKDTree(centres).query(
        points, k=1, distance_upper_bound=np.nextafter(radius, np.inf), workers=workers
    )
    ok = np.flatnonzero(np.isfinite(dist))
    return ok.astype(np.int64), centre_labels[nearest[ok]].astype(np.int64)


def _cloud_density(cloud: _ClusterCloud, cfg: CountConfig) -> np.ndarray:
    """(k,) float64: the density at every point of ``M`` from its own cluster's centres.

    Mask points and centres are evaluated in two calls: one call over both would batch the matrix
    products of `gaussian_density` differently, which may change the last bit of a density and so
    which point is a maximum.
    """
    parts = (slice(None, cloud.n_from_mask), slice(cloud.n_from_mask, None))
    return np.concatenate(
        [
            gaussian_density(
                cloud.points[part],
                cloud.labels[part],
                cloud.centres,
                cloud.centre_labels,
                cfg.sigma_m,
                truncate=cfg.truncate,
            )
            for part in parts
        ]
    )


def _with_one_site_per_bare_cluster(
    idx: np.ndarray, point_labels: np.ndarray, density: np.ndarray, n_clusters: int
) -> np.ndarray:
    """``idx`` followed by the first point, in Algorithm-1 order, of every cluster without a
    strict maximum (see ``CountConfig.min_one_per_cluster``)."""
    per_cluster = np.bincount(point_labels[idx], minlength=n_clusters)
    missing = np.flatnonzero(per_cluster == 0)
    if missing.size == 0:
        return idx
    # Algorithm-1 order: decreasing density, ties by lower index.
    order = np.lexsort((np.arange(point_labels.shape[0]), -density))
    first = np.full(n_clusters, -1, dtype=np.int64)
    uniq, at = np.unique(point_labels[order], return_index=True)
    first[uniq] = order[at]
    logger.debug(
        "count_seeds: %d cluster(s) had no strict density maximum (exact ties); counting one seed in each",
        missing.size,
    )
    return np.concatenate([idx, first[missing]])


def _seed_count(
    idx: np.ndarray,
    cloud: _ClusterCloud,
    labels: np.ndarray,
    n_clusters: int,
    n_mask: int,
    cfg: CountConfig,
) -> SeedCount:
    """The `SeedCount` of the sites ``cloud.points[idx]`` (already grouped by cluster)."""
    site_lab = cloud.labels[idx]
    per_cluster = np.bincount(site_lab, minlength=n_clusters)
    n_noise = int(np.count_nonzero(labels < 0))
    logger.info(
        "count_seeds: %d seeds in %d clusters (%d centres, %d noise, %d/%d mask points used)",
        idx.size,
        n_clusters,
        labels.shape[0],
        n_noise,
        cloud.n_from_mask,
        n_mask,
    )
    return SeedCount(
        count=int(idx.size),
        n_clusters=n_clusters,
        per_cluster_counts=tuple(int(c) for c in per_cluster),
        sites=_readonly(cloud.points[idx].copy()),
        site_clusters=_readonly(site_lab.astype(np.int64)),
        labels=_readonly(labels),
        n_noise=n_noise,
        n_mask_points=n_mask,
        n_mask_assigned=cloud.n_from_mask,
        config=cfg,
    )


def _empty_count(labels: np.ndarray, n_mask: int, cfg: CountConfig) -> SeedCount:
    """The `SeedCount` of no seeds (no centres, or all of them noise)."""
    return SeedCount(
        count=0,
        n_clusters=0,
        per_cluster_counts=(),
        sites=_readonly(np.empty((0, 3))),
        site_clusters=_readonly(np.empty(0, dtype=np.int64)),
        labels=_readonly(labels),
        n_noise=int(np.count_nonzero(labels < 0)),
        n_mask_points=n_mask,
        n_mask_assigned=0,
        config=cfg,
    )
