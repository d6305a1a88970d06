"""Spatial blocks of a cloud and their projected bounds: the culling both torch back ends share.

A cloud is sorted along a 3D Morton (Z-order) curve and cut into blocks of consecutive
points; each block keeps a sphere that bounds its points (grown by the largest disc radius for
surfels), and consecutive blocks are gathered into groups with a sphere of their own
(:func:`block_tree`, built once per cloud).  A sphere's projection has a closed-form bound
(:func:`sphere_bounds`, one projected centre per sphere), so a view tests the groups against its
pixel boxes, then only the blocks of the groups that can reach them (:func:`blocks_reaching`),
and a render only touches the points of the blocks that can reach its pixels.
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
    code = np.zeros(n, np.int64)
    for k in range(3):  # column by column: numpy reduces and maps a strided column faster than (n, 3)
        col = points[:, k]
        lo = col.min()
        scale = 1024.0 / max(col.max() - lo, 1e-12)
        code |= _spread_bits(np.minimum(((col - lo) * scale).astype(np.int64), 1023)) << k
    return np.argsort(code)


class BlockBounds(NamedTuple):
    """Projected pixel bounds of blocks of points (arrays over blocks).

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


class BlockTree(NamedTuple):
    """Bounding spheres of the blocks of a Morton-ordered cloud and of groups of consecutive blocks.

    size : points per block (block j holds positions ``j size .. (j + 1) size - 1``).
    centres, radii : (m,) spheres of the m blocks, metres, relative to the cloud's origin.
    group : blocks per group (group g holds blocks ``g group .. (g + 1) group - 1``).
    group_centres, group_radii : spheres of the groups, each bounding its blocks' spheres.
    """

    size: int
    centres: np.ndarray
    radii: np.ndarray
    group: int
    group_centres: np.ndarray
    group_radii: np.ndarray

    @property
    def n_blocks(self) -> int:
        return int(self.radii.shape[0])


