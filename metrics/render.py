"""Off-screen point-cloud renderers: OSMesa/pyrender reference, torch splat, numpy oracle.

Every back end draws the same picture of a coloured cloud seen by an OpenCV
pinhole camera (x right, y down, z forward; pose ``T_world_cam`` camera-to-world;
metres; the centre of the top-left pixel is ``(u, v) = (0, 0)``):

* A point at camera depth ``z > NEAR_M`` whose centre projects to ``(u, v)``
  is drawn only when its centre pixel ``(floor(u + 1/2), floor(v + 1/2))`` lies
  inside the image (OpenGL clips a point by its centre: a wide point whose
  centre is outside does not spill into the border).
* ``point_size = k`` pixels: the point covers the k x k square of pixels ``i``
  with ``u - k/2 < i <= u + k/2`` (rows likewise).  For odd ``k`` that is the
  square centred on ``round(u)``; for even ``k`` it is anchored on ``floor(u)``
  (pixels ``floor(u) - k/2 + 1 .. floor(u) + k/2``), which is what OpenGL's
  point rasterisation does (measured on llvmpipe, see ``tests/test_render.py``).
* Nearest depth wins; equal depths go to the lower point index.
* The depth image holds the camera z (metres, float32) of the winning point,
  0 where no point landed; the RGB image is the winner's colour, black where empty.

Back ends (:func:`get_renderer`):

``osmesa``
    pyrender's ``OffscreenRenderer`` through OSMesa (llvmpipe), points as GL
    point primitives with ``RenderFlags.FLAT`` (vertex colours, no lighting).
    One GL context per process, shared with the synthetic generator through
    :mod:`metrics.gl` (pyrender meshes bind to the context they were first
    drawn in); a cloud's mesh is built once and reused across cameras.  Near
    and far planes hug the cloud's bounding sphere so the 24-bit depth buffer
    stays within ~1e-6 relative.  MSAA: pyrender enables ``GL_MULTISAMPLE``
    and, on platforms with framebuffer objects, draws into a 4x multisample buffer
    resolved with a linear blit, which would blend colours at point edges.  The
    OSMesa platform reports no framebuffer support, so pyrender draws straight
    into OSMesa's single-sample default buffer (``GL_SAMPLE_BUFFERS == 0``) and
    ``GL_MULTISAMPLE`` has no effect: colours and depths are exact (verified by
    the tests).  We refuse any ``PYOPENGL_PLATFORM`` other than ``osmesa`` (EGL
    would take the multisample path).  llvmpipe snaps window coordinates so
    that points land ``1/512`` px off (``floor(u + 1/2 - 1/512)``,
    ``floor(v + 1/2 + 1/512)``); we shift the principal point by
    :data:`OSMESA_SUBPIXEL_SHIFT_PX` to cancel it, which takes pixel agreement
    with the exact projector from ~99.2 % to ~99.99 %.
``splat``
    torch z-buffer: project (float32, intrinsics folded into one 3x3 matrix),
    pack ``key = depth_bits << 32 | point_index`` into one int64 (positive
    float32 bit patterns order like the floats), ``scatter_reduce('amin')``
    the keys into a size-1 buffer, then a separable k x k minimum filter over
    the keys gives the k x k squares with the depth test (the square of a
    point is the k x k window ending at its anchor ``floor(u + k/2)``).
    Colour and depth are decoded from the winning key (ties: lower index).
    The cloud is kept in Morton order (coherent scatters) in blocks of
    :data:`SPLAT_BLOCK` points whose projected bounding boxes bound where they
    can land: a full render only fills, filters and decodes the bounding box
    of the cloud's projection, and :meth:`SplatRenderer.render_patches` only
    projects the blocks that can reach its windows.  CPU or CUDA (``device``).
``numpy``
    A plain float64 projector (the reference; the tests keep their own naive
    loop as a second oracle): it writes every point's k x k square explicitly
    and keeps the nearest per pixel with a lexicographic sort.

A cloud can be validated and converted once with :func:`prepare_cloud`; every
``render*`` method accepts either ``(points, colors)`` arrays or a
:class:`PreparedCloud` (with ``colors=None``), and back ends cache their
device copies on it.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from reconstruct.camera import RIGID_TOL, invert, rigidity_error

RENDERERS = ("osmesa", "splat", "numpy")
"""Valid names for :func:`get_renderer`."""

NEAR_M = 1e-3
"""Points at camera depth ``z <= NEAR_M`` metres are not drawn (the GL near plane never goes closer)."""

OSMESA_SUBPIXEL_SHIFT_PX = 1.0 / 512.0
"""llvmpipe's measured point-placement offset, pixels; added to cx and subtracted from cy for pyrender."""

