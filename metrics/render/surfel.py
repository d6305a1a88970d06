"""The ``surfel`` back end: surface splatting in torch, every pixel decided at its centre.

Every point is drawn as an oriented disc, a surfel (Pfister et al. 2000, "Surfels"):

* its normal is the direction of least spread of its :attr:`SurfelConfig.normal_k` nearest
  neighbours (local PCA), turned towards the point's viewpoint (the centre of the camera that
  observed it, :attr:`PreparedCloud.viewpoints`); a neighbourhood without a plane (duplicate or
  collinear points) gets no normal, and its disc faces the camera it is rendered into;
* its radius is :attr:`SurfelConfig.radius_factor` times the distance to its
  :attr:`SurfelConfig.radius_k`-th nearest neighbour, so that dense and sparse clouds both draw
  closed surfaces.

A view is drawn in the two passes of surface splatting (Zwicker et al. 2001, "Surface
Splatting"; Botsch et al. 2005, "High-quality surface splatting on today's GPUs"), with the
ray through each pixel's centre intersected with the discs exactly (no screen-space
approximation of the footprint):

1. *visibility*: for each disc, every pixel centre in the projected bounds of the disc is
   tested: the ray through it meets the disc's plane at depth ``t``, and counts as a hit when
   that point lies within the disc's radius.  The nearest hit per pixel is the visible depth;
2. *accumulation*: the hits no further than :attr:`SurfelConfig.depth_tolerance` times their
   own disc's radius behind the visible depth are blended, each with the weight
   ``exp(-d^2 / (2 (sigma r)^2))`` of its distance ``d`` from its disc's centre
   (``sigma`` = :attr:`SurfelConfig.falloff`).

Normals are always estimated from the points: normals stored with a cloud (a PLY's ``nx ny nz``)
are not read, so a file's NaN normals cannot reach a render.

The depth image holds the visible depth (camera z, metres, float32; 0 = no hit), the RGB image
the blended colour rounded to uint8 (black where empty).  With viewpoints, discs seen from
behind are not drawn (:attr:`SurfelConfig.cull_back_faces`); without them every disc is
two-sided.

Per-cloud work (neighbours, normals, radii, a Morton sort into blocks, and the blocks' bounding
spheres grown by their largest radius) is done once per cloud and configuration and cached on the
:class:`PreparedCloud`; leave-one-view-out renders keep the whole cloud's discs and only
leave the view's own points out.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from scipy.spatial import cKDTree

from metrics.render.base import NEAR_M, PreparedCloud, Render, Renderer, has_label, render_windows
from metrics.render.blocks import BlockTree, block_positions, block_tree, blocks_reaching, morton_order
from metrics.render.splat import torch_device, torch_threads
from reconstruct.camera import invert
from reconstruct.check import InputError

SURFEL_BLOCK = 32
"""Surfels per culling block (consecutive surfels in Morton order)."""

SURFEL_GROUP = 32
"""Blocks per group of the surfel renderer's culling tree (tested first in every view)."""

_CHUNK = 1 << 22
"""Disc-pixel candidates tested per batch (bounds the work memory to about 0.3 GB)."""


