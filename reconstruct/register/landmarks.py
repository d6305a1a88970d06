"""TODO: module docstring."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from reconstruct import camera as cam
from reconstruct.check import InputError
from reconstruct.fuse import grouped_median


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
                "depth_sigma_factor, contour_sigma_px, lateral_sigma_factor and along_sigma_factor must be > 0"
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


# ------------------------------------------------------------------ label image


def pixels_from_points(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(n, 2) int64 (row, col) of each camera-frame point's projection, rounded; (-1, -1) behind the camera."""
    uv, _ = cam.project(np.asarray(points, dtype=np.float64), np.asarray(K, dtype=np.float64))
    rc = np.full((len(uv), 2), -1, np.int64)  # behind the camera: outside the image
    ok = np.isfinite(uv).all(axis=1)
    rc[ok] = np.rint(uv[ok, ::-1]).astype(np.int64)
    return rc


def label_image(
    pixels: np.ndarray, instance: np.ndarray, depth: np.ndarray, shape: tuple[int, int], fill_px: int = 2
) -> tuple[np.ndarray, np.ndarray]:
    """``(labels, z)`` images of one frame from its points.

    pixels : (n, 2) int (row, col); instance : (n,) int, 0 = not a seed; depth : (n,) z, metres;
    shape : (h, w).  labels : (h, w) int64, -1 = no point, 0 = non-seed point, > 0 = seed instance;
    z : (h, w) float64, NaN where no point.  Pixels without a point whose 8-neighbourhood holds at least 5
    pixels of one label take that label (ties: the smaller), ``fill_px`` times, so that holes (missing
    disparities) close while a straight or convex edge against the background (at most 3 or 4 such
    neighbours) does not grow; their z stays NaN.
    Points outside the image are ignored.
    """
    h, w = shape
    lab = np.full((h, w), -1, np.int64)
    z = np.full((h, w), np.nan)
    r, c = pixels[:, 0], pixels[:, 1]
    ok = (r >= 0) & (r < h) & (c >= 0) & (c < w)
    lab[r[ok], c[ok]] = instance[ok]
    z[r[ok], c[ok]] = depth[ok]
    if fill_px > 0 and ok.any():
        # Fill only within the labelled pixels' bounding box (the panicle; the rest is background).
        m = int(fill_px)
        r0, r1 = max(int(r[ok].min()) - m, 0), min(int(r[ok].max()) + m + 1, h)
        c0, c1 = max(int(c[ok].min()) - m, 0), min(int(c[ok].max()) + m + 1, w)
        sub = lab[r0:r1, c0:c1]
        hh, ww = sub.shape
        for _ in range(m):
            P = np.pad(sub, 1, constant_values=-1)
            # Holes with at least 5 labelled 8-neighbours (the only ones that can fill).
            n_lab = sum(
                (P[1 + dr : 1 + dr + hh, 1 + dc : 1 + dc + ww] >= 0).astype(np.int8)
                for dr in (-1, 0, 1)
                for dc in (-1, 0, 1)
                if dr or dc
            )
            hr, hc = np.nonzero((sub < 0) & (n_lab >= 5))
            if not len(hr):
                break
            nb = np.stack([P[1 + dr + hr, 1 + dc + hc] for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc])
            best = np.full(len(hr), -1, np.int64)
            best_n = np.zeros(len(hr), np.int64)
            for k in range(8):
                cand = nb[k]
                cnt = (nb == cand[None]).sum(axis=0)
                better = (cand >= 0) & ((cnt > best_n) | ((cnt == best_n) & (cand < best)))
                best = np.where(better, cand, best)
                best_n = np.where(better, cnt, best_n)
            fill = best_n >= 5
            if not fill.any():
                break
            sub[hr[fill], hc[fill]] = best[fill]
    return lab, z


def boundary_distance(labels: np.ndarray) -> np.ndarray:
    """(h, w) Euclidean distance, pixels, from each pixel to the nearest pixel whose 4-neighbour has another label."""
    from scipy import ndimage

    b = np.zeros(labels.shape, bool)
    b[1:] |= labels[1:] != labels[:-1]
    b[:-1] |= labels[:-1] != labels[1:]
    b[:, 1:] |= labels[:, 1:] != labels[:, :-1]
    b[:, :-1] |= labels[:, :-1] != labels[:, 1:]
    return ndimage.distance_transform_edt(~b)


