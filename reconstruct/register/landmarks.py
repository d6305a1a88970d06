"""Seed landmarks: one 3D centre per seed instance and frame, with its covariance.

Why landmarks and not ICP on the seed points: stereo smears depth across the depth edges between
seeds (pixels next to a seed in front come out too close, a seed's own silhouette pixels too far).
Towards the panicle's limb nearly every pixel is such an edge pixel, so each cloud bends towards its
own camera there, and two clouds register with a consistent under-rotation about the panicle's axis
that neither a robust loss, eroded masks, point-to-point nor coloured ICP removes (measurements:
docs/notes/registration.md).

A landmark is fitted per seed from what stereo gets right (:func:`frame_landmarks`):

* interior depth points, at least ``interior_px`` from any instance boundary;
* the seed's *silhouette* rays: boundary edges of its mask where the neighbour is background or lies
  behind it (another seed with a larger median depth).  Edges to a seed in front are that seed's
  occluding contour, not this one's: the centroid of a partly hidden seed's mask is off, always away
  from the panicle's axis.

:func:`fit_seed` fits a sphere to both (Gauss-Newton, Huber weights, radius free about the mean seed
radius).  Landmarks beyond ``acos(min_cos_incidence)`` (73 deg at the default) are dropped; incidence
(the angle between the panicle-surface normal and the viewing ray) is read from the panicle's
silhouette as a vertical cylinder (:func:`silhouette_incidence`).  A landmark's covariance is
``lateral_sigma_factor`` / ``along_sigma_factor`` seed radii (0.17 / 0.20 mm) across / along its ray,
over ``cos(incidence)``: wider than the per-landmark scatter at normal incidence, because the errors
of one seed seen from two neighbouring views are not independent.

Landmarks are matched and rigidly fitted between frames in :mod:`reconstruct.register.matching`.

Conventions: camera frames are OpenCV (x right, y down, z forward), metres; pixels are ``(row, col)``
integers, image coordinates ``uv`` are (x = column, y = row).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from reconstruct.check import InputError, shape_text
from reconstruct.fuse import grouped_median
from reconstruct.register.silhouette import (
    boundary_distance,
    label_image,
    pixels_from_points,
    silhouette_edges,
    silhouette_incidence,
)


@dataclass(frozen=True)
class LandmarkConfig:
    """Seed-landmark settings.  Lengths are multiples of the seed radius passed to each function."""

    min_pixels: int = 15
    """Fewest points (pixels with depth) an instance needs to become a landmark."""
    interior_px: float = 2.0
    """Depth points closer than this to an instance boundary, pixels, are not fitted."""
    min_interior: int = 3
    """Fewest interior depth points of a landmark."""
    min_contour: int = 8
    """Fewest silhouette edges of a landmark."""
    depth_sigma_factor: float = 0.09
    """Standard deviation of an interior depth point about the sphere, in seed radii (0.15 mm)."""
    contour_sigma_px: float = 0.5
    """Standard deviation of a silhouette edge's position, pixels."""
    radius_sigma_factor: float = 0.25
    """Prior standard deviation of a seed's radius about the mean seed radius, in seed radii (0 fixes it)."""
    huber: float = 2.0
    """Huber threshold of the per-seed fit and of the rigid fit, in standard deviations."""
    fit_iterations: int = 12
    """Gauss-Newton iterations of the per-seed fit."""
    fill_px: int = 2
    """Pixels without depth mostly surrounded by one label take it, this many times (:func:`label_image`), so
    that a missing disparity inside the panicle does not look like a silhouette."""
    min_cos_incidence: float = 0.3
    """Landmarks whose incidence cosine is below this are dropped (0.3: 73 deg)."""
    lateral_sigma_factor: float = 0.1
    """Standard deviation of a landmark across its viewing ray at normal incidence, in seed radii."""
    along_sigma_factor: float = 0.12
    """Standard deviation of a landmark along its viewing ray at normal incidence, in seed radii."""

    def __post_init__(self) -> None:
        if self.min_pixels < 4 or self.min_interior < 1 or self.min_contour < 3:
            raise InputError(
                f"need min_pixels >= 4, min_interior >= 1, min_contour >= 3; got "
                f"{self.min_pixels}, {self.min_interior}, {self.min_contour}"
            )
        if not 0.0 <= self.min_cos_incidence < 1.0:
            raise InputError(f"min_cos_incidence must be in [0, 1); got {self.min_cos_incidence}")
        if (
            min(
                self.depth_sigma_factor,
                self.contour_sigma_px,
                self.lateral_sigma_factor,
                self.along_sigma_factor,
            )
            <= 0
        ):
            raise InputError(
                "depth_sigma_factor, contour_sigma_px, lateral_sigma_factor and along_sigma_factor "
                "must be > 0"
            )


