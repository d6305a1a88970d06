"""Spatial blocks of a cloud and their projected bounds: the culling both torch back ends share.

A cloud is sorted along a 3D Morton (Z-order) curve and cut into blocks of consecutive
points; each block keeps the axis-aligned box of its points (grown by the largest disc
radius for surfels).  Projecting a block's 8 box corners bounds where its points can land in
a camera, so a render only touches the blocks that can reach its pixels.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from metrics.render.base import NEAR_M
from reconstruct.camera import invert


def _spread_bits(v: np.ndarray) -> np.ndarray:
    """Insert two zero bits between the bits of 10-bit integers (for 3D Morton codes)."""
    v = v.astype(np.int64)
    v = (v | (v << 16)) & 0x030000FF
    v = (v | (v << 8)) & 0x0300F00F
    v = (v | (v << 4)) & 0x030C30C3
    return (v | (v << 2)) & 0x09249249


def morton_order(points: np.ndarray) -> np.ndarray:
    """Permutation (n,) int64 sorting (n, 3) points along a 3D Morton (Z-order) curve.

    Points are quantised to a 1024^3 grid over their bounding box; consecutive points in
    the result are spatially close, which makes the scattered pixels coherent in memory
    and lets blocks of points be culled.
    The order of points in one grid cell is unspecified (nothing depends on it).
    """
    n = points.shape[0]
    if n == 0:
        return np.zeros(0, np.int64)
    lo = points.min(axis=0)
    span = np.maximum(points.max(axis=0) - lo, 1e-12)
    q = np.minimum(((points - lo) * (1024.0 / span)).astype(np.int64), 1023)
    code = _spread_bits(q[:, 0]) | (_spread_bits(q[:, 1]) << 1) | (_spread_bits(q[:, 2]) << 2)
    return np.argsort(code)


def box_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(m, 8, 3) corners of m axis-aligned boxes given (m, 3) lower and upper corners."""
    return np.stack([np.where(np.array(bits, bool), hi, lo) for bits in np.ndindex(2, 2, 2)], axis=1)


class BlockBounds(NamedTuple):
    """Projected pixel bounds of every block of points (arrays over blocks).

    umin, umax, vmin, vmax : (m,) float64 pixel bounds (meaningful where ``front``).
    front : (m,) bool, the block lies in front of the near plane.
    straddle : (m,) bool, the block straddles the near plane (cannot be bounded).
    """

    umin: np.ndarray
    umax: np.ndarray
    vmin: np.ndarray
    vmax: np.ndarray
    front: np.ndarray
    straddle: np.ndarray


def block_bounds(corners: np.ndarray, origin: np.ndarray, K: np.ndarray, T: np.ndarray) -> BlockBounds | None:
    """Projected pixel bounds of blocks given their box ``corners`` (m, 8, 3), relative to ``origin``.

    A block's camera-frame bounding box (from its 8 world corners) in front of the near
    plane (``front``) bounds ``x/z`` and ``y/z`` at its corners (both are monotone in x, y
    and in z there); a block that straddles the near plane cannot be bounded
    (``straddle``); the rest lie behind it.  None for a cloud without blocks.
    """
    if corners.shape[0] == 0:
        return None
    Tcw = invert(T)
    R = Tcw[:3, :3]
    cam = corners @ R.T + (Tcw[:3, 3] + R @ origin)
    zmin, zmax = cam[..., 2].min(axis=1), cam[..., 2].max(axis=1)
    front = zmin > NEAR_M
    safe_z = np.where(cam[..., 2] > NEAR_M, cam[..., 2], 1.0)
    rx = cam[..., 0] / safe_z
    ry = cam[..., 1] / safe_z
    umin = K[0, 0] * rx.min(axis=1) + K[0, 2]
    umax = K[0, 0] * rx.max(axis=1) + K[0, 2]
    vmin = K[1, 1] * ry.min(axis=1) + K[1, 2]
    vmax = K[1, 1] * ry.max(axis=1) + K[1, 2]
    return BlockBounds(umin, umax, vmin, vmax, front, (~front) & (zmax > NEAR_M))


def blocks_hitting(bounds: BlockBounds | None, boxes, margin_px: float) -> np.ndarray:
    """Indices of the blocks whose projection, grown by ``margin_px``, may reach a pixel box.

    boxes : sequence of ``(x0, x1, y0, y1)`` inclusive pixel boxes.  Blocks that straddle the
    near plane are always included.
    """
    if bounds is None or not len(boxes):
        return np.zeros(0, np.int64)
    umin, umax, vmin, vmax, front, straddle = bounds
    g = margin_px
    bx = np.asarray(boxes, dtype=np.float64)  # (j, 4): x0, x1, y0, y1
    hit = (
        (umax[:, None] >= bx[:, 0] - g)
        & (umin[:, None] <= bx[:, 1] + g)
        & (vmax[:, None] >= bx[:, 2] - g)
        & (vmin[:, None] <= bx[:, 3] + g)
    ).any(axis=1)
    return np.flatnonzero((front & hit) | straddle)
