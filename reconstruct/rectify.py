"""Stereo rectification, and the checks of a stereo pair against its calibration.

:func:`rectify_pair` warps a pair of a general rig (any relative rotation,
different camera matrices) so that epipolar lines are image rows, with
OpenCV's ``stereoRectify`` (zero-disparity principal points, only valid
pixels); a rig that is already rectified (:func:`is_rectified`) is left as
it is.  Points triangulated from the rectified pair are mapped back to the
original left camera frame with ``Rectified.R_orig_rect``.  The checks
(:func:`check_pair`, :func:`check_calib_size`, :func:`check_baseline`) are
shared by the stereo stage.
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np

from reconstruct.check import InputError
from reconstruct.io import Calibration

RECTIFIED_TOL = 1e-9
"""A calibration counts as rectified when ``K_left == K_right``, ``R == I`` and
the translation is ``(b, 0, 0)``, each within this tolerance (relative for K)."""


def check_baseline(calib: Calibration) -> float:
    """The rig's baseline, metres; a zero one (a monocular or degenerate rig) is an :class:`InputError`."""
    b = calib.baseline
    if not b > 1e-9:
        raise InputError(f"calibration has a zero baseline ({b} m); stereo depth needs two distinct cameras")
    return b


def fx_baseline(calib: Calibration) -> float:
    """``fx * b`` (pixels x metres) of the rectified rig: disparity is ``fx * b / z``."""
    check_baseline(calib)
    rc = rectified_calibration(calib)
    return float(rc.K_left[0, 0]) * rc.baseline


# ------------------------------------------------------------------ inputs