@dataclass(frozen=True)
class Landmarks:
    """Seed landmarks of one frame, in its camera frame (``len`` is the number of landmarks).

    centres : (m, 3) float64, metres.
    instance : (m,) int64, instance id of each landmark.
    cov : (m, 3, 3) float64, covariance of each centre, m^2.
    incidence : (m,) float64, angle between the panicle-surface normal and the viewing ray, radians.
    """

    centres: np.ndarray
    instance: np.ndarray
    cov: np.ndarray
    incidence: np.ndarray

    def __len__(self) -> int:
        return len(self.centres)


def empty_landmarks() -> Landmarks:
    """A :class:`Landmarks` with no rows."""
    return Landmarks(np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros((0, 3, 3)), np.zeros(0))


def fit_seed(
    points: np.ndarray,
    rays: np.ndarray,
    *,
    radius: float,
    depth_sigma: float,
    ray_sigma,
    radius_sigma: float = 0.0,
    huber: float = 2.0,
    iterations: int = 12,
) -> tuple[np.ndarray, float]:
    """Sphere ``(centre (3,), radius)`` from surface points and silhouette rays, camera frame, metres.

    points : (p, 3) surface points, residual ``|x - c| - r`` with standard deviation ``depth_sigma``.
    rays : (q, 3) unit directions of rays through the camera centre that graze the sphere, residual
    ``distance(c, ray) - r`` with standard deviation ``ray_sigma`` (one float).
    ``radius_sigma`` > 0 frees the radius under a Gaussian prior about ``radius``; 0 fixes it.
    Gauss-Newton with Huber weights at ``huber`` standard deviations, from the points' centroid
    pushed back along its ray by 0.7 ``radius``; stops when a step is below 1e-4 ``radius``.
    One seed of :func:`fit_seeds`.
    """
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    D = np.asarray(rays, dtype=np.float64).reshape(-1, 3)
    if len(P) + len(D) < 3:
        raise InputError(f"fit_seed needs at least 3 points and rays; got {len(P)} points and {len(D)} rays")
    if not len(P):
        raise InputError("fit_seed needs at least one surface point to fix the depth")
    if np.ndim(ray_sigma):
        raise InputError(f"fit_seed takes one ray_sigma for all rays; got shape {np.shape(ray_sigma)}")
    c, r = fit_seeds(
        P,
        np.zeros(len(P), np.int64),
        D,
        np.zeros(len(D), np.int64),
        1,
        radius=radius,
        depth_sigma=depth_sigma,
        ray_sigma=float(ray_sigma),
        radius_sigma=radius_sigma,
        huber=huber,
        iterations=iterations,
    )
    return c[0], float(r[0])


