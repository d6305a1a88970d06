"""The ``splat`` back end: a torch z-buffer point splatter, on the CPU or CUDA.

It keeps the contract of :mod:`metrics.render.base` up to float32 rounding (the tests compare
it with a naive float64 loop and with OSMesa):

* Project in float32 with the intrinsics folded into one 3x3 matrix, relative to the
  cloud's mean (so that the float32 cast keeps its precision far from the world origin).
* Pack ``key = depth_bits << 32 | point_index`` into one int64: positive float32 bit
  patterns order like the floats, so the smallest key is the nearest point and, among
  equal depths, the lower index.
* ``scatter_reduce('amin')`` the keys into a buffer of anchors (a point's anchor is its
  last covered pixel ``floor(u + k/2)``); a separable k x k minimum filter over the keys
  then gives the k x k squares with the depth test.
* Decode colour and depth from the winning key.

The cloud is kept in Morton order (coherent scatters) in blocks of :data:`SPLAT_BLOCK`
points, gathered in groups of :data:`SPLAT_GROUP` blocks, whose bounding spheres bound where
they can land (:func:`metrics.render.blocks.block_tree`, built once per cloud): a full render
only fills, filters and decodes the bounding box of the cloud's projection, and
:meth:`SplatRenderer.render_patches` only projects the blocks that can reach its windows.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from metrics.render.base import NEAR_M, PreparedCloud, Render, Renderer, has_label, render_windows
from metrics.render.blocks import (
    BlockBounds,
    BlockTree,
    block_positions,
    block_tree,
    blocks_reaching,
    group_bounds,
    morton_order,
)
from reconstruct.camera import invert
from reconstruct.check import InputError


@contextlib.contextmanager
def torch_threads(n: int | None):
    """Run a block with ``torch.set_num_threads(n)`` and restore the previous count (None = unchanged).

    On a small, busy CPU the splat renderer's many short tensor ops run faster on one
    thread than on several (every parallel op waits for its slowest thread).
    """
    if n is None:
        yield
        return
    if isinstance(n, bool) or int(n) != n or n < 1:
        raise InputError(f"thread count must be an integer >= 1 or None; got {n!r}")
    before = torch.get_num_threads()
    if before == n:
        yield
        return
    torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(before)


def torch_device(device: str) -> torch.device:
    """The torch device named ``device`` ("cpu", "cuda", "cuda:1", ...), refused in one line
    (:class:`InputError`) when torch cannot parse it or when CUDA is asked for without a GPU."""
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise InputError(
            f"device must be a torch device such as 'cpu' or 'cuda'; got {device!r} ({exc})"
        ) from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise InputError(
            f"device {device!r} requested but torch.cuda.is_available() is False (CPU torch build or no GPU)"
        )
    return dev


SPLAT_BLOCK = 32
"""Points per culling block of the splat renderer (consecutive points in Morton order).  Small
blocks bound their points tightly (a seed's patch window is about a seed across, so a block of a
few hundred points, about a whole seed, reached windows its points did not); the groups keep the
per-view test cheap."""

SPLAT_GROUP = 32
"""Blocks per group of the splat renderer's culling tree (tested first in every view)."""

_EMPTY_KEY = (1 << 63) - 1
"""Key of an empty pixel, the largest int64.

Its high half holds NaN bits (depth 0 after decoding), its low half -1 (colour slot 0).
"""


def _margin_px(point_size: int) -> float:
    """Pixels by which a block's projected bounds are grown before testing them against a box."""
    return point_size / 2.0 + 1.0


def _centre_test_implied(rect: tuple[int, int, int, int], k: int, w: int, h: int) -> bool:
    """Whether every anchor in the sub-grid ``rect`` has its centre pixel inside the w x h image.

    An anchor ``q = floor(u + k/2)`` in ``rect = (x0, y0, cols, rows)`` means ``u`` in
    ``[x0 - k/2, x0 + cols - k/2)``; when that range lies in ``[-1/2, w - 1/2)`` (and the rows'
    likewise) the anchor test implies the centre-pixel test, which can then be skipped.
    """
    x0, y0, gw, gh = rect
    return (
        2 * x0 >= k - 1
        and 2 * y0 >= k - 1
        and 2 * (x0 + gw) <= 2 * w + k - 1
        and 2 * (y0 + gh) <= 2 * h + k - 1
    )