def check_pair(left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Check a stereo pair: uint8, (h, w) gray or (h, w, 3) RGB, one shape.

    Returns both C-contiguous, (h, w, 1) images as (h, w).
    """
    left = np.asarray(left)
    right = np.asarray(right)
    for name, img in (("left", left), ("right", right)):
        if img.dtype != np.uint8:
            raise InputError(f"{name} image must be uint8 (8-bit RGB or gray); got dtype {img.dtype}")
        if not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] in (1, 3))):
            raise InputError(f"{name} image must be (h, w) gray or (h, w, 3) RGB; got shape {img.shape}")
    if left.shape != right.shape:
        raise InputError(f"left and right images differ in shape: left {left.shape}, right {right.shape}")
    if left.ndim == 3 and left.shape[2] == 1:
        left, right = left[..., 0], right[..., 0]
    return np.ascontiguousarray(left), np.ascontiguousarray(right)


def check_calib_size(shape: tuple[int, ...], calib: Calibration, what: str) -> None:
    """Refuse an array whose first two dimensions ``shape[:2]`` are not the calibration's (h, w)."""
    if tuple(shape[:2]) != (calib.height, calib.width):
        raise InputError(
            f"{what} is {shape[1]}x{shape[0]} (w x h) but the calibration is {calib.width}x{calib.height}"
        )


# ------------------------------------------------------------------ rectification


class Rectified(NamedTuple):
    """A rectified stereo pair and how its left frame relates to the original one."""

    left: np.ndarray
    """(h, w[, 3]) uint8 rectified left image."""
    right: np.ndarray
    """(h, w[, 3]) uint8 rectified right image."""
    calib: Calibration
    """Rectified calibration: ``K_left == K_right``, ``T_left_right`` a pure x translation."""
    R_orig_rect: np.ndarray
    """(3, 3) float64 rotation from the rectified left camera frame to the original
    one: ``X_orig = R_orig_rect @ X_rect`` (identity when nothing was done)."""
    map_left: tuple[np.ndarray, np.ndarray] | None
    """``cv2.remap`` maps (x, y) of the left image (float32 (h, w) each), None when nothing was done."""


def is_rectified(calib: Calibration, tol: float = RECTIFIED_TOL) -> bool:
    """Whether ``K_left == K_right`` and the right camera is at ``(b, 0, 0)``, b > 0, unrotated."""
    Kl, Kr = np.asarray(calib.K_left), np.asarray(calib.K_right)
    T = np.asarray(calib.T_left_right)
    same_k = np.allclose(Kl, Kr, rtol=tol, atol=tol * float(np.abs(Kl).max()))
    no_rot = np.allclose(T[:3, :3], np.eye(3), atol=tol)
    b = float(T[0, 3])
    x_only = b > 0 and np.allclose(T[1:3, 3], 0.0, atol=tol * max(abs(b), 1e-12))
    return bool(same_k and no_rot and x_only)


class RectifyGeometry(NamedTuple):
    """The rectified calibration and ``cv2.stereoRectify``'s rotations R1, R2 and projections P1, P2."""

    calib: Calibration
    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray


def rectify_geometry(calib: Calibration) -> RectifyGeometry:
    """``cv2.stereoRectify`` of a non-rectified rig: rectified calibration and OpenCV's R1, R2, P1, P2."""
    check_baseline(calib)
    size = (int(calib.width), int(calib.height))
    T_rl = np.linalg.inv(np.asarray(calib.T_left_right, dtype=np.float64))  # X_right = R X_left + t
    Kl = np.asarray(calib.K_left, dtype=np.float64)
    Kr = np.asarray(calib.K_right, dtype=np.float64)
    R1, R2, P1, P2, _Q, _roi1, _roi2 = cv2.stereoRectify(
        Kl,
        np.zeros(5),
        Kr,
        np.zeros(5),
        size,
        T_rl[:3, :3],
        T_rl[:3, 3].reshape(3, 1),
        flags=cv2.CALIB_ZERO_DISPARITY,
        alpha=0,
    )
    if abs(P2[1, 3]) > abs(P2[0, 3]):
        raise InputError(
            "rectify_pair: the rig is vertical (baseline mostly along y); only horizontal rigs are supported"
        )
    if P2[0, 3] >= 0:
        raise InputError(
            "rectify_pair: the right camera is left of the left camera (baseline along -x); "
            "swap the images and invert T_left_right"
        )
    K_new = np.asarray(P1[:3, :3], dtype=np.float64).copy()
    T_new = np.eye(4)
    T_new[0, 3] = -float(P2[0, 3]) / float(P2[0, 0])
    calib_r = Calibration(
        width=calib.width, height=calib.height, K_left=K_new, K_right=K_new.copy(), T_left_right=T_new
    )
    return RectifyGeometry(calib_r, R1, R2, P1, P2)


def rectified_calibration(calib: Calibration) -> Calibration:
    """The calibration of the rectified pair that :func:`rectify_pair` makes (``calib`` when rectified)."""
    return calib if is_rectified(calib) else rectify_geometry(calib).calib


def rectify_pair(left: np.ndarray, right: np.ndarray, calib: Calibration) -> Rectified:
    """Rectify a stereo pair (no-op when the calibration is already rectified).

    Uses ``cv2.stereoRectify`` (zero-disparity principal points, ``alpha=0``:
    only valid pixels) and ``cv2.initUndistortRectifyMap`` with no lens
    distortion (dataset images are undistorted).  Points triangulated from
    the rectified pair are in the *rectified* left camera frame; map them to
    the original left camera frame with ``X = R_orig_rect @ X_rect``
    (:func:`reconstruct.frames.frame_cloud` does this).

    left, right : (h, w[, 3]) uint8 images of the calibration's size.
    Returns a :class:`Rectified`.
    """
    left, right = check_pair(left, right)
    check_calib_size(left.shape, calib, "left image")
    check_baseline(calib)
    if is_rectified(calib):
        return Rectified(left, right, calib, np.eye(3), None)
    geo = rectify_geometry(calib)
    size = (int(calib.width), int(calib.height))
    m1l, m2l = cv2.initUndistortRectifyMap(
        np.asarray(calib.K_left, dtype=np.float64), np.zeros(5), geo.R1, geo.P1, size, cv2.CV_32FC1
    )
    m1r, m2r = cv2.initUndistortRectifyMap(
        np.asarray(calib.K_right, dtype=np.float64), np.zeros(5), geo.R2, geo.P2, size, cv2.CV_32FC1
    )
    lr = cv2.remap(left, m1l, m2l, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    rr = cv2.remap(right, m1r, m2r, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return Rectified(lr, rr, geo.calib, np.asarray(geo.R1, dtype=np.float64).T, (m1l, m2l))
