"""Completion of the visible seed count with the seeds hidden inside the panicle.

Cameras see the outer layer of a packed panicle; the interior seeds are never segmented, and
their share varies with the panicle's size and compactness, so a count of the visible seeds
alone tracks the true count only as far as that share is constant.  `estimate_total` keeps the
counted seeds for the outer layer and fills the space inside it at the packing the measured
spacing implies:

1. the seed spacing ``d`` is the median nearest-neighbour distance of the counted sites, and the
   seed radius is ``d / 2``;
2. the envelope is measured from the seed-surface points in cylindrical coordinates about the
   panicle axis: per bin of ``height_bin_spacings * d`` along the axis and per angular sector,
   the ``envelope_percentile``-th percentile of the radial distance, less one seed radius (the
   envelope of the seed *centres*);
3. the volume ``V`` the seeds' cells fill (that envelope widened by half a spacing, the reach of
   a cell beyond its centre) and the volume ``V_shell`` of its outer shell ``shell_spacings * d``
   thick (the outer layer's cells) are summed over the bins (each a cylindrical sector);
4. the counted seeds are the shell's; every hidden seed takes a cell of ``cell_spacings3 * d**3``
   inside it, so ``total = visible + (V - V_shell) / (cell_spacings3 * d**3)``.

The form is chosen for its geometry: on layered cylindrical lattices it stays close to the
lattice count (tests/reconstruct/count/test_total.py).  Its measured accuracy, and the earlier
form it replaced, are in docs/notes/counting.md.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from reconstruct.check import InputError, check_int, check_points, check_positive

logger = logging.getLogger(__name__)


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
            check_positive(getattr(self, name), what=name)
        if not 0.0 < float(self.envelope_percentile) <= 100.0:
            raise InputError(f"envelope_percentile must be in (0, 100]; got {self.envelope_percentile!r}")
        for name in ("sectors", "min_sites"):
            check_int(getattr(self, name), what=name, minimum=1)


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
        """JSON-ready content of ``count.json``'s ``total`` entry."""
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

    The method (spacing, envelope, volumes, total) is in the module docstring.  The interior
    term does not scale with the visible count, so the total does not inherit the count's
    detection rate.  Bins without surface points (never seen) contribute nothing, so the total is
    a lower bound where the cameras miss part of the panicle; a panicle whose interior is sparser
    than the packing (the synthetic generator thins the inner layers of large panicles) is
    over-counted, and the visible count itself misses part of the visible seeds.  The total is
    a predictor to calibrate with a linear fit on panicles of known count, as the paper does
    with its count, rather than an absolute number.

    Parameters
    ----------
    sites : (k, 3) float, metres
        Counted seed sites (`SeedCount.sites`).
    surface_points : (m, 3) float, metres
        Fused-cloud points inside seed masks.
    axis_point, axis_dir : (3,) float
        A point on the panicle axis and its direction (see `reconstruct.camera.ring_axis`).
    config : TotalConfig, optional

    Returns
    -------
    TotalEstimate
        With ``total`` the visible count (and a ``note``) when fewer than ``min_sites`` seeds were
        counted, there are no surface points, or the envelope leaves no room inside its shell.
    """
    cfg = config if config is not None else TotalConfig()
    S = check_points(sites, what="sites")
    M = check_points(surface_points, what="surface_points")
    c, a = _checked_axis(axis_point, axis_dir)
    k = S.shape[0]
    if k < cfg.min_sites or M.shape[0] == 0:
        why = f"{k} counted seeds (< {cfg.min_sites})" if k < cfg.min_sites else "no seed-surface points"
        logger.warning("estimate_total: %s; the total is the visible count", why)
        return TotalEstimate(float(k), k, math.nan, math.nan, math.nan, 1.0, note=why)
    spacing = float(np.median(cKDTree(S).query(S, k=2)[0][:, 1]))
    dz = cfg.height_bin_spacings * spacing
    env = _envelope_radii(M - c, a, dz, cfg)
    V, V_shell = _cell_volumes(env, spacing, dz, cfg)
    if V <= V_shell:  # no room inside the outer layer
        logger.warning(
            "estimate_total: the envelope is thinner than one seed; the total is the visible count"
        )
        return TotalEstimate(float(k), k, spacing, V, V_shell, 1.0, note="envelope thinner than one seed")
    total = k + (V - V_shell) / (cfg.cell_spacings3 * spacing**3)
    return TotalEstimate(total, k, spacing, V, V_shell, total / k)


def _checked_axis(axis_point: np.ndarray, axis_dir: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The axis point and unit direction as (3,) float64, checked finite and non-zero."""
    c = np.asarray(axis_point, dtype=np.float64).reshape(3)
    a = np.asarray(axis_dir, dtype=np.float64).reshape(3)
    if not (np.isfinite(c).all() and np.isfinite(a).all()) or np.linalg.norm(a) == 0:
        raise InputError(
            "axis_point and axis_dir must be finite with a non-zero direction; "
            f"got {c.tolist()}, {a.tolist()}"
        )
    return c, a / np.linalg.norm(a)


def _envelope_radii(X: np.ndarray, a: np.ndarray, dz: float, cfg: TotalConfig) -> np.ndarray:
    """The ``envelope_percentile``-th percentile of the radial distance of the points ``X``
    ((m, 3), relative to a point of the unit axis ``a``) per occupied (height, sector) bin, in
    increasing bin order; bins ``dz`` high from the lowest point."""
    e1 = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    z, rho = X @ a, np.hypot(X @ e1, X @ e2)
    theta = np.arctan2(X @ e2, X @ e1)
    zb = np.floor((z - z.min()) / dz).astype(np.int64)
    tb = np.minimum((theta + np.pi) / (2.0 * np.pi) * cfg.sectors, cfg.sectors - 1).astype(np.int64)
    key = zb * cfg.sectors + tb
    order = np.argsort(key, kind="stable")
    ks, rs = key[order], rho[order]
    _, start = np.unique(ks, return_index=True)
    return np.array([np.percentile(part, cfg.envelope_percentile) for part in np.split(rs, start[1:])])


def _cell_volumes(env: np.ndarray, spacing: float, dz: float, cfg: TotalConfig) -> tuple[float, float]:
    """``(V, V_shell)``, cubic metres: the volume the seeds' cells fill and that of its outer
    shell, summed over the bins (cylindrical sectors ``dz`` high) of envelope radii ``env``."""
    r_seed = 0.5 * spacing
    env_c = np.clip(env - r_seed, 0.0, None)  # the envelope of the seed centres
    # The seeds' cells reach half a spacing beyond the centres; the outer layer's cells are the shell.
    outer = env_c + 0.5 * spacing
    inner = np.clip(outer - cfg.shell_spacings * spacing, 0.0, None)
    wedge = 0.5 * (2.0 * np.pi / cfg.sectors) * dz
    V = float(np.sum(wedge * outer**2))
    V_shell = float(np.sum(wedge * (outer**2 - inner**2)))
    return V, V_shell