def _projection_box(
    bounds: BlockBounds | None, k: int, w: int, h: int
) -> tuple[tuple[int, int, int, int], np.ndarray] | None:
    """The pixel box ``(x0, x1, y0, y1)`` (inclusive) that the cloud can reach, and the blocks to splat.

    Returns ``(box, blocks)`` with ``blocks`` an (m,) bool mask over the blocks of ``bounds``, or None
    when no block can land in the image.
    """
    if bounds is None:
        return None
    umin, umax, vmin, vmax, front, straddle = bounds
    g = _margin_px(k)
    inside = front & (umax >= -g) & (umin <= w - 1 + g) & (vmax >= -g) & (vmin <= h - 1 + g)
    if straddle.any():
        box = (0, w - 1, 0, h - 1)
    elif inside.any():
        box = (
            max(0, int(np.floor(umin[inside].min() - g))),
            min(w - 1, int(np.ceil(umax[inside].max() + g))),
            max(0, int(np.floor(vmin[inside].min() - g))),
            min(h - 1, int(np.ceil(vmax[inside].max() + g))),
        )
    else:
        return None
    return box, inside | straddle


def _buffer_rect(boxes, k: int) -> tuple[int, int, int, int]:
    """``(x0, y0, cols, rows)`` of the anchor grid that can reach any of the pixel boxes
    ``(x0, x1, y0, y1)`` (inclusive): a point's anchor is its last covered pixel, so a box's anchors
    span the box grown by k - 1 right and down."""
    gx0, gy0 = min(b[0] for b in boxes), min(b[2] for b in boxes)
    return gx0, gy0, max(b[1] for b in boxes) + k - gx0, max(b[3] for b in boxes) + k - gy0


@dataclass(frozen=True, eq=False)
class DeviceCloud:
    """Device copy of a cloud for the splat renderer (points in Morton order).

    The points are stored block by block, so that culling gathers whole blocks (one index per
    :data:`SPLAT_BLOCK` points): m = ceil(n / SPLAT_BLOCK) blocks, the last one padded with NaN
    points, which no view draws.

    origin : (3,) float64, subtracted from the points before the float32 cast.
    xyz : torch (3, m, SPLAT_BLOCK) float32, points - origin, in Morton order (NaN padding).
    keys : torch (m, SPLAT_BLOCK) int64, the original point index in the low 32 bits (each render copies
        the keys it needs and writes the depths into the copy's high halves, so this stays read-only).
    packed : torch (n + 1,) int32 RGBA bytes; slot 0 = empty (black), slot i + 1 = point i.
    tree : bounding spheres of the blocks and of their groups (relative to ``origin``;
        :func:`metrics.render.blocks.block_tree`).
    labels : torch (m, SPLAT_BLOCK) int64 labels (or (m, SPLAT_BLOCK, w) bit words) in Morton order,
        or None.
    """

    origin: np.ndarray
    xyz: Any
    keys: Any
    packed: Any
    tree: BlockTree
    labels: Any


