"""The renderer interface and the rasterisation contract every back end keeps.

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
  point rasterisation does (``tests/metrics/test_render.py`` checks it on llvmpipe).
* Nearest depth wins; equal depths go to the lower point index.
* The depth image holds the camera z (metres, float32) of the winning point,
  0 where no point landed; the RGB image is the winner's colour, black where empty.

A cloud can be validated and converted once with :func:`prepare_cloud`; every
``render*`` method accepts either ``(points, colors)`` arrays or a
:class:`PreparedCloud` (with ``colors=None``), and back ends cache their
device copies on it.  A back end subclasses :class:`Renderer` and implements
``_render`` (one full view); it may override ``_render_patches`` to compute
only the windows of :meth:`Renderer.render_patches`.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from reconstruct.camera import invert
from reconstruct.check import (
    InputError,
    check_camera,
    check_colors,
    check_labels,
    check_points,
    check_windows,
    shape_text,
)

NEAR_M = 1e-3
"""Points at camera depth ``z <= NEAR_M`` metres are not drawn (the GL near plane never goes closer)."""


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
    labels : None, (n,) int64 (one label per point: its source frame index) or (n, w) int64
        bit words (a set of labels per point, e.g. the frames of a structure-from-motion track:
        label ``j`` is bit ``j % 64`` of word ``j // 64``, :func:`label_words`);
        ``exclude_label`` leaves the points that carry a label out of a render
        (leave-one-view-out scores; :func:`has_label`).
    viewpoints : (n, 3) float64 or None, world position (metres) from which each point was seen
        (its source camera's centre); back ends that give points an orientation (``surfel``)
        turn each point's surface towards it.  None: no orientation is known.
    cache : per-back-end derived data (device tensors, GL meshes); managed by the renderers.
    """

    points: np.ndarray
    colors: np.ndarray
    labels: np.ndarray | None = None
    viewpoints: np.ndarray | None = None
    cache: dict = field(default_factory=dict, repr=False)

    def __len__(self) -> int:
        return int(self.points.shape[0])


