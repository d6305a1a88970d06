"""Registration's input: one :class:`RegFrame` per frame, validated by :func:`make_frame`.

A frame is its camera-frame points with their seed instances and confidences, the left camera's K
and image size, and its prior pose (arm kinematics).  :func:`frame_from_depth` builds one from a
depth image and an instance mask of the same camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reconstruct import camera as cam
from reconstruct.check import InputError, check_labels, check_points, check_values, rigidity_error, shape_text
from reconstruct.segment import scores_at

RIGID_PRIOR_TOL = 1e-5
"""Largest :func:`rigidity_error` of a prior pose that :func:`make_frame` accepts."""


@dataclass(frozen=True)
class RegFrame:
    """What registration needs of one frame (build with :func:`make_frame`).

    Attributes
    ----------
    points : (n, 3) float64, metres, in this frame's LEFT camera frame.
    instance : (n,) int64, seed instance id of each point, 0 = not a seed.
    score : (n,) float64, confidence of each point's instance in [0, 1] (ignored where instance is 0).
    K : (3, 3) float64, left camera matrix, pixels.
    width, height : int, image size in pixels.
    T_prior : (4, 4) float64, prior pose T_world_cam (arm kinematics), camera-to-world.
    pixels : (n, 2) int64 ``(row, col)`` of each point in the left image, or None: the rounded
        projections of the points (exact for clouds back-projected from pixel centres).
    """

    points: np.ndarray
    instance: np.ndarray
    score: np.ndarray
    K: np.ndarray
    width: int
    height: int
    T_prior: np.ndarray
    pixels: np.ndarray | None = None

    def seed_points(self, min_confidence: float) -> np.ndarray:
        """(m, 3) camera-frame points of seeds whose score is >= ``min_confidence``."""
        keep = (self.instance > 0) & (self.score >= min_confidence)
        return self.points[keep]


def make_frame(
    points, instance, score, K, width: int, height: int, T_prior, *, pixels=None, name: str = "frame"
) -> RegFrame:
    """Validate and convert one frame's arrays into a :class:`RegFrame`.

    points : (n, 3) finite, metres, left camera frame; instance : (n,) integer seed ids, 0 = not a seed;
    score : (n,) finite confidences; K : (3, 3) with fx, fy > 0; width, height : pixels, > 0;
    T_prior : (4, 4) rigid camera-to-world.  ``pixels`` : optional (n, 2) int ``(row, col)`` of each
    point in the left image (a stereo ``FrameCloud.pixels``); None derives them from the points (see
    :class:`RegFrame`).  ``name`` is used in error messages (e.g. the frame id).  Raises
    :class:`InputError` naming the array, what was expected and what arrived.
    """
    pts = check_points(points, where=name)
    n = len(pts)
    inst = check_labels(instance, n, what="instance", where=name)
    sc = check_values(score, n, what="score", where=name)
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(
            f"{name}: K must be a (3, 3) camera matrix with fx, fy > 0; got shape {shape_text(K.shape)}"
        )
    T = np.asarray(T_prior, dtype=np.float64)
    err = rigidity_error(T)
    if err > RIGID_PRIOR_TOL:
        raise InputError(
            f"{name}: T_prior must be a rigid (4, 4) transform; "
            f"got shape {shape_text(T.shape)}, rigidity error {err:.2g}"
        )
    if int(width) <= 0 or int(height) <= 0:
        raise InputError(f"{name}: width and height must be positive; got {width}, {height}")
    pix = None if pixels is None else _check_pixels(pixels, n, name)
    return RegFrame(pts, inst, sc, K, int(width), int(height), T, pix)


def _check_pixels(pixels, n: int, name: str) -> np.ndarray:
    """``pixels`` as (n, 2) int64 ``(row, col)``; raises :class:`InputError` for another shape or dtype."""
    pix = np.asarray(pixels)
    if pix.shape != (n, 2) or not np.issubdtype(pix.dtype, np.integer):
        raise InputError(
            f"{name}: pixels must be (n, 2) = ({n}, 2) integer (row, col); "
            f"got shape {shape_text(pix.shape)}, dtype {pix.dtype}"
        )
    return pix.astype(np.int64)


def frame_from_depth(
    depth, mask, scores: dict[int, float] | None, K, T_prior, *, name: str = "frame"
) -> RegFrame:
    """A :class:`RegFrame` from a depth image and a seed instance mask of the same camera.

    depth : (h, w) float, z metres, 0 or NaN = no data.  mask : (h, w) int instance ids, 0 = background.
    scores : instance id -> confidence (None: 1.0 for every instance; an instance missing from it scores 0;
    :func:`reconstruct.segment.scores_at`).
    """
    depth = np.asarray(depth)
    mask = np.asarray(mask)
    if depth.ndim != 2 or depth.shape != mask.shape:
        raise InputError(
            f"{name}: depth and mask must be (h, w) images of one size; got {depth.shape} and {mask.shape}"
        )
    pts, px = cam.backproject_depth(depth, np.asarray(K, dtype=np.float64))  # px: (n, 2) (row, col)
    inst = mask[px[:, 0], px[:, 1]].astype(np.int64)
    sc = scores_at(inst, scores)
    return make_frame(pts, inst, sc, K, depth.shape[1], depth.shape[0], T_prior, pixels=px, name=name)