_INT64_MAX = (1 << 63) - 1
_LOW32 = (1 << 32) - 1


class Render(NamedTuple):
    """One rendered view (or a stack of views from ``render_many``).

    rgb : (h, w, 3) uint8 (``(m, h, w, 3)`` for a stack), black where empty.
    depth : (h, w) float32 camera z in metres (``(m, h, w)``), 0 where empty.
    """

    rgb: np.ndarray
    depth: np.ndarray


@dataclass(frozen=True, eq=False)
class PreparedCloud:
    """A validated cloud, converted once and reused across cameras and back ends.

    Attributes
    ----------
    points : (n, 3) float64, world frame, metres.
    colors : (n, 3) uint8 RGB.
    labels : (n,) int64 or None, a label per point (the source frame index) that
        ``exclude_label`` can leave out of a render (leave-one-view-out scores).
    cache : per-back-end derived data (device tensors, GL meshes); managed by the renderers.
    """

    points: np.ndarray
    colors: np.ndarray
    labels: np.ndarray | None = None
    cache: dict = field(default_factory=dict, repr=False)

    def __len__(self) -> int:
        return int(self.points.shape[0])


# ---------------------------------------------------------------- validation


def _shape(a: np.ndarray) -> str:
    return "(" + ", ".join(str(s) for s in a.shape) + ")"


def check_points(points: Any, *, what: str = "points") -> np.ndarray:
    """Validate an (n, 3) float cloud; returns it as float64.  Raises ValueError."""
    arr = np.asarray(points)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{what} must be (n, 3) float; got {_shape(arr)}")
    if not np.issubdtype(arr.dtype, np.floating):
        raise ValueError(f"{what} must be (n, 3) float; got dtype {arr.dtype}")
    arr = arr.astype(np.float64, copy=False)
    if not np.all(np.isfinite(arr)):
        bad = int(np.count_nonzero(~np.isfinite(arr).all(axis=1)))
        raise ValueError(f"{what} must be finite; {bad} of {arr.shape[0]} rows contain NaN or inf")
    return arr


def check_colors(colors: Any, n: int, *, what: str = "colors") -> np.ndarray:
    """Validate (n, 3) colours: uint8, or float in [0, 1] (scaled by 255 and rounded).  Returns uint8."""
    arr = np.asarray(colors)
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] != n:
        raise ValueError(f"{what} must be ({n}, 3) (one RGB row per point); got {_shape(arr)}")
    if arr.dtype == np.uint8:
        return arr
    if np.issubdtype(arr.dtype, np.floating):
        if arr.size and not (np.all(np.isfinite(arr)) and arr.min() >= 0.0 and arr.max() <= 1.0):
            raise ValueError(
                f"float {what} must lie in [0, 1]; got range [{np.nanmin(arr):.3g}, {np.nanmax(arr):.3g}]"
            )
        return np.rint(arr * 255.0).astype(np.uint8)
    raise ValueError(f"{what} must be uint8 or float in [0, 1]; got dtype {arr.dtype}")


