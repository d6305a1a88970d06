"""The counting stage's settings (:class:`CountConfig`), apart from the DBSCAN and density code that use
them, so that a pipeline config can be built, pickled and read back without importing scikit-learn."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from reconstruct.check import InputError, check_int, check_positive
from reconstruct.constants import SEED_RADIUS_M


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
    peak (the sweep behind the value: docs/notes/counting.md)."""

    dbscan_min_samples: int = 3
    """DBSCAN core-point threshold, counting the point itself (as sklearn):
    3 means a seed must be detected in at least three frames within eps of
    each other; lone detections and stray pairs become noise (dropped as
    spurious) instead of extra one-seed clusters."""

    sigma_m: float | None = None
    """Standard deviation of the 3D Gaussian smoothing each centre, metres.
    None -> 0.75 x seed_radius_m (1.24 mm).  Mask points lie on the seed
    surface, up to a radius from the centres; a narrower Gaussian makes the
    density over one seed's surface multimodal (extra maxima, an over-count),
    while two touching seeds in one cluster keep two peaks as long as
    sqrt(sigma^2 + scatter^2) < radius."""

    nms_radius_m: float | None = None
    """Suppression radius r of Algorithm 1, metres.  None -> 1.6 x
    seed_radius_m (2.64 mm): below the 3.3 mm spacing of touching seeds, so
    neighbours survive, and wide enough to suppress secondary peaks on the
    far side of one seed's surface."""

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
    falls off over the seed surface (an ablation; docs/notes/counting.md)."""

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
        check_int(self.dbscan_min_samples, what="dbscan_min_samples", minimum=1)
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