class SplatRenderer(Renderer):
    """Torch z-buffer point splatter (see the module docstring for the algorithm).

    Parameters
    ----------
    point_size : int >= 1, pixels.
    device : torch device string, "cpu" (default) or "cuda[:i]".

    One instance is not thread-safe (it keeps the last windows' projection); separate instances may
    render one cloud in separate threads (:attr:`concurrent_views`): its device data is read-only.
    """

    name = "splat"
    concurrent_views = True  # the device cloud is read-only: every render works on copies

    def __init__(self, point_size: int = 1, device: str = "cpu"):
        super().__init__(point_size)
        self.device = torch_device(device)
        self._last = None  # the last windows' projection (see _projected)

    def __repr__(self) -> str:
        return f"SplatRenderer(point_size={self.point_size}, device={str(self.device)!r})"

    def threads(self, n: int | None) -> contextlib.AbstractContextManager:
        """torch's intra-op threads limited to ``n`` inside the block (:func:`torch_threads`)."""
        return torch_threads(n)

    def warm(self, cloud: PreparedCloud) -> None:
        """Build the device cloud now (:meth:`device_cloud`)."""
        self.device_cloud(cloud)

    # -- data

    def device_cloud(self, cloud: PreparedCloud) -> DeviceCloud:
        """The per-cloud device data of this renderer's device, built once and cached on the PreparedCloud.

        Every render of the cloud on this device reuses it; a caller that times renders builds it first
        (Morton order, packed keys and colours, block bounds: :class:`DeviceCloud`), so that the first
        render costs what the others do.
        """
        key = ("splat", str(self.device))
        data = cloud.cache.get(key)
        if data is None:
            data = self._build_data(cloud)
            cloud.cache[key] = data
        return data

    def _build_data(self, cloud: PreparedCloud) -> DeviceCloud:
        """Morton-order the cloud, pack its keys and colours, and bound its blocks (:class:`DeviceCloud`)."""
        pts = cloud.points
        n = pts.shape[0]
        if n >= (1 << 31) - 1:
            raise InputError(f"the splat renderer packs point indices in 31 bits; got {n} points")
        order = morton_order(pts)
        origin = pts.mean(axis=0) if n else np.zeros(3)
        rel = np.take((pts - origin).astype(np.float32), order, axis=0)  # = (pts[order] - origin), faster
        m = -(-n // SPLAT_BLOCK)
        xyz = np.full((3, m * SPLAT_BLOCK), np.nan, np.float32)
        xyz[:, :n] = rel.T
        keys = np.zeros((m * SPLAT_BLOCK, 2), np.int32)  # little-endian int64: [low, high]
        keys[:n, 0] = order
        rgba = np.zeros((n + 1, 4), np.uint8)
        rgba[1:, :3] = cloud.colors
        labels = None
        if cloud.labels is not None:
            lab = np.zeros((m * SPLAT_BLOCK, *cloud.labels.shape[1:]), np.int64)
            lab[:n] = cloud.labels[order]
            labels = torch.from_numpy(lab.reshape(m, SPLAT_BLOCK, *lab.shape[1:])).to(self.device)
        return DeviceCloud(
            origin=origin,
            xyz=torch.from_numpy(xyz.reshape(3, m, SPLAT_BLOCK)).to(self.device),
            keys=torch.from_numpy(keys.reshape(-1)).view(torch.int64).view(m, SPLAT_BLOCK).to(self.device),
            packed=torch.from_numpy(rgba.view(np.int32).reshape(-1)).to(self.device),
            tree=block_tree(rel, SPLAT_BLOCK, SPLAT_GROUP),
            labels=labels,
        )

    # -- kernels

    def _project(self, data: DeviceCloud, K: np.ndarray, T: np.ndarray, w: int, h: int, sel=None, rect=None):
        """Buffer slot and key of each point (all, or those of the blocks ``sel``, torch int64).

        Anchors index the (h + k - 1) x (w + k - 1) grid of last-covered pixels; ``rect`` =
        (x0, y0, cols, rows) restricts it to a sub-grid (default: all of it).  Slot 0 collects
        rejected points; slot ``1 + (row - y0) * cols + (col - x0)`` is an anchor.
        """
        k = self.point_size
        wp, hp = w + k - 1, h + k - 1
        x0, y0, gw, gh = rect if rect is not None else (0, 0, wp, hp)
        Tcw = invert(T)
        R = Tcw[:3, :3]
        A = K @ R  # (u z, v z, z) = A (X - origin) + b
        b = K @ (Tcw[:3, 3] + R @ data.origin)
        At = torch.from_numpy(A.astype(np.float32)).to(self.device)
        bt = torch.from_numpy(b.astype(np.float32).reshape(3, 1)).to(self.device)
        xyz = data.xyz if sel is None else torch.index_select(data.xyz, 1, sel)
        uvz = torch.addmm(bt, At, xyz.reshape(3, -1))
        z = uvz[2]
        u = uvz[0].div_(z)
        v = uvz[1].div_(z)
        valid = z > NEAR_M
        # The centre pixel floor(u + 1/2) must lie in the image (unless the anchor test implies it).
        if rect is None or not _centre_test_implied(rect, k, w, h):
            valid &= u >= -0.5
            valid &= u < w - 0.5
            valid &= v >= -0.5
            valid &= v < h - 0.5
        half = k / 2.0
        wide = gh * gw >= (1 << 24)  # beyond float32's exact integers
        qu = torch.floor(u.double() + half if wide else u.add_(half))
        qv = torch.floor(v.double() + half if wide else v.add_(half))
        if rect is not None:
            valid &= qu >= x0
            valid &= qu < x0 + gw
            valid &= qv >= y0
            valid &= qv < y0 + gh
        slot = qv.sub_(y0).mul_(gw).add_(qu.sub_(x0 - 1))  # 1 + (qv - y0) gw + (qu - x0)
        slot = slot.masked_fill_(~valid, 0.0).long()
        keys = (
            data.keys.reshape(-1).clone() if sel is None else torch.index_select(data.keys, 0, sel).view(-1)
        )
        keys.view(torch.int32)[1::2].copy_(z.view(torch.int32))
        return slot, keys

    def _min_filter(self, grid, rows: int, cols: int):
        """k x k minimum filter of a (rows + k - 1, cols + k - 1) key grid -> (rows, cols)."""
        k = self.point_size
        if k == 1:
            return grid
        r = grid[:, 0:cols]
        for d in range(1, k):
            r = torch.minimum(r, grid[:, d : d + cols])
        c = r[0:rows]
        for d in range(1, k):
            c = torch.minimum(c, r[d : d + rows])
        return c

    def _decode(self, data: DeviceCloud, grids: list) -> list[Render]:
        """Key grids (rows, cols) int64 -> Renders (numpy), all decoded in one pass over their keys;
        only covered pixels are gathered."""
        sizes = [g.shape for g in grids]
        keys = torch.cat([g.reshape(-1) for g in grids]) if len(grids) > 1 else grids[0].reshape(-1)
        halves = keys.contiguous().view(torch.int32).view(-1, 2)
        hit = torch.nonzero(halves[:, 0] != -1).squeeze(1)  # the empty key's low half is -1
        win = torch.index_select(halves, 0, hit)
        rgba = torch.index_select(data.packed, 0, win[:, 0] + 1).view(torch.uint8).view(-1, 4)
        total = halves.shape[0]
        rgb = np.zeros((total, 3), np.uint8)
        depth = np.zeros(total, np.float32)
        at = hit.cpu().numpy()
        rgb[at] = rgba[:, :3].cpu().numpy()
        depth[at] = win[:, 1].contiguous().view(torch.float32).cpu().numpy()
        out, start = [], 0
        for rows, cols in sizes:
            end = start + rows * cols
            out.append(Render(rgb[start:end].reshape(rows, cols, 3), depth[start:end].reshape(rows, cols)))
            start = end
        return out

    # -- views

    def _render(self, cloud: PreparedCloud, K: np.ndarray, T: np.ndarray, w: int, h: int) -> Render:
        """Full image: splat only over the bounding box of the cloud's projection."""
        data = self.device_cloud(cloud)
        rgb = np.zeros((h, w, 3), np.uint8)
        depth = np.zeros((h, w), np.float32)
        reach = _projection_box(group_bounds(data.tree, data.origin, K, T), self.point_size, w, h)
        if reach is None:
            return Render(rgb, depth)
        box, keep = reach
        blocks = block_positions(np.flatnonzero(keep), SPLAT_GROUP, data.tree.n_blocks)
        sel = None if keep.mean() > 0.9 else torch.from_numpy(blocks).to(self.device)
        (win,) = self._render_boxes(data, K, T, w, h, [box], sel, None)
        x0, x1, y0, y1 = box
        rgb[y0 : y1 + 1, x0 : x1 + 1] = win.rgb
        depth[y0 : y1 + 1, x0 : x1 + 1] = win.depth
        return Render(rgb, depth)

    def _render_boxes(
        self, data: DeviceCloud, K, T, w: int, h: int, boxes, sel, exclude_label
    ) -> list[Render]:
        """Render pixel boxes (x0, x1, y0, y1 inclusive, inside the image) from the points ``sel``.

        ``sel`` holds block indices (torch int64; None = all blocks); ``exclude_label`` leaves a label out.

        One key buffer spans the anchors that can reach any box (:func:`_buffer_rect`).
        """
        rect = _buffer_rect(boxes, self.point_size)
        projected = (
            None if sel is not None and not sel.numel() else self._project(data, K, T, w, h, sel, rect)
        )
        return self._splat(data, boxes, rect, sel, projected, exclude_label)

    def _splat(self, data: DeviceCloud, boxes, rect, sel, projected, exclude_label) -> list[Render]:
        """Scatter projected points (``(slot, keys)`` of the blocks ``sel``, or None for no point) into
        the key buffer ``rect``, leaving out the label ``exclude_label``, and decode the boxes."""
        k = self.point_size
        gx0, gy0, gw, gh = rect
        buf = torch.full((gh * gw + 1,), _EMPTY_KEY, dtype=torch.int64, device=self.device)
        if projected is not None:
            slot, keys = projected
            if exclude_label is not None:
                labels = data.labels if sel is None else torch.index_select(data.labels, 0, sel)
                labels = labels.reshape(slot.shape[0], -1) if labels.dim() == 3 else labels.reshape(-1)
                slot = slot.masked_fill(has_label(labels, exclude_label), 0)
            buf.scatter_reduce_(0, slot, keys, "amin")
        grid = buf[1:].view(gh, gw)
        subs = [
            self._min_filter(grid[y0 - gy0 : y1 - gy0 + k, x0 - gx0 : x1 - gx0 + k], y1 - y0 + 1, x1 - x0 + 1)
            for x0, x1, y0, y1 in boxes
        ]
        return self._decode(data, subs)

    def _render_patches(
        self,
        cloud: PreparedCloud,
        K: np.ndarray,
        T: np.ndarray,
        w: int,
        h: int,
        centres: np.ndarray,
        half_sizes: np.ndarray,
        exclude_label: int | None,
    ) -> list[Render]:
        """The windows of :meth:`Renderer.render_patches`, computing only the windows.

        Blocks of Morton-ordered points whose projected bounding sphere misses every window
        (grown by k/2 + 1 pixels) are skipped; the rest are splatted into one key buffer over the
        windows' bounding box; the minimum filter runs on each window alone, and one decoding pass
        on all of them.
        """
        data = self.device_cloud(cloud)

        def render_boxes(live):
            rect = _buffer_rect(live, self.point_size)
            sel, projected = self._projected(data, K, T, w, h, live, rect)
            return self._splat(data, live, rect, sel, projected, exclude_label)

        return render_windows(centres, half_sizes, w, h, render_boxes)

    def _projected(self, data: DeviceCloud, K, T, w: int, h: int, boxes, rect):
        """``(sel, (slot, keys) or None)``: the culled blocks of ``boxes`` and their points' projection.

        The last windows' projection is kept: a leave-one-view-out render of the same windows right
        after the plain one (what scoring does) only scatters it again without the left-out label.
        """
        key = (K.tobytes(), T.tobytes(), tuple(boxes), w, h)
        last = self._last
        if last is not None and last[0] is data and last[1] == key:
            return last[2]
        sel = self._cull(data, K, T, boxes)
        out = (sel, self._project(data, K, T, w, h, sel, rect) if sel.numel() else None)
        self._last = (data, key, out)
        return out

    # -- culling

    def _cull(self, data: DeviceCloud, K: np.ndarray, T: np.ndarray, boxes) -> Any:
        """Indices (torch int64) of the blocks whose projection may reach a box (grown by k/2 + 1 px)."""
        hit = blocks_reaching(data.tree, data.origin, K, T, boxes, _margin_px(self.point_size))
        return torch.from_numpy(hit).to(self.device)