def check_camera(
    K: Any, T_world_cam: Any, width: Any, height: Any
) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Validate a zero-skew pinhole K (3, 3), a rigid pose (4, 4) and a positive image size."""
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise ValueError(f"K must be a finite (3, 3) camera matrix; got {_shape(K)}")
    if K[0, 0] <= 0 or K[1, 1] <= 0 or K[0, 1] != 0 or K[1, 0] != 0 or np.any(K[2] != (0.0, 0.0, 1.0)):
        raise ValueError("K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0 (no skew)")
    T = np.asarray(T_world_cam, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"T_world_cam must be (4, 4); got {_shape(T)}")
    err = rigidity_error(T)
    if err > RIGID_TOL:
        raise ValueError(f"T_world_cam must be a rigid camera-to-world transform; deviation {err:.2g}")
    for name, val in (("width", width), ("height", height)):
        if isinstance(val, bool) or int(val) != val or int(val) <= 0:
            raise ValueError(f"{name} must be a positive integer; got {val!r}")
    return K, T, int(width), int(height)


def check_windows(centres: Any, half_sizes: Any) -> tuple[np.ndarray, np.ndarray]:
    """Validate pixel windows: centres (m, 2) integer (column, row), half_sizes (m,) or scalar int >= 0."""
    c = np.asarray(centres)
    if c.ndim != 2 or c.shape[1] != 2:
        raise ValueError(f"centres must be (m, 2) integer pixels (column, row); got {_shape(c)}")
    if c.size and not np.all(np.rint(c) == c):
        raise ValueError("centres must be integer pixel positions (round them first)")
    c = c.astype(np.int64)
    h = np.broadcast_to(np.asarray(half_sizes), (c.shape[0],))
    if h.size and (not np.all(np.rint(h) == h) or h.min() < 0):
        raise ValueError("half_sizes must be integers >= 0")
    return c, h.astype(np.int64)


def prepare_cloud(points: Any, colors: Any, labels: Any = None) -> PreparedCloud:
    """Validate ``points`` (n, 3) float metres, ``colors`` (n, 3) and optional integer ``labels`` (n,) once.

    A :class:`PreparedCloud` passed as ``points`` (with ``colors=None``) is returned as is.
    """
    if isinstance(points, PreparedCloud):
        if colors is not None or labels is not None:
            raise ValueError("pass colors=None (and no labels) with a PreparedCloud: it carries its own")
        return points
    pts = check_points(points)
    lab = None
    if labels is not None:
        lab = np.asarray(labels)
        if lab.shape != (pts.shape[0],) or not np.issubdtype(lab.dtype, np.integer):
            raise ValueError(
                f"labels must be ({pts.shape[0]},) integers (one per point); got {lab.dtype} {_shape(lab)}"
            )
        lab = lab.astype(np.int64)
    return PreparedCloud(pts, check_colors(colors, pts.shape[0]), lab)


def _without_label(cloud: PreparedCloud, label: int | None) -> PreparedCloud:
    """The cloud minus the points labelled ``label`` (a new PreparedCloud; the cloud itself for None)."""
    if label is None:
        return cloud
    if cloud.labels is None:
        raise ValueError(
            "exclude_label needs a cloud prepared with labels (prepare_cloud(points, colors, labels))"
        )
    keep = cloud.labels != int(label)
    return PreparedCloud(cloud.points[keep], cloud.colors[keep], cloud.labels[keep])


# ---------------------------------------------------------------- base


class Renderer:
    """Common interface; subclasses implement :meth:`_render` (and may override the rest).

    Parameters
    ----------
    point_size : int >= 1, side of each point's square in pixels.
    """

    name = "base"

    def __init__(self, point_size: int = 1):
        if isinstance(point_size, bool) or int(point_size) != point_size or point_size < 1:
            raise ValueError(f"point_size must be an integer >= 1 (pixels); got {point_size!r}")
        self.point_size = int(point_size)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(point_size={self.point_size})"

    def prepare(self, points: Any, colors: Any) -> PreparedCloud:
        """Validate and convert a cloud once (see :func:`prepare_cloud`)."""
        return prepare_cloud(points, colors)

    def render(
        self,
        points: Any,
        colors: Any,
        K: Any,
        T_world_cam: Any,
        width: int,
        height: int,
        *,
        exclude_label: int | None = None,
    ) -> Render:
        """Render a cloud into one camera.

        Parameters
        ----------
        points : (n, 3) float, world frame, metres; or a :class:`PreparedCloud` (then ``colors=None``).
        colors : (n, 3) uint8 RGB, or float in [0, 1].
        K : (3, 3) camera matrix, pixels.  T_world_cam : (4, 4) camera-to-world pose.
        width, height : image size, pixels.
        exclude_label : leave out the points of a labelled PreparedCloud with this label.

        Returns
        -------
        :class:`Render` with ``rgb`` (height, width, 3) uint8 and ``depth`` (height, width) float32 metres, 0 = empty.
        """
        cloud = prepare_cloud(points, colors)
        K, T, w, h = check_camera(K, T_world_cam, width, height)
        return self._render(_without_label(cloud, exclude_label), K, T, w, h)

    def render_many(self, points: Any, colors: Any, Ks: Any, Ts: Any, width: int, height: int) -> Render:
        """Render one cloud into m cameras: Ks (m, 3, 3) or one (3, 3), Ts (m, 4, 4).

        Returns a :class:`Render` of stacks: rgb (m, h, w, 3) uint8, depth (m, h, w) float32.
        """
        cloud = prepare_cloud(points, colors)
        Ts = np.asarray(Ts, dtype=np.float64)
        if Ts.ndim != 3 or Ts.shape[1:] != (4, 4):
            raise ValueError(f"Ts must be (m, 4, 4) camera-to-world poses; got {_shape(Ts)}")
        Ks = np.asarray(Ks, dtype=np.float64)
        if Ks.shape == (3, 3):
            Ks = np.broadcast_to(Ks, (Ts.shape[0], 3, 3))
        if Ks.shape != (Ts.shape[0], 3, 3):
            raise ValueError(f"Ks must be (3, 3) or ({Ts.shape[0]}, 3, 3); got {_shape(Ks)}")
        rgbs = np.zeros((Ts.shape[0], int(height), int(width), 3), np.uint8)
        depths = np.zeros((Ts.shape[0], int(height), int(width)), np.float32)
        for i in range(Ts.shape[0]):
            K, T, w, h = check_camera(Ks[i], Ts[i], width, height)
            rgbs[i], depths[i] = self._render(cloud, K, T, w, h)
        return Render(rgbs, depths)

    def render_patches(
        self,
        points: Any,
        colors: Any,
        K: Any,
        T_world_cam: Any,
        width: int,
        height: int,
        centres: Any,
        half_sizes: Any,
        *,
        exclude_label: int | None = None,
    ) -> list[Render]:
        """Render only square pixel windows of one camera.

        Window j covers columns ``centres[j, 0] - half_sizes[j] .. centres[j, 0] + half_sizes[j]``
        (rows likewise), side ``2 h + 1``; pixels outside the image are empty.  The result
        equals cropping :meth:`render` (the tests check this), but a back end may compute
        only the windows.

        ``exclude_label`` as in :meth:`render`.

        Returns a list of :class:`Render`, one per window: rgb (2h+1, 2h+1, 3), depth (2h+1, 2h+1).
        """
        cloud = prepare_cloud(points, colors)
        K, T, w, h = check_camera(K, T_world_cam, width, height)
        c, hs = check_windows(centres, half_sizes)
        if len(c) == 0:
            return []
        full = self._render(_without_label(cloud, exclude_label), K, T, w, h)
        return [_crop(full, int(x), int(y), int(s)) for (x, y), s in zip(c, hs)]

    def _render(self, cloud: PreparedCloud, K: np.ndarray, T: np.ndarray, w: int, h: int) -> Render:
        raise NotImplementedError


def _crop(full: Render, x: int, y: int, s: int) -> Render:
    """Square window of half size s centred at pixel (x, y); outside the image = empty."""
    h, w = full.depth.shape
    side = 2 * s + 1
    rgb = np.zeros((side, side, 3), np.uint8)
    depth = np.zeros((side, side), np.float32)
    x0, y0 = x - s, y - s
    a0, a1 = max(x0, 0), min(x0 + side, w)
    b0, b1 = max(y0, 0), min(y0 + side, h)
    if a0 < a1 and b0 < b1:
        rgb[b0 - y0 : b1 - y0, a0 - x0 : a1 - x0] = full.rgb[b0:b1, a0:a1]
        depth[b0 - y0 : b1 - y0, a0 - x0 : a1 - x0] = full.depth[b0:b1, a0:a1]
    return Render(rgb, depth)


def _camera_frame(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    """(n, 3) world points into the camera frame of pose T (float64)."""
    Tcw = invert(T)
    return points @ Tcw[:3, :3].T + Tcw[:3, 3]


# ---------------------------------------------------------------- numpy reference


class NumpyRenderer(Renderer):
    """Plain float64 projector with explicit k x k squares (the reference back end)."""

    name = "numpy"

    def _render(self, cloud: PreparedCloud, K: np.ndarray, T: np.ndarray, w: int, h: int) -> Render:
        k = self.point_size
        rgb = np.zeros((h, w, 3), np.uint8)
        depth = np.zeros((h, w), np.float32)
        pc = _camera_frame(cloud.points, T)
        z = pc[:, 2]
        front = z > NEAR_M
        idx = np.nonzero(front)[0]
        zf = z[idx]
        u = K[0, 0] * pc[idx, 0] / zf + K[0, 2]
        v = K[1, 1] * pc[idx, 1] / zf + K[1, 2]
        inside = (
            (np.floor(u + 0.5) >= 0)
            & (np.floor(u + 0.5) < w)
            & (np.floor(v + 0.5) >= 0)
            & (np.floor(v + 0.5) < h)
        )
        idx, zf, u, v = idx[inside], zf[inside], u[inside], v[inside]
        au = np.floor(u + k / 2.0).astype(np.int64)  # last covered column
        av = np.floor(v + k / 2.0).astype(np.int64)  # last covered row
        cols, rows, zs, ids = [], [], [], []
        for dy in range(k):
            for dx in range(k):
                cc, rr = au - dx, av - dy
                ok = (cc >= 0) & (cc < w) & (rr >= 0) & (rr < h)
                cols.append(cc[ok])
                rows.append(rr[ok])
                zs.append(zf[ok])
                ids.append(idx[ok])
        if not ids or sum(len(i) for i in ids) == 0:
            return Render(rgb, depth)
        cols_a, rows_a = np.concatenate(cols), np.concatenate(rows)
        zs_a, ids_a = np.concatenate(zs), np.concatenate(ids)
        pix = rows_a * w + cols_a
        order = np.lexsort((ids_a, zs_a, pix))  # by pixel, then depth, then point index
        pix_s = pix[order]
        first = np.ones(len(order), bool)
        first[1:] = pix_s[1:] != pix_s[:-1]
        win = order[first]
        flat_rgb = rgb.reshape(-1, 3)
        flat_depth = depth.reshape(-1)
        flat_rgb[pix[win]] = cloud.colors[ids_a[win]]
        flat_depth[pix[win]] = zs_a[win].astype(np.float32)
        return Render(rgb, depth)


# ---------------------------------------------------------------- torch splat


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
        raise ValueError(f"thread count must be an integer >= 1 or None; got {n!r}")
    import torch

    before = torch.get_num_threads()
    if before == n:
        yield
        return
    torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(before)


SPLAT_BLOCK = 256
"""Points per culling block of the splat renderer (consecutive points in Morton order)."""

_EMPTY_KEY = _INT64_MAX  # high half NaN bits (depth 0 after decoding), low half -1 (colour slot 0)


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
    the result are spatially close, which makes projected pixels coherent
    (scatter_reduce runs several times faster) and lets blocks of points be culled.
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


def _box_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(m, 8, 3) corners of m axis-aligned boxes given (m, 3) lower and upper corners."""
    return np.stack([np.where(np.array(bits, bool), hi, lo) for bits in np.ndindex(2, 2, 2)], axis=1)


