"""A frame's seed label image and what it says about each seed's outline.

Functions over one frame's points and their pixels: :func:`label_image` rasterises the seed instances
(closing small holes where disparity is missing), :func:`boundary_distance` measures how far a pixel
lies inside its label, :func:`silhouette_edges` finds each seed's silhouette (the boundary edges where
the neighbour is background or lies behind it) and :func:`silhouette_incidence` reads each landmark's
incidence angle from the panicle's outline as a vertical cylinder.  Used by
:func:`reconstruct.register.landmarks.frame_landmarks`.

Conventions: pixels are ``(row, col)`` integers, image coordinates ``uv`` are (x = column, y = row);
camera frames are OpenCV (x right, y down, z forward), metres.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from reconstruct import camera as cam


def pixels_from_points(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(n, 2) int64 (row, col) of each camera-frame point's projection, rounded; (-1, -1) behind it."""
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
    """(h, w) Euclidean distance, pixels, from each pixel to the nearest boundary pixel (one whose
    4-neighbour has another label)."""
    b = np.zeros(labels.shape, bool)
    b[1:] |= labels[1:] != labels[:-1]
    b[:-1] |= labels[:-1] != labels[1:]
    b[:, 1:] |= labels[:, 1:] != labels[:, :-1]
    b[:, :-1] |= labels[:, :-1] != labels[:, 1:]
    return ndimage.distance_transform_edt(~b)


def silhouette_edges(labels: np.ndarray, zimg: np.ndarray, zmed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every seed's silhouette edges: ``(instance (e,) int64, uv (e, 2) float64 pixel coordinates)``,
    sorted by instance.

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
