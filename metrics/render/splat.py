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
points whose projected bounding boxes bound where they can land: a full render only
fills, filters and decodes the bounding box of the cloud's projection, and
:meth:`SplatRenderer.render_patches` only projects the blocks that can reach its windows.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from metrics.render.base import NEAR_M, PreparedCloud, Render, Renderer, has_label, render_windows
from metrics.render.blocks import BlockBounds, block_bounds, blocks_hitting, box_corners, morton_order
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


SPLAT_BLOCK = 256
"""Points per culling block of the splat renderer (consecutive points in Morton order)."""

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


@dataclass(frozen=True, eq=False)
class DeviceCloud:
    """Device copy of a cloud for the splat renderer (points in Morton order).

    origin : (3,) float64, subtracted from the points before the float32 cast.
    xyz : torch (3, n) float32, points - origin, in Morton order.
    keys : torch (n,) int64 work buffer; its low 32 bits hold the original point index.
    packed : torch (n + 1,) int32 RGBA bytes; slot 0 = empty (black), slot i + 1 = point i.
    corners : (m, 8, 3) float64 corners of the bounding box of each block of :data:`SPLAT_BLOCK`
        points (relative to ``origin``).
    labels : torch (n,) int64 labels in Morton order, or None.
    """

    origin: np.ndarray
    xyz: Any
    keys: Any
    packed: Any
    corners: np.ndarray
    labels: Any