@dataclass(frozen=True, eq=False)
class _SplatData:
    """Device copy of a cloud for the splat renderer (points in Morton order)."""

    origin: np.ndarray  # (3,) float64, subtracted from the points before the float32 cast
    xyz: Any  # torch (3, n) float32, points - origin, Morton order
    keys: Any  # torch (n,) int64 work buffer; low 32 bits = original point index
    packed: Any  # torch (n + 1,) int32 RGBA bytes; slot 0 = empty (black), slot i + 1 = point i
    corners: (
        np.ndarray
    )  # (m, 8, 3) float64 corners of the bounding box of each block of SPLAT_BLOCK points (relative)
    labels: Any  # torch (n,) int64 labels in Morton order, or None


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
        import torch

        try:
            dev = torch.device(device)
        except (RuntimeError, TypeError) as exc:
            raise ValueError(
                f"device must be a torch device such as 'cpu' or 'cuda'; got {device!r} ({exc})"
            ) from None
        if dev.type == "cuda" and not torch.cuda.is_available():
            raise ValueError(
                f"device {device!r} requested but torch.cuda.is_available() is False (CPU torch build or no GPU)"
            )
        self.device = dev

    def __repr__(self) -> str:
        return f"SplatRenderer(point_size={self.point_size}, device={str(self.device)!r})"

    # -- data

    def _data(self, cloud: PreparedCloud) -> _SplatData:
        key = ("splat", str(self.device))
        data = cloud.cache.get(key)
        if data is None:
            import torch

            pts = cloud.points
            n = pts.shape[0]
            if n >= (1 << 31) - 1:
                raise ValueError(f"the splat renderer packs point indices in 31 bits; got {n} points")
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
            data = _SplatData(
                origin=origin,
                xyz=torch.from_numpy(np.ascontiguousarray(rel.T)).to(self.device),
                keys=torch.from_numpy(keys.reshape(-1)).view(torch.int64).to(self.device),
                packed=torch.from_numpy(rgba.view(np.int32).reshape(-1)).to(self.device),
                corners=_box_corners(
                    blocks.min(axis=1).astype(np.float64), blocks.max(axis=1).astype(np.float64)
                ),
                labels=None
                if cloud.labels is None
                else torch.from_numpy(cloud.labels[order]).to(self.device),
            )
            cloud.cache[key] = data
        return data

    # -- kernels

    def _project(self, data: _SplatData, K: np.ndarray, T: np.ndarray, w: int, h: int, sel=None, rect=None):
        """Buffer slot and key of each point (all, or the Morton positions ``sel``).

        Anchors index the (h + k - 1) x (w + k - 1) grid of last-covered pixels; ``rect`` =
        (x0, y0, cols, rows) restricts it to a sub-grid (default: all of it).  Slot 0 collects
        rejected points; slot ``1 + (row - y0) * cols + (col - x0)`` is an anchor.
        """
        import torch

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
        # The centre pixel floor(u + 1/2) must lie in the image.  An anchor q = floor(u + k/2)
        # in the sub-grid means u in [x0 - k/2, x0 + gw - k/2): when that range is inside
        # [-1/2, w - 1/2) (rect away from the borders) the anchor test below implies it.
        implied = (
            rect is not None
            and 2 * x0 >= k - 1
            and 2 * y0 >= k - 1
            and 2 * (x0 + gw) <= 2 * w + k - 1
            and 2 * (y0 + gh) <= 2 * h + k - 1
        )
        if not implied:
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
        if sel is None:
            keys = data.keys
        else:
            keys = torch.index_select(data.keys, 0, sel)
        keys.view(torch.int32)[1::2].copy_(z.view(torch.int32))
        return slot, keys

    def _min_filter(self, grid, rows: int, cols: int):
        """k x k minimum filter of a (rows + k - 1, cols + k - 1) key grid -> (rows, cols)."""
        import torch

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

    def _decode(self, data: _SplatData, keys) -> Render:
        """Keys (rows, cols) int64 -> Render (numpy); only covered pixels are gathered."""
        import torch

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

    # -- public

    def _render(self, cloud: PreparedCloud, K: np.ndarray, T: np.ndarray, w: int, h: int) -> Render:
        """Full image: splat only over the bounding box of the cloud's projection."""
        data = self._data(cloud)
        rgb = np.zeros((h, w, 3), np.uint8)
        depth = np.zeros((h, w), np.float32)
        bounds = self._block_bounds(data, K, T)
        if bounds is None:
            return Render(rgb, depth)
        umin, umax, vmin, vmax, front, straddle = bounds
        g = self.point_size / 2.0 + 1.0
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
            return Render(rgb, depth)
        keep = inside | straddle
        sel = None if keep.mean() > 0.9 else self._block_points(data, np.flatnonzero(keep))
        ((x0, x1, y0, y1), win) = next(
            iter(zip([box], self._render_boxes(data, K, T, w, h, [box], sel, None)))
        )
        rgb[y0 : y1 + 1, x0 : x1 + 1] = win.rgb
        depth[y0 : y1 + 1, x0 : x1 + 1] = win.depth
        return Render(rgb, depth)

    def _render_boxes(
        self, data: _SplatData, K, T, w: int, h: int, boxes, sel, exclude_label
    ) -> list[Render]:
        """Render pixel boxes (x0, x1, y0, y1 inclusive, inside the image) from the points ``sel`` (None = all).

        One key buffer spans the anchors that can reach any box (the last covered pixel of a
        point is its anchor, so a box's anchors span the box grown by k - 1 right and down).
        """
        import torch

        k = self.point_size
        gx0, gy0 = min(b[0] for b in boxes), min(b[2] for b in boxes)
        gw = max(b[1] for b in boxes) + k - gx0
        gh = max(b[3] for b in boxes) + k - gy0
        buf = torch.full((gh * gw + 1,), _EMPTY_KEY, dtype=torch.int64, device=self.device)
        if sel is None or sel.numel():
            slot, keys = self._project(data, K, T, w, h, sel, rect=(gx0, gy0, gw, gh))
            if exclude_label is not None:
                labels = data.labels if sel is None else torch.index_select(data.labels, 0, sel)
                slot.masked_fill_(labels == int(exclude_label), 0)
            buf.scatter_reduce_(0, slot, keys, "amin")
        grid = buf[1:].view(gh, gw)
        out = []
        for x0, x1, y0, y1 in boxes:
            sub = grid[y0 - gy0 : y1 - gy0 + k, x0 - gx0 : x1 - gx0 + k]
            out.append(self._decode(data, self._min_filter(sub, y1 - y0 + 1, x1 - x0 + 1)))
        return out

    def render_patches(
        self,
        points: Any,
        colors: Any,
        K: Any,
        T_world_cam: Any,
        width: int,
        height: int,
        centres: Any,
        half_sizes: Any,
        *,
        exclude_label: int | None = None,
    ) -> list[Render]:
        """As :meth:`Renderer.render_patches`, computing only the windows.

        Blocks of Morton-ordered points whose projected bounding box misses every window
        (grown by k pixels) are skipped; the rest are splatted into one key buffer over the
        windows' bounding box, and the minimum filter and decoding run on each window alone.
        """
        cloud = prepare_cloud(points, colors)
        K, T, w, h = check_camera(K, T_world_cam, width, height)
        c, hs = check_windows(centres, half_sizes)
        if len(c) == 0:
            return []
        if exclude_label is not None and cloud.labels is None:
            _without_label(cloud, exclude_label)  # raises the usual message
        data = self._data(cloud)
        boxes = []  # window boxes clipped to the image: x0, x1, y0, y1 (inclusive); empty when x0 > x1
        for (x, y), s in zip(c.tolist(), hs.tolist()):
            boxes.append((max(x - s, 0), min(x + s, w - 1), max(y - s, 0), min(y + s, h - 1)))
        live = [b for b in boxes if b[0] <= b[1] and b[2] <= b[3]]
        wins = iter(
            self._render_boxes(data, K, T, w, h, live, self._cull(data, K, T, live), exclude_label)
            if live
            else []
        )
        out = []
        for (x, y), s, (x0, x1, y0, y1) in zip(c.tolist(), hs.tolist(), boxes):
            side = 2 * s + 1
            rgb = np.zeros((side, side, 3), np.uint8)
            depth = np.zeros((side, side), np.float32)
            if x0 <= x1 and y0 <= y1:
                r = next(wins)
                oy, ox = y0 - (y - s), x0 - (x - s)
                rgb[oy : oy + r.rgb.shape[0], ox : ox + r.rgb.shape[1]] = r.rgb
                depth[oy : oy + r.rgb.shape[0], ox : ox + r.rgb.shape[1]] = r.depth
            out.append(Render(rgb, depth))
        return out

    def _block_bounds(self, data: _SplatData, K: np.ndarray, T: np.ndarray):
        """Projected pixel bounds of every block of points, or None for an empty cloud.

        Returns ``(umin, umax, vmin, vmax, front, straddle)``, arrays over blocks.  A block's
        camera-frame bounding box (from its 8 world corners) in front of the near plane
        (``front``) bounds ``x/z`` and ``y/z`` at its corners (both are monotone in x, y and
        in z there); a block that straddles the near plane cannot be bounded (``straddle``);
        the rest lie behind it.
        """
        if data.corners.shape[0] == 0:
            return None
        Tcw = invert(T)
        R = Tcw[:3, :3]
        cam = data.corners @ R.T + (Tcw[:3, 3] + R @ data.origin)
        zmin, zmax = cam[..., 2].min(axis=1), cam[..., 2].max(axis=1)
        front = zmin > NEAR_M
        safe_z = np.where(cam[..., 2] > NEAR_M, cam[..., 2], 1.0)
        rx = cam[..., 0] / safe_z
        ry = cam[..., 1] / safe_z
        umin = K[0, 0] * rx.min(axis=1) + K[0, 2]
        umax = K[0, 0] * rx.max(axis=1) + K[0, 2]
        vmin = K[1, 1] * ry.min(axis=1) + K[1, 2]
        vmax = K[1, 1] * ry.max(axis=1) + K[1, 2]
        return umin, umax, vmin, vmax, front, (~front) & (zmax > NEAR_M)

    def _block_points(self, data: _SplatData, blocks: np.ndarray):
        """Morton positions (torch int64) of the points in the given blocks."""
        import torch

        n = data.xyz.shape[1]
        idx = (blocks[:, None] * SPLAT_BLOCK + np.arange(SPLAT_BLOCK)[None, :]).reshape(-1)
        return torch.from_numpy(idx[idx < n]).to(self.device)

    def _cull(self, data: _SplatData, K: np.ndarray, T: np.ndarray, boxes) -> Any:
        """Morton positions of the points in blocks whose projection may reach a box (grown by k/2 + 1 px)."""
        bounds = self._block_bounds(data, K, T)
        if bounds is None or not boxes:
            return self._block_points(data, np.zeros(0, np.int64))
        umin, umax, vmin, vmax, front, straddle = bounds
        g = self.point_size / 2.0 + 1.0
        bx = np.asarray(boxes, dtype=np.float64)  # (j, 4): x0, x1, y0, y1
        hit = (
            (umax[:, None] >= bx[:, 0] - g)
            & (umin[:, None] <= bx[:, 1] + g)
            & (vmax[:, None] >= bx[:, 2] - g)
            & (vmin[:, None] <= bx[:, 3] + g)
        ).any(axis=1)
        return self._block_points(data, np.flatnonzero((front & hit) | straddle))