@dataclass(frozen=True)
class SurfelConfig:
    """How points become discs and how discs are blended (see the module docstring).

    normal_k : neighbours (the point excluded) whose covariance gives the normal; >= 2.
    radius_k : the radius is ``radius_factor`` times the distance to this nearest neighbour; >= 1.
        The 4th neighbour closes a regular grid (radius = one spacing) while keeping the overhang
        of discs beyond a silhouette, which draws an occluding seed over its neighbour, near
        one spacing; larger radii close sparser samplings but move the score's optimum off the
        true poses (``docs/notes/rendering.md``).
    radius_factor : > 0.
    depth_tolerance : hits up to this many of their own disc's radii behind the visible depth
        are blended with it; >= 0.
    falloff : Gaussian weight's sigma, in units of the disc's radius; > 0.
    cull_back_faces : with viewpoints, leave out discs whose normal faces away from the camera.  Off by
        default: the nearest surface hides back faces anyway, and a normal estimated across two
        touching seeds, turned towards its camera, would otherwise open a hole.
    """

    normal_k: int = 10
    radius_k: int = 4
    radius_factor: float = 1.0
    depth_tolerance: float = 1.0
    falloff: float = 0.5
    cull_back_faces: bool = False

    def __post_init__(self):
        for name, low in (("normal_k", 2), ("radius_k", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise InputError(f"SurfelConfig.{name} must be an integer >= {low}; got {v!r}")
        for name, strict in (("radius_factor", True), ("depth_tolerance", False), ("falloff", True)):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0 or (strict and v == 0):
                raise InputError(
                    f"SurfelConfig.{name} must be a finite number {'>' if strict else '>='} 0; got {v!r}"
                )


@dataclass(frozen=True, eq=False)
class Surfels:
    """The discs of a cloud (numpy, in the cloud's point order).

    normals : (n, 3) float64 unit normals (world frame); meaningless where ``facing``.
    radii : (n,) float64 disc radii, metres, > 0.
    facing : (n,) bool, no normal could be estimated: the disc faces the camera in every view.
    oriented : the normals were turned towards the points' viewpoints (else discs are two-sided).
    """

    normals: np.ndarray
    radii: np.ndarray
    facing: np.ndarray
    oriented: bool


_DEGENERATE = 1e-6
"""A neighbourhood is planar only when its middle covariance eigenvalue exceeds this share of the largest."""


def _neighbourhood_normals(points: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (n, 3) from the covariance of each point's neighbours ``idx`` (n, k), and a
    (n,) mask of neighbourhoods without a plane (duplicates or a line), whose normal is not used."""
    n = points.shape[0]
    normals = np.zeros((n, 3))
    degenerate = np.zeros(n, bool)
    for a in range(0, n, 1 << 16):
        nb = points[idx[a : a + (1 << 16)]]
        nb = nb - nb.mean(axis=1, keepdims=True)
        cov = np.einsum("nki,nkj->nij", nb, nb) / nb.shape[1]
        evals, evecs = np.linalg.eigh(cov)
        normals[a : a + nb.shape[0]] = evecs[:, :, 0]
        degenerate[a : a + nb.shape[0]] = ~(evals[:, 1] > _DEGENERATE * evals[:, 2])
    return normals, degenerate


def surfels(cloud: PreparedCloud, config: SurfelConfig = SurfelConfig()) -> Surfels:
    """Normals and radii of a cloud's discs (see :class:`SurfelConfig`).

    A point whose k-th neighbour coincides with it (duplicates) takes the median radius of the
    others; a cloud whose points all coincide, or of one point, has no spacing to size its
    discs from and raises :class:`InputError`.  Neighbour ties are broken by the k-d tree, so
    exact duplicates may change which neighbours are used but not the disc they form.
    """
    pts = cloud.points
    n = pts.shape[0]
    if n == 0:
        return Surfels(np.zeros((0, 3)), np.zeros(0), np.zeros(0, bool), cloud.viewpoints is not None)
    if n < 2:
        raise InputError(f"the surfel renderer sizes discs from the spacing of points; got {n} point")
    k = min(max(config.normal_k, config.radius_k) + 1, n)
    dist, idx = cKDTree(pts).query(pts, k=k, workers=-1)  # the same answer on any number of workers
    radii = config.radius_factor * dist[:, min(config.radius_k, k - 1)]
    positive = radii > 0
    if not positive.any():
        raise InputError(
            f"the surfel renderer sizes discs from the spacing of points; all {n} points coincide"
        )
    radii = np.where(positive, radii, np.median(radii[positive]))
    normals, facing = _neighbourhood_normals(pts, idx[:, : min(config.normal_k + 1, k)])
    if cloud.viewpoints is not None:
        away = np.einsum("ij,ij->i", normals, cloud.viewpoints - pts) < 0
        normals[away] *= -1.0
    return Surfels(normals, radii, facing, cloud.viewpoints is not None)


def _pixel_ranges(K: np.ndarray, p, half, live, rect, boxes):
    """Inclusive pixel ranges ``(c0, c1, r0, r1)`` (int64, clipped to ``rect``) of the projections of
    boxes centred at camera-frame ``p`` (m, 3) with half-extents ``half`` (m, 3), and a mask of those
    that reach one of ``boxes`` (and are ``live``, when given).

    A box in front of the camera projects within the range of ``x / z`` over its corners, which is
    attained at ``z -/+ half_z``.  Ranges of boxes that reach exactly one of several windows are clipped
    to that window: nothing outside the windows is read.
    """
    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    hx, hy, hz = half[:, 0], half[:, 1], half[:, 2]
    zlo, zhi = z - hz, z + hz
    if live is not None:  # boxes at or behind the near plane get an empty range
        zlo = torch.where(live, zlo, torch.ones_like(zlo))
    umin = fx * torch.minimum((x - hx) / zlo, (x - hx) / zhi) + cx
    umax = fx * torch.maximum((x + hx) / zlo, (x + hx) / zhi) + cx
    vmin = fy * torch.minimum((y - hy) / zlo, (y - hy) / zhi) + cy
    vmax = fy * torch.maximum((y + hy) / zlo, (y + hy) / zhi) + cy
    gx0, gy0, gw, gh = rect
    c0 = torch.ceil(umin).clamp_min(gx0).long()
    c1 = torch.floor(umax).clamp_max(gx0 + gw - 1).long()
    r0 = torch.ceil(vmin).clamp_min(gy0).long()
    r1 = torch.floor(vmax).clamp_max(gy0 + gh - 1).long()
    reach = (c0 <= c1) & (r0 <= r1)
    if live is not None:
        reach &= live
    if len(boxes) > 1:  # only discs that reach a window, and not the gaps between windows
        bx = torch.tensor(boxes, dtype=torch.int64, device=p.device)
        inside = (
            (c1[:, None] >= bx[:, 0])
            & (c0[:, None] <= bx[:, 1])
            & (r1[:, None] >= bx[:, 2])
            & (r0[:, None] <= bx[:, 3])
        )
        reach &= inside.any(dim=1)
        one = inside.sum(dim=1) == 1
        b = bx[inside.to(torch.uint8).argmax(dim=1)]
        c0 = torch.where(one, torch.maximum(c0, b[:, 0]), c0)
        c1 = torch.where(one, torch.minimum(c1, b[:, 1]), c1)
        r0 = torch.where(one, torch.maximum(r0, b[:, 2]), r0)
        r1 = torch.where(one, torch.minimum(r1, b[:, 3]), r1)
    return c0, c1, r0, r1, reach


@dataclass(frozen=True, eq=False)
class DeviceSurfels:
    """Device copy of a cloud's discs for the surfel renderer (in Morton order).

    origin : (3,) float64, subtracted from the centres before the float32 cast.
    xyz, normals : torch (n, 3) float32 centres (relative to ``origin``) and unit normals.
    radii : torch (n,) float32, metres.  facing : torch (n,) bool.
    colors : torch (n, 3) float32 RGB in 0..255.  labels : torch (n,) int64 or None.
    tree : bounding spheres of the blocks and their groups, grown by the discs' radii
        (:func:`metrics.render.blocks.block_tree`, relative to ``origin``).
    oriented : as in :class:`Surfels`.
    """

    origin: np.ndarray
    xyz: Any
    normals: Any
    radii: Any
    facing: Any
    colors: Any
    labels: Any
    tree: BlockTree
    oriented: bool


class SurfelRenderer(Renderer):
    """Torch surface splatter (see the module docstring for the algorithm).

    Parameters
    ----------
    point_size : must be 1: discs are sized from the cloud's spacing, not in pixels.
    device : torch device string, "cpu" (default) or "cuda[:i]".
    config : :class:`SurfelConfig`.

    Rendering is not thread-safe; use one renderer per thread.
    """

    name = "surfel"
    concurrent_views = True  # the discs are read-only once built; each instance keeps its own hits

    def __init__(self, point_size: int = 1, device: str = "cpu", config: SurfelConfig = SurfelConfig()):
        super().__init__(point_size)
        if self.point_size != 1:
            raise InputError(
                f"point_size applies to the square-point back ends; the surfel renderer sizes its discs "
                f"from the cloud's spacing (SurfelConfig); got point_size={point_size}"
            )
        if not isinstance(config, SurfelConfig):
            raise InputError(f"config must be a SurfelConfig; got {type(config).__name__}")
        self.device = torch_device(device)
        self.config = config
        self._last = None  # the last camera's hits (see _hit_list)

    def __repr__(self) -> str:
        return f"SurfelRenderer(device={str(self.device)!r}, config={self.config})"

    def threads(self, n: int | None) -> contextlib.AbstractContextManager:
        """torch's intra-op threads limited to ``n`` inside the block."""
        return torch_threads(n)

    # -- data

    def warm(self, cloud: PreparedCloud) -> None:
        """Build the cloud's discs now (:meth:`device_surfels`)."""
        self.device_surfels(cloud)

    def device_surfels(self, cloud: PreparedCloud) -> DeviceSurfels:
        """The discs of a cloud on this renderer's device, built once and cached on the PreparedCloud."""
        key = ("surfel", str(self.device), self.config)
        data = cloud.cache.get(key)
        if data is None:
            data = self._build(cloud)
            cloud.cache[key] = data
        return data

    def _build(self, cloud: PreparedCloud) -> DeviceSurfels:
        """Discs (:func:`surfels`) in Morton order, with the grown box of every block."""
        disc = surfels(cloud, self.config)
        pts = cloud.points
        n = pts.shape[0]
        order = morton_order(pts)
        origin = pts.mean(axis=0) if n else np.zeros(3)
        rel = pts[order] - origin
        radii = disc.radii[order]

        def dev(a, dtype):
            return torch.from_numpy(np.ascontiguousarray(a)).to(dtype).to(self.device)

        return DeviceSurfels(
            origin=origin,
            xyz=dev(rel, torch.float32),
            normals=dev(disc.normals[order], torch.float32),
            radii=dev(radii, torch.float32),
            facing=dev(disc.facing[order], torch.bool),
            colors=dev(cloud.colors[order], torch.float32),
            labels=None if cloud.labels is None else dev(cloud.labels[order], torch.int64),
            tree=block_tree(rel, SURFEL_BLOCK, SURFEL_GROUP, grow=radii),
            oriented=disc.oriented,
        )

    # -- views

    def _render(self, cloud: PreparedCloud, K: np.ndarray, T: np.ndarray, w: int, h: int) -> Render:
        """One full view."""
        return self._render_view(cloud, K, T, w, h, None)

    def _render_view(
        self, cloud: PreparedCloud, K: np.ndarray, T: np.ndarray, w: int, h: int, exclude_label: int | None
    ) -> Render:
        """One full view without the points labelled ``exclude_label`` (the whole cloud's discs)."""
        (out,) = self._render_boxes(self.device_surfels(cloud), K, T, [(0, w - 1, 0, h - 1)], exclude_label)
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
        """The windows of :meth:`Renderer.render_patches`, testing only discs that can reach them."""
        data = self.device_surfels(cloud)
        return render_windows(
            centres, half_sizes, w, h, lambda live: self._render_boxes(data, K, T, live, exclude_label)
        )

    def _render_boxes(self, data: DeviceSurfels, K, T, boxes, exclude_label) -> list[Render]:
        """Render pixel boxes ``(x0, x1, y0, y1)`` (inclusive, inside the image) into one buffer over
        their bounding box, then cut each out."""
        if not boxes:
            return []
        gx0, gy0 = min(b[0] for b in boxes), min(b[2] for b in boxes)
        gw = max(b[1] for b in boxes) + 1 - gx0
        gh = max(b[3] for b in boxes) + 1 - gy0
        rect = (gx0, gy0, gw, gh)
        rgb, depth = self._composite(data, self._hit_list(data, K, T, rect, boxes), rect, exclude_label)
        out = []
        for x0, x1, y0, y1 in boxes:
            sub = (slice(y0 - gy0, y1 - gy0 + 1), slice(x0 - gx0, x1 - gx0 + 1))
            out.append(Render(rgb[sub], depth[sub]))
        return out

    def _hit_list(self, data: DeviceSurfels, K, T, rect, boxes):
        """Every (pixel, disc) hit of the discs that can reach ``boxes`` (:meth:`_hits`, with each hit's
        disc radius and surfel index), for all labels.

        The last camera's hits are kept: a leave-one-view-out render of the same windows right after
        the plain one (what scoring does) only drops the hits of the left-out label.
        """
        key = (K.tobytes(), T.tobytes(), tuple(boxes))
        last = self._last
        if last is not None and last[0] is data and last[1] == key:
            return last[2]
        hit = blocks_reaching(data.tree, data.origin, K, T, boxes, 1.0)
        sel = torch.from_numpy(block_positions(hit, SURFEL_BLOCK, data.xyz.shape[0])).to(self.device)
        hits = None
        if sel.numel():
            p, nrm, r, index = self._discs(data, K, T, sel, rect, boxes)
            c0, c1, r0, r1, live = self._footprints(K, p, nrm, r, rect, boxes)
            keep = torch.nonzero(live).squeeze(1)
            if keep.numel():
                p, nrm, r, index = p[keep], nrm[keep], r[keep], index[keep]
                pix, t, q, disc = self._hits(K, p, nrm, r, c0[keep], c1[keep], r0[keep], r1[keep], rect)
                if pix.numel():
                    hits = (pix, t, q, torch.index_select(r, 0, disc), torch.index_select(index, 0, disc))
        self._last = (data, key, hits)
        return hits

    def _composite(self, data: DeviceSurfels, hits, rect, exclude_label) -> tuple[np.ndarray, np.ndarray]:
        """Visibility, then accumulation, of ``hits`` over the buffer ``rect = (x0, y0, cols, rows)``,
        leaving out the surfels labelled ``exclude_label``: numpy rgb, depth."""
        _, _, gw, gh = rect
        rgb = np.zeros((gh, gw, 3), np.uint8)
        depth = np.zeros((gh, gw), np.float32)
        if hits is None:
            return rgb, depth
        pix, t, q, r, index = hits
        if exclude_label is not None:
            keep = torch.nonzero(
                ~has_label(torch.index_select(data.labels, 0, index), exclude_label)
            ).squeeze(1)
            pix, t, q, r, index = (torch.index_select(a, 0, keep) for a in (pix, t, q, r, index))
        dev = pix.device
        zbuf = torch.full((gh * gw,), math.inf, device=dev)
        zbuf.scatter_reduce_(0, pix, t, "amin")
        cfg = self.config
        near = torch.nonzero(t <= zbuf[pix] + cfg.depth_tolerance * r).squeeze(1)
        pix, q, index = pix[near], q[near], index[near]
        weight = torch.exp(q * (-0.5 / cfg.falloff**2))
        colour = torch.index_select(data.colors, 0, index)
        acc = torch.zeros((gh * gw, 3), device=dev).index_add_(0, pix, colour * weight[:, None])
        wsum = torch.zeros(gh * gw, device=dev).index_add_(0, pix, weight)
        covered = torch.isfinite(zbuf)
        mean = acc / wsum.clamp_min(1e-30)[:, None]
        rgb_t = torch.where(covered[:, None], torch.floor(mean + 0.5).clamp(0, 255), torch.zeros_like(mean))
        rgb[:] = rgb_t.to(torch.uint8).cpu().numpy().reshape(gh, gw, 3)
        depth[:] = torch.where(covered, zbuf, torch.zeros_like(zbuf)).cpu().numpy().reshape(gh, gw)
        return rgb, depth

    # -- kernels

    def _discs(self, data: DeviceSurfels, K: np.ndarray, T: np.ndarray, sel, rect, boxes):
        """Camera-frame centres (m, 3), normals turned to the camera (m, 3) and radii (m,) of the
        selected discs that can be drawn (in front of the near plane, not culled, their bounding cube's
        projection reaching a box), and their indices."""
        Tcw = invert(T)
        R = Tcw[:3, :3]
        Rt = torch.from_numpy(R.T.astype(np.float32)).to(self.device)
        b = torch.from_numpy((Tcw[:3, 3] + R @ data.origin).astype(np.float32)).to(self.device)
        p = torch.index_select(data.xyz, 0, sel) @ Rt + b
        r = torch.index_select(data.radii, 0, sel)
        front = p[:, 2] - r > NEAR_M
        # the cube of side 2r around the centre bounds the disc whatever its normal
        c0, c1, r0, r1, reach = _pixel_ranges(K, p, r[:, None].expand(-1, 3), front, rect, boxes)
        idx = torch.nonzero(reach).squeeze(1)
        p, r, sel = p[idx], r[idx], torch.index_select(sel, 0, idx)
        nrm = torch.index_select(data.normals, 0, sel) @ Rt
        facing = torch.index_select(data.facing, 0, sel)
        to_cam = -p / torch.linalg.vector_norm(p, dim=1, keepdim=True).clamp_min(1e-12)
        nrm = torch.where(facing[:, None], to_cam, nrm)
        towards = (nrm * to_cam).sum(dim=1)
        if data.oriented and self.config.cull_back_faces:
            idx = torch.nonzero((towards > 0) | facing).squeeze(1)
            return p[idx], nrm[idx], r[idx], torch.index_select(sel, 0, idx)
        nrm = torch.where((towards < 0)[:, None], -nrm, nrm)
        return p, nrm, r, sel

    def _footprints(self, K, p, nrm, r, rect, boxes):
        """Inclusive pixel ranges ``(c0, c1, r0, r1)`` (int64, clipped to ``rect``) whose centres can see
        each disc: the projection of the disc's axis-aligned bounding box (half-extent
        ``r sqrt(1 - n_i^2)`` along camera axis i), and a mask of the discs that reach a box."""
        half = r[:, None] * torch.sqrt((1.0 - nrm * nrm).clamp_min(0.0))
        return _pixel_ranges(K, p, half, None, rect, boxes)

    def _hits(self, K, p, nrm, r, c0, c1, r0, r1, rect):
        """Every (pixel, disc) pair whose pixel-centre ray meets the disc: flat buffer index, depth,
        squared distance from the disc's centre over r^2, and the disc's index into ``p``."""
        fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
        gx0, gy0, gw, _ = rect
        cw = c1 - c0 + 1
        count = cw * (r1 - r0 + 1)
        ends = np.cumsum(count.cpu().numpy())
        cuts = [0]  # discs [cuts[i], cuts[i + 1]) hold at most _CHUNK candidates (or one disc)
        while cuts[-1] < ends.size:
            done = int(ends[cuts[-1] - 1]) if cuts[-1] else 0
            cuts.append(max(int(np.searchsorted(ends, done + _CHUNK, side="right")), cuts[-1] + 1))
        # Ray d = dp + e through the pixel centre, dp = (x/z, y/z, 1) through the disc's centre and
        # e = ((u - u_c)/fx, (v - v_c)/fy, 0): the offset from the centre, t e + (t - z) dp, stays
        # well conditioned in float32 however far the disc is from the camera.  What depends on the
        # disc alone is computed once per disc.
        z = p[:, 2]
        dpx, dpy = p[:, 0] / z, p[:, 1] / z
        uc, vc = fx * dpx + cx, fy * dpy + cy
        nx, ny = nrm[:, 0].contiguous(), nrm[:, 1].contiguous()
        n_dp = nx * dpx + ny * dpy + nrm[:, 2]
        r2 = r * r
        c0p = c0 - gx0
        r0p = (r0 - gy0) * gw
        out = []
        for a, e in zip(cuts[:-1], cuts[1:]):
            cnt = count[a:e]
            disc = torch.repeat_interleave(torch.arange(a, e, device=p.device), cnt)
            first = torch.cumsum(cnt, 0) - cnt
            local = torch.arange(disc.numel(), device=p.device) - torch.repeat_interleave(first, cnt)
            wd = cw[disc]
            col = local % wd
            row = torch.div(local, wd, rounding_mode="floor")
            ex = ((c0[disc] + col).to(z.dtype) - uc[disc]) / fx
            ey = ((r0[disc] + row).to(z.dtype) - vc[disc]) / fy
            zd, ndp = z[disc], n_dp[disc]
            n_e = nx[disc] * ex + ny[disc] * ey
            n_d = ndp + n_e
            ok = n_d < 0  # the normal faces the camera: a hit in front needs n . d < 0
            n_d = torch.where(ok, n_d, torch.full_like(n_d, -1.0))
            t = zd * ndp / n_d
            dt = -zd * n_e / n_d
            ox = t * ex + dt * dpx[disc]
            oy = t * ey + dt * dpy[disc]
            q = (ox * ox + oy * oy + dt * dt) / r2[disc]
            ok &= (q <= 1.0) & (t > NEAR_M)
            keep = torch.nonzero(ok).squeeze(1)
            pix = r0p[disc] + row * gw + c0p[disc] + col
            out.append((pix[keep], t[keep], q[keep], disc[keep]))
        if not out:
            empty = torch.zeros(0, device=p.device)
            return empty.long(), empty, empty, empty.long()
        return tuple(torch.cat(parts) for parts in zip(*out))