class SplatRenderer(Renderer):
    """Torch z-buffer point splatter (see the module docstring for the algorithm).

    Parameters
    ----------
    point_size : int >= 1, pixels.
    device : torch device string, "cpu" (default) or "cuda[:i]".

    Rendering is not thread-safe (work buffers are reused); use one renderer per thread.
    """

    name = "splat"

    def __init__(self, point_size: int = 1, device: str = "cpu"):
        super().__init__(point_size)
        self.device = torch_device(device)

    def __repr__(self) -> str:
        return f"SplatRenderer(point_size={self.point_size}, device={str(self.device)!r})"

    def threads(self, n: int | None) -> contextlib.AbstractContextManager:
        """torch's intra-op threads limited to ``n`` inside the block (:func:`torch_threads`)."""
        return torch_threads(n)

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
        rel = (pts[order] - origin).astype(np.float32)
        keys = np.zeros((n, 2), np.int32)  # little-endian int64: [low, high]
        keys[:, 0] = order
        rgba = np.zeros((n + 1, 4), np.uint8)
        rgba[1:, :3] = cloud.colors
        m = -(-n // SPLAT_BLOCK)
        pad = np.concatenate([rel, np.repeat(rel[-1:], m * SPLAT_BLOCK - n, axis=0)]) if n else rel
        blocks = pad.reshape(m, SPLAT_BLOCK, 3) if n else np.zeros((0, SPLAT_BLOCK, 3), np.float32)
        labels = None if cloud.labels is None else torch.from_numpy(cloud.labels[order]).to(self.device)
        return DeviceCloud(
            origin=origin,
            xyz=torch.from_numpy(np.ascontiguousarray(rel.T)).to(self.device),
            keys=torch.from_numpy(keys.reshape(-1)).view(torch.int64).to(self.device),
            packed=torch.from_numpy(rgba.view(np.int32).reshape(-1)).to(self.device),
            corners=box_corners(blocks.min(axis=1).astype(np.float64), blocks.max(axis=1).astype(np.float64)),
            labels=labels,
        )

    # -- kernels

    def _project(self, data: DeviceCloud, K: np.ndarray, T: np.ndarray, w: int, h: int, sel=None, rect=None):
        """Buffer slot and key of each point (all, or the Morton positions ``sel``).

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
        uvz = torch.addmm(bt, At, xyz)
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
        keys = data.keys if sel is None else torch.index_select(data.keys, 0, sel)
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

    def _decode(self, data: DeviceCloud, keys) -> Render:
        """Keys (rows, cols) int64 -> Render (numpy); only covered pixels are gathered."""
        rows, cols = keys.shape
        halves = keys.contiguous().view(torch.int32).view(rows * cols, 2)
        hit = torch.nonzero(halves[:, 0] != -1).squeeze(1)  # the empty key's low half is -1
        win = torch.index_select(halves, 0, hit)
        rgba = torch.index_select(data.packed, 0, win[:, 0] + 1).view(torch.uint8).view(-1, 4)
        rgb = np.zeros((rows * cols, 3), np.uint8)
        depth = np.zeros(rows * cols, np.float32)
        at = hit.cpu().numpy()
        rgb[at] = rgba[:, :3].cpu().numpy()
        depth[at] = win[:, 1].contiguous().view(torch.float32).cpu().numpy()
        return Render(rgb.reshape(rows, cols, 3), depth.reshape(rows, cols))

    # -- views

    def _render(self, cloud: PreparedCloud, K: np.ndarray, T: np.ndarray, w: int, h: int) -> Render:
        """Full image: splat only over the bounding box of the cloud's projection."""
        data = self.device_cloud(cloud)
        rgb = np.zeros((h, w, 3), np.uint8)
        depth = np.zeros((h, w), np.float32)
        reach = _projection_box(self._block_bounds(data, K, T), self.point_size, w, h)
        if reach is None:
            return Render(rgb, depth)
        box, keep = reach
        sel = None if keep.mean() > 0.9 else self._block_points(data, np.flatnonzero(keep))
        (win,) = self._render_boxes(data, K, T, w, h, [box], sel, None)
        x0, x1, y0, y1 = box
        rgb[y0 : y1 + 1, x0 : x1 + 1] = win.rgb
        depth[y0 : y1 + 1, x0 : x1 + 1] = win.depth
        return Render(rgb, depth)

    def _render_boxes(
        self, data: DeviceCloud, K, T, w: int, h: int, boxes, sel, exclude_label
    ) -> list[Render]:
        """Render pixel boxes (x0, x1, y0, y1 inclusive, inside the image) from the points ``sel``.

        ``sel`` holds Morton positions (None = all points); ``exclude_label`` leaves a label out.

        One key buffer spans the anchors that can reach any box (the last covered pixel of a
        point is its anchor, so a box's anchors span the box grown by k - 1 right and down).
        """
        k = self.point_size
        gx0, gy0 = min(b[0] for b in boxes), min(b[2] for b in boxes)
        gw = max(b[1] for b in boxes) + k - gx0
        gh = max(b[3] for b in boxes) + k - gy0
        buf = torch.full((gh * gw + 1,), _EMPTY_KEY, dtype=torch.int64, device=self.device)
        if sel is None or sel.numel():
            slot, keys = self._project(data, K, T, w, h, sel, rect=(gx0, gy0, gw, gh))
            if exclude_label is not None:
                labels = data.labels if sel is None else torch.index_select(data.labels, 0, sel)
                slot.masked_fill_(has_label(labels, exclude_label), 0)
            buf.scatter_reduce_(0, slot, keys, "amin")
        grid = buf[1:].view(gh, gw)
        out = []
        for x0, x1, y0, y1 in boxes:
            sub = grid[y0 - gy0 : y1 - gy0 + k, x0 - gx0 : x1 - gx0 + k]
            out.append(self._decode(data, self._min_filter(sub, y1 - y0 + 1, x1 - x0 + 1)))
        return out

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

        Blocks of Morton-ordered points whose projected bounding box misses every window
        (grown by k pixels) are skipped; the rest are splatted into one key buffer over the
        windows' bounding box, and the minimum filter and decoding run on each window alone.
        """
        data = self.device_cloud(cloud)

        def render_boxes(live):
            return self._render_boxes(data, K, T, w, h, live, self._cull(data, K, T, live), exclude_label)

        return render_windows(centres, half_sizes, w, h, render_boxes)

    # -- culling

    def _block_bounds(self, data: DeviceCloud, K: np.ndarray, T: np.ndarray) -> BlockBounds | None:
        """Projected pixel bounds of every block of points (:func:`metrics.render.blocks.block_bounds`)."""
        return block_bounds(data.corners, data.origin, K, T)

    def _block_points(self, data: DeviceCloud, blocks: np.ndarray):
        """Morton positions (torch int64) of the points in the given blocks."""
        n = data.xyz.shape[1]
        idx = (blocks[:, None] * SPLAT_BLOCK + np.arange(SPLAT_BLOCK)[None, :]).reshape(-1)
        return torch.from_numpy(idx[idx < n]).to(self.device)

    def _cull(self, data: DeviceCloud, K: np.ndarray, T: np.ndarray, boxes) -> Any:
        """Morton positions of the points in blocks whose projection may reach a box (grown by k/2 + 1 px)."""
        hit = blocks_hitting(self._block_bounds(data, K, T), boxes, _margin_px(self.point_size))
        return self._block_points(data, hit)