# ---------------------------------------------------------------- OSMesa / pyrender


def _import_pyrender():
    """pyrender for OSMesa via :mod:`metrics.gl`; refuses a platform that would multisample."""
    platform = os.environ.get("PYOPENGL_PLATFORM")
    if platform is None and "OpenGL" in sys.modules:
        raise RuntimeError(
            "the osmesa renderer needs PYOPENGL_PLATFORM=osmesa set before OpenGL is imported; "
            "OpenGL was already imported without it (set it in the environment)"
        )
    if platform not in (None, "osmesa"):
        raise RuntimeError(
            f"the osmesa renderer needs PYOPENGL_PLATFORM=osmesa; found {platform!r} "
            "(other platforms draw through pyrender's 4x multisample buffer)"
        )
    from metrics.gl import import_pyrender

    try:
        return import_pyrender()
    except ImportError as exc:
        raise RuntimeError(str(exc)) from None


def _offscreen(width: int, height: int):
    """pyrender and the process's shared OffscreenRenderer (:func:`metrics.gl.offscreen_renderer`) at this size.

    pyrender's OSMesa platform has no framebuffer objects, so a size change makes
    ``OffscreenRenderer.render`` delete and recreate the GL context; meshes are freed
    with it and uploaded again on their next draw.
    """
    pyrender = _import_pyrender()
    from metrics.gl import offscreen_renderer

    return pyrender, offscreen_renderer(width, height)