def label_words(offsets: Any, labels: Any, n_labels: int) -> np.ndarray:
    """(n, ceil(n_labels / 64)) int64 bit words of per-point label sets given in CSR form.

    Point ``k`` carries ``labels[offsets[k]:offsets[k + 1]]`` (each in ``[0, n_labels)``);
    label ``j`` is bit ``j % 64`` of word ``j // 64``.  Bit words keep a set of any size in a
    fixed number of integers, so that the back ends test membership with one shift per point.
    """
    offsets = np.asarray(offsets, dtype=np.int64)
    labels = np.asarray(labels, dtype=np.int64)
    n = offsets.size - 1
    if labels.size and (labels.min() < 0 or labels.max() >= n_labels):
        raise InputError(f"labels must lie in [0, {n_labels}); got range [{labels.min()}, {labels.max()}]")
    words = np.zeros((n, max(1, -(-n_labels // 64))), dtype=np.uint64)
    point = np.repeat(np.arange(n, dtype=np.int64), np.diff(offsets))
    np.bitwise_or.at(
        words, (point, labels // 64), np.left_shift(np.uint64(1), (labels % 64).astype(np.uint64))
    )
    return words.view(np.int64)


def has_label(labels: Any, label: int) -> Any:
    """(n,) bool (numpy or torch, as ``labels``): which points carry ``label``.

    ``labels`` (n,): equality; (n, w) bit words (:func:`label_words`): bit ``label % 64`` of word
    ``label // 64`` (an arithmetic shift of a negative word still leaves that bit in bit 0).
    """
    label = int(label)
    if labels.ndim == 1:
        return labels == label
    if label // 64 >= labels.shape[1]:
        return labels[:, 0] != labels[:, 0]  # no point carries a label beyond the words
    return ((labels[:, label // 64] >> (label % 64)) & 1) != 0


def prepare_cloud(points: Any, colors: Any, labels: Any = None, viewpoints: Any = None) -> PreparedCloud:
    """Validate a cloud once: ``points`` (n, 3) float metres, ``colors`` (n, 3), optional integer
    ``labels`` (n,) or bit words (n, w) and optional ``viewpoints`` (n, 3) metres (see
    :class:`PreparedCloud`).

    A :class:`PreparedCloud` passed as ``points`` (with ``colors=None``) is returned as is.
    """
    if isinstance(points, PreparedCloud):
        if colors is not None or labels is not None or viewpoints is not None:
            raise InputError("pass colors=None (and no labels) with a PreparedCloud: it carries its own")
        return points
    pts = check_points(points)
    lab = None if labels is None else _checked_labels(labels, pts.shape[0])
    vp = None
    if viewpoints is not None:
        vp = check_points(viewpoints, what="viewpoints")
        if vp.shape[0] != pts.shape[0]:
            raise InputError(
                f"viewpoints must be (n, 3) = ({pts.shape[0]}, 3), one per point; got {shape_text(vp.shape)}"
            )
    return PreparedCloud(pts, check_colors(colors, pts.shape[0]), lab, vp)


def _checked_labels(labels: Any, n: int) -> np.ndarray:
    """(n,) int64 labels (:func:`~reconstruct.check.check_labels`) or (n, w) int64 bit words as they are."""
    arr = np.asarray(labels)
    if arr.ndim == 2:
        if arr.shape[0] != n or arr.dtype != np.int64 or arr.shape[1] < 1:
            raise InputError(
                f"label bit words must be (n, w) = ({n}, w >= 1) int64; got shape {shape_text(arr.shape)}, "
                f"dtype {arr.dtype}"
            )
        return arr
    return check_labels(labels, n)


def check_exclude_label(cloud: PreparedCloud, label: int | None) -> None:
    """Refuse ``exclude_label`` for a cloud without labels (:class:`InputError`); None is always fine."""
    if label is not None and cloud.labels is None:
        raise InputError(
            "exclude_label needs a cloud prepared with labels (prepare_cloud(points, colors, labels))"
        )


def without_label(cloud: PreparedCloud, label: int | None) -> PreparedCloud:
    """The cloud minus the points labelled ``label`` (a new PreparedCloud; the cloud itself for None).

    ``cloud`` carries labels whenever ``label`` is given: the render methods check it first
    (:func:`check_exclude_label`).
    """
    if label is None:
        return cloud
    keep = ~has_label(cloud.labels, label)
    vp = None if cloud.viewpoints is None else cloud.viewpoints[keep]
    return PreparedCloud(cloud.points[keep], cloud.colors[keep], cloud.labels[keep], vp)


class Renderer:
    """Common interface of the back ends.

    Subclasses implement ``_render`` and may override ``_render_patches``; the public methods
    validate their inputs once and call them.

    Parameters
    ----------
    point_size : int >= 1, side of each point's square in pixels.
    """

    name = "base"

    concurrent_views: bool = False
    """Whether separate instances of this back end may render views of one cloud in separate threads
    at the same time (after :meth:`warm`): true for back ends whose per-cloud data is read-only once
    built; false for OpenGL, whose context belongs to one thread."""

    def __init__(self, point_size: int = 1):
        if isinstance(point_size, bool) or int(point_size) != point_size or point_size < 1:
            raise InputError(f"point_size must be an integer >= 1 (pixels); got {point_size!r}")
        self.point_size = int(point_size)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(point_size={self.point_size})"

    def prepare(self, points: Any, colors: Any) -> PreparedCloud:
        """Validate and convert a cloud once (see :func:`prepare_cloud`)."""
        return prepare_cloud(points, colors)

    def warm(self, cloud: PreparedCloud) -> None:
        """Build this back end's per-cloud data of ``cloud`` now (once per cloud, cached on it), so that
        every later render only reads it.  Here there is none."""

    def threads(self, n: int | None) -> contextlib.AbstractContextManager:
        """A context in which the back end computes on at most ``n`` threads (None: its own setting).

        Only back ends with a thread pool of their own override it (the splat renderer's torch
        intra-op threads); here it changes nothing.  Callers limit threads through the renderer, so
        that they never import a back end's library themselves.
        """
        return contextlib.nullcontext()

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
        :class:`Render` with ``rgb`` (height, width, 3) uint8 and ``depth`` (height, width) float32
        metres, 0 = empty.
        """
        cloud = prepare_cloud(points, colors)
        K, T, w, h = check_camera(K, T_world_cam, width, height)
        check_exclude_label(cloud, exclude_label)
        return self._render_view(cloud, K, T, w, h, exclude_label)

    def render_many(self, points: Any, colors: Any, Ks: Any, Ts: Any, width: int, height: int) -> Render:
        """Render one cloud into m cameras: Ks (m, 3, 3) or one (3, 3), Ts (m, 4, 4).

        Returns a :class:`Render` of stacks: rgb (m, h, w, 3) uint8, depth (m, h, w) float32.
        """
        cloud = prepare_cloud(points, colors)
        Ts = np.asarray(Ts, dtype=np.float64)
        if Ts.ndim != 3 or Ts.shape[1:] != (4, 4):
            raise InputError(f"Ts must be (m, 4, 4) camera-to-world poses; got {shape_text(Ts.shape)}")
        Ks = np.asarray(Ks, dtype=np.float64)
        if Ks.shape == (3, 3):
            Ks = np.broadcast_to(Ks, (Ts.shape[0], 3, 3))
        if Ks.shape != (Ts.shape[0], 3, 3):
            raise InputError(f"Ks must be (3, 3) or ({Ts.shape[0]}, 3, 3); got {shape_text(Ks.shape)}")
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
        check_exclude_label(cloud, exclude_label)
        if len(c) == 0:
            return []
        return self._render_patches(cloud, K, T, w, h, c, hs, exclude_label)

    def _render(self, cloud: PreparedCloud, K: np.ndarray, T: np.ndarray, w: int, h: int) -> Render:
        """One full view of a validated cloud and camera (what a back end implements)."""
        raise NotImplementedError

    def _render_view(
        self, cloud: PreparedCloud, K: np.ndarray, T: np.ndarray, w: int, h: int, exclude_label: int | None
    ) -> Render:
        """One full view, leaving out the points labelled ``exclude_label`` (None: none).

        By default :meth:`_render` of the cloud without those points; a back end whose per-cloud
        data must stay that of the whole cloud overrides it.
        """
        return self._render(without_label(cloud, exclude_label), K, T, w, h)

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
        """Windows of validated inputs (at least one): by default crops of one full :meth:`_render`.

        ``exclude_label`` is None or a label of the cloud's (checked by :meth:`render_patches`).
        """
        full = self._render_view(cloud, K, T, w, h, exclude_label)
        return [crop_window(full, int(x), int(y), int(s)) for (x, y), s in zip(centres, half_sizes)]


def box_is_live(box: tuple[int, int, int, int]) -> bool:
    """Whether a clipped box ``(x0, x1, y0, y1)`` (inclusive) holds at least one pixel."""
    return box[0] <= box[1] and box[2] <= box[3]


def pad_window(win: Render | None, x: int, y: int, s: int, box: tuple[int, int, int, int]) -> Render:
    """The (2s + 1)-square window centred at pixel (x, y), empty outside its clipped ``box``.

    ``win`` is the render of ``box`` (``(x0, x1, y0, y1)``, inclusive); None leaves the whole window
    empty.
    """
    side = 2 * s + 1
    rgb = np.zeros((side, side, 3), np.uint8)
    depth = np.zeros((side, side), np.float32)
    if win is not None:
        x0, _, y0, _ = box
        oy, ox = y0 - (y - s), x0 - (x - s)
        rgb[oy : oy + win.rgb.shape[0], ox : ox + win.rgb.shape[1]] = win.rgb
        depth[oy : oy + win.rgb.shape[0], ox : ox + win.rgb.shape[1]] = win.depth
    return Render(rgb, depth)


def render_windows(
    centres: np.ndarray,
    half_sizes: np.ndarray,
    w: int,
    h: int,
    render_boxes: Callable[[list[tuple[int, int, int, int]]], list[Render]],
) -> list[Render]:
    """The windows of :meth:`Renderer.render_patches` from a back end that renders pixel boxes.

    Each window is clipped to the w x h image (``(x0, x1, y0, y1)``, inclusive); ``render_boxes``
    renders the boxes that hold a pixel, in one call, and each render is padded back to its square
    (:func:`pad_window`), empty outside the image.
    """
    windows = list(zip(centres.tolist(), half_sizes.tolist()))
    boxes = [(max(x - s, 0), min(x + s, w - 1), max(y - s, 0), min(y + s, h - 1)) for (x, y), s in windows]
    live = [b for b in boxes if box_is_live(b)]
    rendered = iter(render_boxes(live) if live else [])
    return [
        pad_window(next(rendered) if box_is_live(box) else None, x, y, s, box)
        for ((x, y), s), box in zip(windows, boxes)
    ]


def crop_image(image: np.ndarray, x: int, y: int, s: int) -> np.ndarray:
    """The (2s + 1, 2s + 1) square of an image centred at pixel (x, y), zero outside the image.

    Parameters
    ----------
    image : (h, w) or (h, w, c) array
        Any dtype; the crop has the same dtype and trailing axes.
    x, y : int
        Column and row of the centre pixel (may lie outside the image).
    s : int >= 0
        Half size: the square spans columns ``x - s .. x + s`` and rows ``y - s .. y + s``.
    """
    h, w = image.shape[:2]
    side = 2 * s + 1
    out = np.zeros((side, side) + image.shape[2:], image.dtype)
    x0, y0 = x - s, y - s
    a0, a1 = max(x0, 0), min(x0 + side, w)
    b0, b1 = max(y0, 0), min(y0 + side, h)
    if a0 < a1 and b0 < b1:
        out[b0 - y0 : b1 - y0, a0 - x0 : a1 - x0] = image[b0:b1, a0:a1]
    return out


def crop_window(full: Render, x: int, y: int, s: int) -> Render:
    """Square window of half size s centred at pixel (x, y) of a render; outside the image = empty.

    Colour and depth are cropped alike (:func:`crop_image`).
    """
    return Render(crop_image(full.rgb, x, y, s), crop_image(full.depth, x, y, s))


def camera_frame(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    """(n, 3) world points into the camera frame of pose T (float64)."""
    Tcw = invert(T)
    return points @ Tcw[:3, :3].T + Tcw[:3, 3]