def _padded(a: np.ndarray, size: int) -> np.ndarray:
    """(m, size) blocks of consecutive values of a 1-D array (n >= 1), the last padded with its last value."""
    m = -(-a.shape[0] // size)
    return np.concatenate([a, np.repeat(a[-1:], m * size - a.shape[0])]).reshape(m, size)


def _enclosing(parts: list[np.ndarray], parts_r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Spheres bounding the (m, k) part spheres of each row: centred on the box of the parts' centres
    grown by their radii, reaching the farthest part.  parts : x, y, z of the parts' centres, (m, k) each."""
    c = [((p - parts_r).min(axis=1) + (p + parts_r).max(axis=1)) / 2.0 for p in parts]
    d2 = sum((p - ck[:, None]) ** 2 for p, ck in zip(parts, c))
    return np.stack(c, axis=1), (np.sqrt(d2) + parts_r).max(axis=1)


def block_tree(rel: np.ndarray, size: int, group: int, grow: np.ndarray | None = None) -> BlockTree:
    """The :class:`BlockTree` of (n, 3) Morton-ordered points ``rel`` (relative to the cloud's origin).

    size, group : points per block, blocks per group.  grow : (n,) float, a radius about each point
    that its render may reach (surfel discs), or None.  Each sphere is centred on the bounding box of
    its parts (points grown by ``grow``, or blocks' spheres) and reaches the farthest part, in float64.
    """
    n = rel.shape[0]
    if n == 0:
        z3, z1 = np.zeros((0, 3)), np.zeros(0)
        return BlockTree(size, z3, z1, group, z3, z1)
    cols = [_padded(np.asarray(rel[:, k], dtype=np.float64), size) for k in range(3)]
    g = np.zeros_like(cols[0]) if grow is None else _padded(np.asarray(grow, dtype=np.float64), size)
    centres, radii = _enclosing(cols, g)
    group_c, group_r = _enclosing([_padded(centres[:, k], group) for k in range(3)], _padded(radii, group))
    return BlockTree(size, centres, radii, group, group_c, group_r)


def sphere_bounds(
    centres: np.ndarray, radii: np.ndarray, origin: np.ndarray, K: np.ndarray, T: np.ndarray
) -> BlockBounds | None:
    """Projected pixel bounds of spheres (``centres`` (m, 3) relative to ``origin``, ``radii`` (m,) metres).

    A sphere of radius ρ about camera-frame ``(x, y, z)`` with ``z - ρ`` beyond the near plane
    (``front``) projects within ``|x'/z' - x/z| <= ρ sqrt(x² + z²) / (z (z - ρ))`` (Cauchy-Schwarz
    on ``(z dx - x dz) / (z (z + dz))``), and likewise for y; a sphere that reaches the near plane
    cannot be bounded (``straddle``); the rest lie behind it.  None for no sphere.
    """
    if centres.shape[0] == 0:
        return None
    Tcw = invert(T)
    R = Tcw[:3, :3]
    cam = centres @ R.T + (Tcw[:3, 3] + R @ origin)
    x, y, z = cam[:, 0], cam[:, 1], cam[:, 2]
    near = z - radii
    front = near > NEAR_M
    zs = np.where(front, z, 1.0)
    den = zs * np.where(front, near, 1.0)
    ru = radii * np.sqrt(x * x + zs * zs) / den
    rv = radii * np.sqrt(y * y + zs * zs) / den
    u, v = x / zs, y / zs
    return BlockBounds(
        K[0, 0] * (u - ru) + K[0, 2],
        K[0, 0] * (u + ru) + K[0, 2],
        K[1, 1] * (v - rv) + K[1, 2],
        K[1, 1] * (v + rv) + K[1, 2],
        front,
        (~front) & (z + radii > NEAR_M),
    )


def group_bounds(tree: BlockTree, origin: np.ndarray, K: np.ndarray, T: np.ndarray) -> BlockBounds | None:
    """:func:`sphere_bounds` of the tree's groups (what a full render tests)."""
    return sphere_bounds(tree.group_centres, tree.group_radii, origin, K, T)


def blocks_reaching(
    tree: BlockTree, origin: np.ndarray, K: np.ndarray, T: np.ndarray, boxes, margin_px: float
) -> np.ndarray:
    """Sorted indices of the blocks whose projection, grown by ``margin_px``, may reach a pixel box.

    The groups are tested first; only the blocks of the groups that may reach a box are tested
    themselves.  Spheres that reach the near plane always count as reaching.
    """
    groups = blocks_hitting(group_bounds(tree, origin, K, T), boxes, margin_px)
    leaves = (groups[:, None] * tree.group + np.arange(tree.group)[None, :]).reshape(-1)
    leaves = leaves[leaves < tree.n_blocks]
    if leaves.size == 0:
        return leaves
    bounds = sphere_bounds(tree.centres[leaves], tree.radii[leaves], origin, K, T)
    return leaves[blocks_hitting(bounds, boxes, margin_px)]


def block_positions(blocks: np.ndarray, size: int, n: int) -> np.ndarray:
    """(k,) int64 positions of the points in the given blocks of ``size`` points (n points in all)."""
    idx = (np.asarray(blocks, dtype=np.int64)[:, None] * size + np.arange(size)[None, :]).reshape(-1)
    return idx[idx < n]


HIT_CELL_PX = 4
"""Cell side, pixels, of the coverage grid :func:`blocks_hitting` tests blocks against."""


def blocks_hitting(bounds: BlockBounds | None, boxes, margin_px: float) -> np.ndarray:
    """Indices of the blocks whose projection, grown by ``margin_px``, may reach a pixel box.

    boxes : sequence of ``(x0, x1, y0, y1)`` inclusive pixel boxes.  Blocks that straddle the
    near plane are always included.

    The boxes (grown by the margin) are marked on a grid of :data:`HIT_CELL_PX` pixel cells and a
    block counts when its bounds cover a marked cell (a summed-area table answers that in four
    look-ups a block, whatever the number of boxes).  A block whose bounds meet a grown box covers
    the cell of a common point, so none is lost; a block that only comes within a cell of one may
    be kept too.
    """
    if bounds is None or not len(boxes):
        return np.zeros(0, np.int64)
    umin, umax, vmin, vmax, front, straddle = bounds
    c = float(HIT_CELL_PX)
    bx = np.asarray(boxes, dtype=np.float64)  # (j, 4): x0, x1, y0, y1
    lo_x, lo_y = float(bx[:, 0].min()) - margin_px, float(bx[:, 2].min()) - margin_px
    cx0 = np.floor((bx[:, 0] - margin_px - lo_x) / c).astype(np.int64)
    cx1 = np.floor((bx[:, 1] + margin_px - lo_x) / c).astype(np.int64)
    cy0 = np.floor((bx[:, 2] - margin_px - lo_y) / c).astype(np.int64)
    cy1 = np.floor((bx[:, 3] + margin_px - lo_y) / c).astype(np.int64)
    nx, ny = int(cx1.max()) + 1, int(cy1.max()) + 1
    marked = np.zeros((ny, nx), np.int32)
    for a0, a1, b0, b1 in zip(cx0.tolist(), cx1.tolist(), cy0.tolist(), cy1.tolist()):
        marked[b0 : b1 + 1, a0 : a1 + 1] = 1
    sat = np.zeros((ny + 1, nx + 1), np.int32)
    np.cumsum(np.cumsum(marked, axis=0), axis=1, out=sat[1:, 1:])
    with np.errstate(invalid="ignore"):  # bounds of blocks behind the camera are not meaningful
        near = front & (umax >= lo_x) & (umin < lo_x + nx * c) & (vmax >= lo_y) & (vmin < lo_y + ny * c)
    idx = np.flatnonzero(near)
    a = np.clip(np.floor((umin[idx] - lo_x) / c), 0, nx - 1).astype(np.int64)
    b = np.clip(np.floor((umax[idx] - lo_x) / c), 0, nx - 1).astype(np.int64) + 1
    r0 = np.clip(np.floor((vmin[idx] - lo_y) / c), 0, ny - 1).astype(np.int64)
    r1 = np.clip(np.floor((vmax[idx] - lo_y) / c), 0, ny - 1).astype(np.int64) + 1
    flat = sat.reshape(-1)
    w = nx + 1
    covered = flat[r1 * w + b] - flat[r0 * w + b] - flat[r1 * w + a] + flat[r0 * w + a]
    hit = np.zeros(front.shape, bool)
    hit[idx[covered > 0]] = True
    return np.flatnonzero(hit | straddle)
