"""Seed-mask IoU shift search: a lateral correction of an edge's prior relative pose.

The seed points of two neighbouring frames are placed in the world with their prior (arm-kinematics)
poses, projected into a virtual camera at the average of the two poses and splatted into binary seed
masks; the integer pixel shift that maximises the masks' IoU (:func:`mask_shift`, one FFT
cross-correlation) becomes a correction of frame j's prior: a translation parallel to the virtual
image plane at the seeds' median depth (:func:`shift_search`).  It brings the prior within reach of
the landmark matching's translation vote (one seed radius across the optical axis).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy import fft as sfft
from scipy import ndimage

from reconstruct import camera as cam
from reconstruct.check import InputError
from reconstruct.register.config import RegisterConfig
from reconstruct.register.frames import RegFrame


class MaskShift(NamedTuple):
    """Best integer shift of mask a onto mask b: ``a[v, u]`` moves to ``(v + dv, u + du)``."""

    du: int
    dv: int
    iou_before: float
    iou_after: float


def mask_shift(mask_a: np.ndarray, mask_b: np.ndarray, radius: int) -> MaskShift:
    """The integer shift within ``|du|, |dv| <= radius`` that maximises IoU(shift(a), b).

    mask_a, mask_b : (h, w) bool of one size.  Pixels shifted outside the
    array are not lost: the IoU is that of the two masks on an unbounded
    plane, ``I / (|a| + |b| - I)``, with the intersections I(du, dv) for all
    shifts from one FFT cross-correlation (zero-padded by ``radius``, so
    exact).  Ties go to the shift nearest zero, then the first in row-major
    order of (dv, du).
    """
    a = np.asarray(mask_a, dtype=bool)
    b = np.asarray(mask_b, dtype=bool)
    if a.shape != b.shape or a.ndim != 2:
        raise InputError(f"mask_a and mask_b must be 2-D of one shape; got {a.shape} and {b.shape}")
    radius = int(radius)
    if radius < 0:
        raise InputError(f"radius must be >= 0; got {radius}")
    na, nb = int(a.sum()), int(b.sum())
    if na == 0 or nb == 0:
        return MaskShift(0, 0, 0.0, 0.0)
    h, w = a.shape
    H = sfft.next_fast_len(h + radius, real=True)
    W = sfft.next_fast_len(w + radius, real=True)
    A = sfft.rfft2(a.astype(np.float64), s=(H, W))
    B = sfft.rfft2(b.astype(np.float64), s=(H, W))
    corr = sfft.irfft2(np.conj(A) * B, s=(H, W))  # corr[dv, du] = sum_x a(x - d) b(x)
    d = np.arange(-radius, radius + 1)
    inter = np.rint(corr[np.ix_(d % H, d % W)])
    iou = inter / (na + nb - inter)
    dist = np.add.outer(d**2, d**2)
    best = np.lexsort((dist.ravel(), -iou.ravel()))[0]
    dv, du = np.unravel_index(best, iou.shape)
    return MaskShift(int(d[du]), int(d[dv]), float(iou[radius, radius]), float(iou[dv, du]))


class ShiftResult(NamedTuple):
    """Outcome of :func:`shift_search` for the edge (i, j).

    du, dv : int, best shift of frame i's mask onto frame j's, in pixels of the virtual camera
        (frame i's K scaled by 1 / s, see :func:`shift_search`).
    iou_before, iou_after : float, IoU of the two masks at zero and at the best shift.
    T_correction : (4, 4) world-frame translation to left-multiply onto frame j's prior
        (``T_j_refined = T_correction @ T_j``) that cancels the shift.
    radius_px : int, the search radius used.
    depth_m : float, median depth of the seed points in the virtual camera.
    pixel_m : float, size of a virtual-camera pixel at ``depth_m``, metres.
    """

    du: int
    dv: int
    iou_before: float
    iou_after: float
    T_correction: np.ndarray
    radius_px: int
    depth_m: float
    pixel_m: float


def splat_mask(
    points_world: np.ndarray,
    K: np.ndarray,
    T_world_cam: np.ndarray,
    origin: tuple[int, int],
    shape: tuple[int, int],
) -> np.ndarray:
    """(h, w) bool mask of the pixels hit by world points in camera ``T_world_cam``.

    The mask covers image pixels ``[origin[0], origin[0] + h) x [origin[1], origin[1] + w)``
    (rows, cols); a point lands in pixel ``(round(v), round(u))``.
    """
    uv, _ = cam.project_world(points_world, K, T_world_cam)
    uv = uv[np.isfinite(uv).all(axis=1)]
    col = np.rint(uv[:, 0]).astype(np.int64) - origin[1]
    row = np.rint(uv[:, 1]).astype(np.int64) - origin[0]
    ok = (row >= 0) & (row < shape[0]) & (col >= 0) & (col < shape[1])
    out = np.zeros(shape, dtype=bool)
    out[row[ok], col[ok]] = True
    return out


def shift_search(frame_i: RegFrame, frame_j: RegFrame, config: RegisterConfig | None = None) -> ShiftResult:
    """Refine the prior relative pose of two neighbouring frames by maximising seed-mask IoU.

    Each frame's seed points (score >= ``config.min_confidence``, from its own
    depth) are moved into the world with its prior pose and projected into a
    virtual camera at the average of the two prior poses, splatted into a
    binary mask and closed (``shift_close_px``).  The virtual camera is frame
    i's K scaled by ``1 / s`` so that a pixel spans ``shift_pixel_factor``
    seed radii at the seeds' median depth (s >= 1: never finer than frame
    i's own pixels); its raster covers frame i's image plus the search
    radius.  :func:`mask_shift` finds the integer shift (du, dv) of frame i's
    mask that best overlaps frame j's within the search radius.

    Correction (documented choice): the shift is read as a translation of
    frame j's camera parallel to the virtual image plane at the seeds'
    median depth z: j's content sits ``delta = R_v @ (du z / fx', dv z / fy', 0)``
    off in the world (fx', fy' of the virtual camera), so ``T_correction``
    translates frame j's pose by ``-delta``.  Depth errors (along the virtual
    optical axis) and rotations are left to the pairwise step.
    """
    config = RegisterConfig() if config is None else config
    view = _virtual_view(frame_i, frame_j, config)
    if view is None:
        return ShiftResult(0, 0, 0.0, 0.0, np.eye(4), 0, float("nan"), float("nan"))
    z_med, Kv, radius = view.depth_m, view.K, view.radius_px
    pixel_m = z_med / Kv[0, 0]
    masks = _seed_masks(view, frame_i, config)
    if masks is None:
        return ShiftResult(0, 0, 0.0, 0.0, np.eye(4), int(radius), z_med, pixel_m)
    ms = mask_shift(masks[0], masks[1], radius)
    # (du z) / fx', not du (z / fx'): another order of the operations may round differently.
    delta_cam = np.array([ms.du * z_med / Kv[0, 0], ms.dv * z_med / Kv[1, 1], 0.0])
    delta_world = view.T_world_cam[:3, :3] @ delta_cam
    return ShiftResult(
        ms.du,
        ms.dv,
        ms.iou_before,
        ms.iou_after,
        cam.rigid(None, -delta_world),
        int(radius),
        z_med,
        pixel_m,
    )


class _VirtualView(NamedTuple):
    """The shift search's virtual camera over one edge (:func:`_virtual_view`).

    T_world_cam : (4, 4) the average of the two prior poses.  K : (3, 3) frame i's K scaled by 1 / scale.
    scale : float >= 1.  depth_m : median depth of the seed points in it, metres.  radius_px : int,
    search radius in its pixels.  points : the two frames' seed points in the world, (m_i, 3), (m_j, 3).
    """

    T_world_cam: np.ndarray
    K: np.ndarray
    scale: float
    depth_m: float
    radius_px: int
    points: tuple[np.ndarray, np.ndarray]


def _virtual_view(frame_i: RegFrame, frame_j: RegFrame, config: RegisterConfig) -> _VirtualView | None:
    """The virtual camera of :func:`shift_search`; None when either frame has no seed point in front of it."""
    seeds_i = frame_i.seed_points(config.min_confidence)
    seeds_j = frame_j.seed_points(config.min_confidence)
    T_v = cam.average_pose(frame_i.T_prior, frame_j.T_prior)
    Pi = cam.transform(frame_i.T_prior, seeds_i)
    Pj = cam.transform(frame_j.T_prior, seeds_j)
    K = frame_i.K
    _, z_i = cam.project_world(Pi, K, T_v)
    _, z_j = cam.project_world(Pj, K, T_v)
    z = np.concatenate([z_i, z_j])
    z = z[z > 0]
    if not (z_i > 0).any() or not (z_j > 0).any():
        return None
    z_med = float(np.median(z))
    f = 0.5 * (K[0, 0] + K[1, 1])
    s = max(1.0, config.shift_pixel_factor * config.seed_radius_m * f / z_med)
    Kv = K.copy()
    Kv[:2] /= s
    radius = config.shift_radius_px
    if radius is None:
        radius = int(math.ceil(config.shift_radius_factor * config.prior_error_m * (f / s) / z_med))
    return _VirtualView(T_v, Kv, s, z_med, radius, (Pi, Pj))


def _seed_masks(view: _VirtualView, frame_i: RegFrame, config: RegisterConfig) -> list[np.ndarray] | None:
    """The two frames' seed masks in the virtual camera, cropped to their bounding box and closed.

    The raster covers frame i's image (scaled) plus the search radius and the closing; None when no
    seed point lands in it.
    """
    s = view.scale
    pad = view.radius_px + config.shift_close_px + 1
    origin = (-pad, -pad)
    shape = (int(math.ceil(frame_i.height / s)) + 2 * pad, int(math.ceil(frame_i.width / s)) + 2 * pad)
    masks = [splat_mask(P, view.K, view.T_world_cam, origin, shape) for P in view.points]
    rows, cols = np.nonzero(masks[0] | masks[1])
    if len(rows) == 0:
        return None
    m = config.shift_close_px + 1  # crop to the masks' bounding box (FFT cost), keeping room for the closing
    r0, r1 = max(rows.min() - m, 0), rows.max() + m + 1
    c0, c1 = max(cols.min() - m, 0), cols.max() + m + 1
    masks = [mk[r0:r1, c0:c1] for mk in masks]
    if config.shift_close_px > 0:
        masks = [
            ndimage.binary_closing(mk, structure=np.ones((3, 3), bool), iterations=config.shift_close_px)
            for mk in masks
        ]
    return masks