def osmesa_sample_buffers() -> int:
    """``GL_SAMPLE_BUFFERS`` of the shared OSMesa context (0: no multisampling)."""
    _, r = _offscreen(8, 8)
    from OpenGL import GL

    r._platform.make_current()
    return int(GL.glGetIntegerv(GL.GL_SAMPLE_BUFFERS))


class OsmesaRenderer(Renderer):
    """pyrender + OSMesa reference renderer (see the module docstring)."""

    name = "osmesa"

    def _mesh(self, pyrender, cloud: PreparedCloud):
        """The cloud's pyrender point mesh, built once per process (pyrender re-uploads it as needed)."""
        cached = cloud.cache.get("osmesa")
        if cached is None or cached[0] != os.getpid():
            cached = (
                os.getpid(),
                pyrender.Mesh.from_points(cloud.points.astype(np.float32), colors=cloud.colors),
            )
            cloud.cache["osmesa"] = cached
        return cached[1]

    def _render(self, cloud: PreparedCloud, K: np.ndarray, T: np.ndarray, w: int, h: int) -> Render:
        empty = Render(np.zeros((h, w, 3), np.uint8), np.zeros((h, w), np.float32))
        if len(cloud) == 0:
            return empty
        # Near and far planes from the cloud's bounding sphere: tight planes keep the
        # 24-bit depth buffer precise (relative error ~ 6e-8 z / znear).
        Tcw = invert(T)
        if "bbox" not in cloud.cache:
            cloud.cache["bbox"] = (cloud.points.min(axis=0), cloud.points.max(axis=0))
        lo, hi = cloud.cache["bbox"]
        centre = (lo + hi) / 2.0
        radius = float(np.linalg.norm(hi - lo) / 2.0)
        zc = float((Tcw[:3, :3] @ centre + Tcw[:3, 3])[2])
        if zc + radius <= NEAR_M:
            return empty
        znear = max(zc - radius, NEAR_M) * 0.999
        zfar = (zc + radius) * 1.001 + 1e-6
        pyrender, r = _offscreen(w, h)
        r.point_size = float(self.point_size)
        scene = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 0.0], ambient_light=[1.0, 1.0, 1.0])
        scene.add(self._mesh(pyrender, cloud))
        camera = pyrender.IntrinsicsCamera(
            fx=K[0, 0],
            fy=K[1, 1],
            cx=K[0, 2] + 0.5 + OSMESA_SUBPIXEL_SHIFT_PX,  # pyrender puts pixel centres at +0.5
            cy=K[1, 2] + 0.5 - OSMESA_SUBPIXEL_SHIFT_PX,
            znear=znear,
            zfar=zfar,
        )
        scene.add(camera, pose=T @ np.diag([1.0, -1.0, -1.0, 1.0]))  # OpenCV -> GL camera axes
        rgb, depth = r.render(scene, flags=pyrender.RenderFlags.FLAT)
        rgb = np.ascontiguousarray(rgb[..., :3])
        depth = np.ascontiguousarray(depth, dtype=np.float32)
        rgb[depth == 0] = 0
        return Render(rgb, depth)


# ---------------------------------------------------------------- factory


def get_renderer(name: str, *, point_size: int = 1, device: str = "cpu") -> Renderer:
    """A renderer by name: ``"osmesa"``, ``"splat"`` or ``"numpy"`` (see :data:`RENDERERS`).

    ``point_size`` is the side of each point's square in pixels (same meaning for every
    back end); ``device`` is a torch device and applies to ``splat`` only.
    """
    if name not in RENDERERS:
        raise ValueError(f"unknown renderer {name!r}; valid names: {', '.join(RENDERERS)}")
    if name == "splat":
        return SplatRenderer(point_size, device=device)
    if str(device) != "cpu":
        raise ValueError(f"device={device!r} applies to the splat renderer only; {name!r} runs on the CPU")
    if name == "osmesa":
        return OsmesaRenderer(point_size)
    return NumpyRenderer(point_size)


def renderer_names() -> Sequence[str]:
    """The valid renderer names."""
    return RENDERERS