def silhouette_edges(labels: np.ndarray, zimg: np.ndarray, zmed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every seed's silhouette edges: ``(instance (e,) int64, uv (e, 2) float64 pixel coordinates)``, by instance.

    labels, zimg : from :func:`label_image`; zmed : (max id + 1,) median depth of each seed instance.
    An edge between a seed pixel and its 4-neighbour of another label is a silhouette of that seed
    unless the neighbour lies in front of it: another seed with a smaller median depth, or a non-seed
    point closer than the seed's median depth.  Neighbours without a point (or outside the image) are
    background.  ``uv`` is the edge's midpoint (x = column, y = row).
    """
    h, w = labels.shape
    P = np.pad(labels, 1, constant_values=-1)
    Z = np.pad(zimg, 1, constant_values=np.nan)
    seed = labels > 0
    zu = np.where(seed, zmed[np.maximum(labels, 0)], np.inf)
    out_l, out_uv = [], []
    for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        nb = P[1 + dr : 1 + dr + h, 1 + dc : 1 + dc + w]
        edge = seed & (nb != labels)
        zn = np.full((h, w), np.inf)
        on_seed = edge & (nb > 0)
        zn[on_seed] = zmed[nb[on_seed]]
        other = edge & (nb == 0)
        zz = Z[1 + dr : 1 + dr + h, 1 + dc : 1 + dc + w]
        zn[other] = np.where(np.isfinite(zz[other]), zz[other], np.inf)
        rows, cols = np.nonzero(edge & (zn > zu))
        out_l.append(labels[rows, cols])
        out_uv.append(np.c_[cols + 0.5 * dc, rows + 0.5 * dr])
    lab = np.concatenate(out_l)
    uv = np.concatenate(out_uv).astype(np.float64)
    order = np.argsort(lab, kind="stable")
    return lab[order], uv[order]


def silhouette_incidence(
    labels: np.ndarray,
    centres: np.ndarray,
    K: np.ndarray,
    seed_radius: float,
    origin: tuple[int, int] = (0, 0),
) -> np.ndarray:
    """(m,) incidence angle, radians, of each landmark on a vertical-cylinder model of the panicle.

    In the image rows within one seed radius of a landmark's projection the seed pixels span
    ``[u_min, u_max]``; the landmark's centre lies on a cylinder of radius ``half width - r_px`` about
    the span's mid-line, so ``sin(incidence) = |u - u_mid| / (half width - r_px)``, clipped to 1.
    ``origin`` : (row, col) of ``labels[0, 0]`` in the image of ``K`` (a crop of it).
    """
    h, w = labels.shape
    o_r, o_c = int(origin[0]), int(origin[1])
    seed = labels > 0
    cols = np.arange(w) + o_c
    any_row = seed.any(axis=1)
    lo = np.where(any_row, np.where(seed, cols[None], w + o_c).min(axis=1), -1)
    hi = np.where(any_row, np.where(seed, cols[None], -1).max(axis=1), -1)
    uv, z = cam.project(centres, K)
    out = np.full(len(centres), np.pi / 2)
    for k, ((u, v), zz) in enumerate(zip(uv, z)):
        if not (np.isfinite(u) and zz > 0):
            continue
        rpx = K[0, 0] * seed_radius / zz
        r0, r1 = max(int(math.floor(v - rpx)) - o_r, 0), min(int(math.ceil(v + rpx)) - o_r, h - 1)
        if r1 < r0:
            continue
        ok = hi[r0 : r1 + 1] >= 0
        if not ok.any():
            continue
        a, b = lo[r0 : r1 + 1][ok].min(), hi[r0 : r1 + 1][ok].max()
        half = 0.5 * (b - a + 1) - rpx
        s = abs(u - 0.5 * (a + b)) / max(half, 1e-9)
        out[k] = math.asin(min(s, 1.0))
    return out


# ------------------------------------------------------------------ per-seed fit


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
    seg = np.concatenate([sp, sq])
    sig = np.concatenate([np.full(len(P), float(depth_sigma)), srs[sq]])
    J = np.empty((len(seg), 4))
    J[:, 3] = -1.0 / sig
    res = np.empty(len(seg))
    active = np.ones(m, bool)
    iu = np.triu_indices(nv)
    for _ in range(int(iterations)):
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
        wgt = 1.0 / np.maximum(1.0, np.abs(res) / huber)
        H = np.zeros((m, nv, nv))
        for a_, b_ in zip(*iu):
            H[:, a_, b_] = H[:, b_, a_] = np.bincount(seg, J[:, a_] * J[:, b_] * wgt, m)
        g = np.stack([np.bincount(seg, J[:, k] * wgt * res, m) for k in range(nv)], 1)
        if free:
            H[:, 3, 3] += 1.0 / radius_sigma**2
            g[:, 3] += (r - radius) / radius_sigma**2
        tr = np.trace(H, axis1=1, axis2=2)
        dx = -np.linalg.solve(H + 1e-9 * tr[:, None, None] * np.eye(nv)[None], g[..., None])[..., 0]
        dx[~active] = 0.0
        c = c + dx[:, :3]
        if free:
            r = r + dx[:, 3]
        active &= np.einsum("ij,ij->i", dx[:, :3], dx[:, :3]) >= (1e-4 * radius) ** 2
        if not active.any():
            break
    return c, r


def frame_landmarks(
    points,
    instance,
    pixels,
    K,
    width: int,
    height: int,
    *,
    seed_radius: float,
    config: LandmarkConfig = LandmarkConfig(),
    keep: np.ndarray | None = None,
) -> Landmarks:
    """Seed landmarks of one frame (see the module docstring).

    points : (n, 3) camera frame, metres; instance : (n,) int, 0 = not a seed; pixels : (n, 2) int
    (row, col) of each point in the left image (None: the rounded projections of the points);
    K : (3, 3); width, height : image size.  seed_radius : mean seed radius, metres.
    keep : (n,) bool, points whose instances may become landmarks (e.g. score >= min_confidence);
    all seed points still shape the silhouettes.
    """
    P = np.asarray(points, dtype=np.float64)
    raw = np.asarray(instance, dtype=np.int64)
    K = np.asarray(K, dtype=np.float64)
    pix = pixels_from_points(P, K) if pixels is None else np.asarray(pixels, dtype=np.int64)
    if pix.shape != (len(P), 2):
        raise InputError(f"pixels must be (n, 2) = ({len(P)}, 2) (row, col); got shape {pix.shape}")
    sel = raw > 0
    if keep is not None:
        sel &= np.asarray(keep, bool)
    if not sel.any():
        return empty_landmarks()
    # Instances as compact labels 1..m (ids may be any positive integers).
    seed_ids = np.unique(raw[raw > 0])
    inst = np.zeros(len(raw), np.int64)
    inst[raw > 0] = np.searchsorted(seed_ids, raw[raw > 0]) + 1
    r0 = float(seed_radius)
    Kinv = np.linalg.inv(K)
    # Work inside the points' bounding box (a panicle fills a few per cent of a frame): outside it every
    # pixel is background, so labels, boundaries and silhouettes there are the same as in the full image.
    inside = (pix[:, 0] >= 0) & (pix[:, 0] < height) & (pix[:, 1] >= 0) & (pix[:, 1] < width)
    if not inside.any():
        return empty_landmarks()
    pad = int(config.fill_px) + 2
    o_r, o_c = max(int(pix[inside, 0].min()) - pad, 0), max(int(pix[inside, 1].min()) - pad, 0)
    e_r, e_c = (
        min(int(pix[inside, 0].max()) + pad + 1, int(height)),
        min(int(pix[inside, 1].max()) + pad + 1, int(width)),
    )
    pixc = np.where(inside[:, None], pix - np.array([o_r, o_c]), -1)
    labels, zimg = label_image(pixc, inst, P[:, 2], (e_r - o_r, e_c - o_c), config.fill_px)
    dist = np.zeros(len(P))
    dist[inside] = boundary_distance(labels)[pixc[inside, 0], pixc[inside, 1]]
    # Each instance's median depth.
    zmed = np.full(int(inst.max()) + 1, np.inf)
    uniq, med = grouped_median(P[:, 2], inst)
    zmed[uniq] = med
    zmed[0] = np.inf
    e_lab, e_uv = silhouette_edges(labels, zimg, zmed)
    e_uv += np.array([o_c, o_r], dtype=np.float64)
    eu, es, ec = np.unique(e_lab, return_index=True, return_counts=True)
    n_edges = np.zeros(len(zmed), np.int64)
    n_edges[eu] = ec
    n_pts = np.bincount(inst, minlength=len(zmed))
    is_inner = (inst > 0) & (dist >= config.interior_px)
    n_inner = np.bincount(inst[is_inner], minlength=len(zmed))
    cand = np.unique(inst[sel])
    cand = cand[
        (n_pts[cand] >= config.min_pixels)
        & (n_inner[cand] >= config.min_interior)
        & (n_edges[cand] >= config.min_contour)
    ]
    if not len(cand):
        return empty_landmarks()
    slot = np.full(len(zmed), -1, np.int64)
    slot[cand] = np.arange(len(cand))
    pts_k = np.nonzero(is_inner & (slot[inst] >= 0))[0]
    ray_k = np.nonzero(slot[e_lab] >= 0)[0]
    rays = np.c_[e_uv[ray_k], np.ones(len(ray_k))] @ Kinv.T
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    C, _ = fit_seeds(
        P[pts_k],
        slot[inst[pts_k]],
        rays,
        slot[e_lab[ray_k]],
        len(cand),
        radius=r0,
        depth_sigma=config.depth_sigma_factor * r0,
        ray_sigma=config.contour_sigma_px * zmed[cand] / K[0, 0],
        radius_sigma=config.radius_sigma_factor * r0,
        huber=config.huber,
        iterations=config.fit_iterations,
    )
    ids = seed_ids[cand - 1]
    inc = silhouette_incidence(labels, C, K, r0, origin=(o_r, o_c))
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