def fit_seeds(
    points: np.ndarray,
    point_seed: np.ndarray,
    rays: np.ndarray,
    ray_seed: np.ndarray,
    n_seeds: int,
    *,
    radius: float,
    depth_sigma: float,
    ray_sigma,
    radius_sigma: float = 0.0,
    huber: float = 2.0,
    iterations: int = 12,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`fit_seed` for many seeds at once: ``(centres (m, 3), radii (m,))``.

    points : (p, 3) with point_seed : (p,) int in [0, m), the seed of each point; rays : (q, 3) with
    ray_seed : (q,); ray_sigma : scalar or (m,) per seed.  Every seed needs at least one point and
    three points and rays together.  The same Gauss-Newton as :func:`fit_seed`, seed by seed (a seed
    stops when its step is below 1e-4 radius), with the normal equations summed per seed.
    """
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    D = np.asarray(rays, dtype=np.float64).reshape(-1, 3)
    sp = np.asarray(point_seed, dtype=np.int64)
    sq = np.asarray(ray_seed, dtype=np.int64)
    m = int(n_seeds)
    npts = np.bincount(sp, minlength=m)
    if m == 0:
        return np.zeros((0, 3)), np.zeros(0)
    if (npts < 1).any() or (npts + np.bincount(sq, minlength=m) < 3).any():
        raise InputError("fit_seeds needs at least one surface point and 3 points and rays per seed")
    srs = np.broadcast_to(np.asarray(ray_sigma, dtype=np.float64), (m,))
    c = np.stack([np.bincount(sp, P[:, k], m) for k in range(3)], 1) / npts[:, None]
    c = c + c / np.linalg.norm(c, axis=1, keepdims=True) * radius * 0.7
    r = np.full(m, float(radius))
    free = radius_sigma > 0
    nv = 4 if free else 3
    sig_p = np.full(len(P), float(depth_sigma))
    sig_q = srs[sq]
    active = np.ones(m, bool)
    for _ in range(int(iterations)):
        # Only the seeds still moving are refitted: each seed's normal equations are its own, so the
        # others' rows would only add zero steps (the same sums, in the same order, for every seed).
        ip, iq = np.flatnonzero(active[sp]), np.flatnonzero(active[sq])
        ids = np.flatnonzero(active)
        compact = np.cumsum(active) - 1
        cs, rs = c[ids], r[ids]
        seg = compact[np.concatenate([sp[ip], sq[iq]])]
        sig = np.concatenate([sig_p[ip], sig_q[iq]])
        J = np.empty((len(seg), 4))
        J[:, 3] = -1.0 / sig
        res = np.empty(len(seg))
        _whitened_residuals(P[ip], compact[sp[ip]], D[iq], compact[sq[iq]], cs, rs, sig, res, J)
        dx = _seed_steps(
            seg, J[:, :nv], res, len(ids), rs, radius=radius, radius_sigma=radius_sigma, huber=huber
        )
        c[ids] = cs + dx[:, :3]
        if free:
            r[ids] = rs + dx[:, 3]
        active[ids] = np.einsum("ij,ij->i", dx[:, :3], dx[:, :3]) >= (1e-4 * radius) ** 2
        if not active.any():
            break
    return c, r


def _whitened_residuals(
    P: np.ndarray,
    sp: np.ndarray,
    D: np.ndarray,
    sq: np.ndarray,
    c: np.ndarray,
    r: np.ndarray,
    sig: np.ndarray,
    res: np.ndarray,
    J: np.ndarray,
) -> None:
    """Fill ``res`` (p + q,) and ``J[:, :3]`` with the whitened residuals of :func:`fit_seeds` and their
    derivatives in the centres: first the points' ``|x - c| - r``, then the rays' ``distance(c, ray) - r``,
    each over its standard deviation ``sig``.  ``J[:, 3]`` (the radius column, ``-1 / sig``) is fixed."""
    d = P - c[sp]
    n = np.sqrt(np.einsum("ij,ij->i", d, d))
    res[: len(P)] = n - r[sp]
    J[: len(P), :3] = d / -n[:, None]
    if len(D):
        cq = c[sq]
        perp = cq - np.einsum("ij,ij->i", D, cq)[:, None] * D
        mq = np.sqrt(np.einsum("ij,ij->i", perp, perp))
        res[len(P) :] = mq - r[sq]
        J[len(P) :, :3] = perp / mq[:, None]
    res /= sig
    J[:, :3] /= sig[:, None]


def _seed_steps(
    seg: np.ndarray,
    J: np.ndarray,
    res: np.ndarray,
    m: int,
    r: np.ndarray,
    *,
    radius: float,
    radius_sigma: float,
    huber: float,
) -> np.ndarray:
    """(m, nv) Gauss-Newton steps of :func:`fit_seeds`, one per seed, from the normal equations summed per
    seed (``seg``: the seed of each residual) with Huber weights; nv = ``J.shape[1]``, 4 with the radius
    free under its Gaussian prior, else 3."""
    nv = J.shape[1]
    wgt = 1.0 / np.maximum(1.0, np.abs(res) / huber)
    H = np.zeros((m, nv, nv))
    for a_, b_ in zip(*np.triu_indices(nv)):
        H[:, a_, b_] = H[:, b_, a_] = np.bincount(seg, J[:, a_] * J[:, b_] * wgt, m)
    g = np.stack([np.bincount(seg, J[:, k] * wgt * res, m) for k in range(nv)], 1)
    if nv == 4:
        H[:, 3, 3] += 1.0 / radius_sigma**2
        g[:, 3] += (r - radius) / radius_sigma**2
    tr = np.trace(H, axis1=1, axis2=2)
    return -np.linalg.solve(H + 1e-9 * tr[:, None, None] * np.eye(nv)[None], g[..., None])[..., 0]


def frame_landmarks(
    points,
    instance,
    pixels,
    K,
    width: int,
    height: int,
    *,
    seed_radius: float,
    config: LandmarkConfig | None = None,
    keep: np.ndarray | None = None,
) -> Landmarks:
    """Seed landmarks of one frame (see the module docstring).

    points : (n, 3) camera frame, metres; instance : (n,) int, 0 = not a seed; pixels : (n, 2) int
    (row, col) of each point in the left image (None: the rounded projections of the points);
    K : (3, 3); width, height : image size.  seed_radius : mean seed radius, metres.
    config : :class:`LandmarkConfig` (None: the defaults).  keep : (n,) bool, points whose instances
    may become landmarks (e.g. score >= min_confidence); all seed points still shape the silhouettes.
    """
    config = LandmarkConfig() if config is None else config
    P = np.asarray(points, dtype=np.float64)
    raw = np.asarray(instance, dtype=np.int64)
    K = np.asarray(K, dtype=np.float64)
    pix = pixels_from_points(P, K) if pixels is None else np.asarray(pixels, dtype=np.int64)
    if pix.shape != (len(P), 2):
        raise InputError(
            f"pixels must be (n, 2) = ({len(P)}, 2) (row, col); got shape {shape_text(pix.shape)}"
        )
    sel = raw > 0
    if keep is not None:
        sel &= np.asarray(keep, bool)
    if not sel.any():
        return empty_landmarks()
    # Instances as compact labels 1..m (ids may be any positive integers).
    seed_ids = np.unique(raw[raw > 0])
    inst = np.zeros(len(raw), np.int64)
    inst[raw > 0] = np.searchsorted(seed_ids, raw[raw > 0]) + 1
    crop = _crop_labels(pix, inst, P[:, 2], int(width), int(height), config.fill_px)
    if crop is None:
        return empty_landmarks()
    ev = _seed_evidence(P, inst, crop, config)
    cand = np.unique(inst[sel])
    cand = cand[
        (ev.n_points[cand] >= config.min_pixels)
        & (ev.n_inner[cand] >= config.min_interior)
        & (ev.n_edges[cand] >= config.min_contour)
    ]
    if not len(cand):
        return empty_landmarks()
    r0 = float(seed_radius)
    C = _fit_candidates(P, inst, cand, ev, K, r0, config)
    return _with_covariances(C, seed_ids[cand - 1], crop, K, r0, config)


class _Crop(NamedTuple):
    """A frame's label image inside its points' bounding box (:func:`_crop_labels`).

    labels, zimg : (h, w) from :func:`label_image`.  pixels : (n, 2) int64 (row, col) of each point in
    the crop, -1 for points outside the image.  inside : (n,) bool, points inside the image.
    origin : (row, col) of the crop's first pixel in the image.
    """

    labels: np.ndarray
    zimg: np.ndarray
    pixels: np.ndarray
    inside: np.ndarray
    origin: tuple[int, int]


def _crop_labels(
    pix: np.ndarray, inst: np.ndarray, z: np.ndarray, width: int, height: int, fill_px: int
) -> _Crop | None:
    """The label image of the points' bounding box, padded for the hole filling; None when no point
    lies inside the image.

    A panicle fills a few per cent of a frame: outside the box every pixel is background, so labels,
    boundaries and silhouettes there are the same as in the full image.
    """
    inside = (pix[:, 0] >= 0) & (pix[:, 0] < height) & (pix[:, 1] >= 0) & (pix[:, 1] < width)
    if not inside.any():
        return None
    pad = int(fill_px) + 2
    o_r, o_c = max(int(pix[inside, 0].min()) - pad, 0), max(int(pix[inside, 1].min()) - pad, 0)
    e_r, e_c = (
        min(int(pix[inside, 0].max()) + pad + 1, int(height)),
        min(int(pix[inside, 1].max()) + pad + 1, int(width)),
    )
    pixc = np.where(inside[:, None], pix - np.array([o_r, o_c]), -1)
    labels, zimg = label_image(pixc, inst, z, (e_r - o_r, e_c - o_c), fill_px)
    return _Crop(labels, zimg, pixc, inside, (o_r, o_c))


class _SeedEvidence(NamedTuple):
    """What a frame's image says about each compact seed label 0..L-1 (:func:`_seed_evidence`).

    zmed : (L,) median depth, metres (inf for label 0).  edge_label : (e,) label of each silhouette edge,
    sorted; edge_uv : (e, 2) its midpoint in image coordinates (x = column, y = row).  inner : (n,) bool,
    seed points at least ``interior_px`` from any boundary.  n_points, n_inner, n_edges : (L,) counts of
    points, interior points and silhouette edges per label.
    """

    zmed: np.ndarray
    edge_label: np.ndarray
    edge_uv: np.ndarray
    inner: np.ndarray
    n_points: np.ndarray
    n_inner: np.ndarray
    n_edges: np.ndarray


def _seed_evidence(P: np.ndarray, inst: np.ndarray, crop: _Crop, config: LandmarkConfig) -> _SeedEvidence:
    """Each seed's median depth, silhouette edges and interior points; P : (n, 3) points, inst : (n,)
    compact labels."""
    o_r, o_c = crop.origin
    dist = np.zeros(len(P))
    dist[crop.inside] = boundary_distance(crop.labels)[
        crop.pixels[crop.inside, 0], crop.pixels[crop.inside, 1]
    ]
    zmed = np.full(int(inst.max()) + 1, np.inf)
    uniq, med = grouped_median(P[:, 2], inst)
    zmed[uniq] = med
    zmed[0] = np.inf
    e_lab, e_uv = silhouette_edges(crop.labels, crop.zimg, zmed)
    e_uv += np.array([o_c, o_r], dtype=np.float64)
    eu, ec = np.unique(e_lab, return_counts=True)
    n_edges = np.zeros(len(zmed), np.int64)
    n_edges[eu] = ec
    n_pts = np.bincount(inst, minlength=len(zmed))
    is_inner = (inst > 0) & (dist >= config.interior_px)
    n_inner = np.bincount(inst[is_inner], minlength=len(zmed))
    return _SeedEvidence(zmed, e_lab, e_uv, is_inner, n_pts, n_inner, n_edges)


def _fit_candidates(
    P: np.ndarray,
    inst: np.ndarray,
    cand: np.ndarray,
    ev: _SeedEvidence,
    K: np.ndarray,
    r0: float,
    config: LandmarkConfig,
) -> np.ndarray:
    """(k, 3) sphere centres of the candidate labels ``cand`` (k,), from their interior points and
    silhouette rays (:func:`fit_seeds`); r0 : mean seed radius, metres."""
    slot = np.full(len(ev.zmed), -1, np.int64)
    slot[cand] = np.arange(len(cand))
    pts_k = np.nonzero(ev.inner & (slot[inst] >= 0))[0]
    ray_k = np.nonzero(slot[ev.edge_label] >= 0)[0]
    rays = np.c_[ev.edge_uv[ray_k], np.ones(len(ray_k))] @ np.linalg.inv(K).T
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    C, _ = fit_seeds(
        P[pts_k],
        slot[inst[pts_k]],
        rays,
        slot[ev.edge_label[ray_k]],
        len(cand),
        radius=r0,
        depth_sigma=config.depth_sigma_factor * r0,
        ray_sigma=config.contour_sigma_px * ev.zmed[cand] / K[0, 0],
        radius_sigma=config.radius_sigma_factor * r0,
        huber=config.huber,
        iterations=config.fit_iterations,
    )
    return C


def _with_covariances(
    C: np.ndarray, ids: np.ndarray, crop: _Crop, K: np.ndarray, r0: float, config: LandmarkConfig
) -> Landmarks:
    """The :class:`Landmarks` of centres C (k, 3) with instance ids (k,): those seen at an incidence whose
    cosine is at least ``min_cos_incidence``, with covariances widened by ``1 / cos(incidence)``."""
    inc = silhouette_incidence(crop.labels, C, K, r0, origin=crop.origin)
    cosi = np.cos(inc)
    ok = cosi >= config.min_cos_incidence
    C, ids, inc, cosi = C[ok], ids[ok], inc[ok], cosi[ok]
    ray = C / np.linalg.norm(C, axis=1, keepdims=True)
    s_l = config.lateral_sigma_factor * r0 / cosi
    s_a = config.along_sigma_factor * r0 / cosi
    cov = s_l[:, None, None] ** 2 * np.eye(3)[None] + (s_a**2 - s_l**2)[:, None, None] * np.einsum(
        "ni,nj->nij", ray, ray
    )
    return Landmarks(C, ids, cov, inc)
