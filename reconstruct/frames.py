"""TODO: module docstring."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from reconstruct import camera as cam
from reconstruct.check import InputError
from reconstruct.io import Calibration, atomic_path
from reconstruct.io.depth import load_disparity
from reconstruct.rectify import _check_calib_size, _check_pair, rectify_pair
from reconstruct.stereo import StereoConfig, _bright, _disparity_in_roi, depth_from_disparity, disparity_range

# ------------------------------------------------------------------ clouds


@dataclass(frozen=True)
class FrameCloud:
    """The point cloud of one stereo frame, in that frame's left camera frame.

    Attributes
    ----------
    points : (n, 3) float32, left camera frame (OpenCV), metres.
    colors : (n, 3) uint8 RGB from the left image.
    pixels : (n, 2) int64 ``(row, col)`` of each point in the (original) left image.
    frame : int, index of the frame in its panicle.
    instance : (n,) int32 seed instance id of the pixel (0 = not a seed).
    score : (n,) float32 confidence of that instance in [0, 1] (0 for non-seed points).
    """

    points: np.ndarray
    colors: np.ndarray
    pixels: np.ndarray
    frame: int
    instance: np.ndarray
    score: np.ndarray

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @property
    def seed(self) -> np.ndarray:
        """(n,) bool, points on a seed instance."""
        return self.instance > 0


def frame_cloud(
    left: np.ndarray,
    right: np.ndarray,
    calib: Calibration,
    *,
    frame_index: int,
    mask: np.ndarray | None = None,
    scores: dict[int, float] | None = None,
    config: StereoConfig | None = None,
    disparity: np.ndarray | None = None,
    frame_id: str | None = None,
) -> FrameCloud:
    """Triangulate one stereo pair into a labelled point cloud.

    Parameters
    ----------
    left, right : (h, w, 3) RGB or (h, w) gray uint8, the calibration's size.
    calib : the rig; a non-rectified one is rectified first (:func:`rectify_pair`)
        and the points are mapped back to the original left camera frame.
    frame_index : stored in :attr:`FrameCloud.frame`.
    mask : (h, w) int seed instance ids of the left image (0 = background), or None (no seeds).
    scores : instance id -> confidence in [0, 1]; None gives every instance 1.0.
        Every id in ``mask`` needs a score.
    config : :class:`StereoConfig` (defaults: SGBM, [0, 128) px).
    disparity : (h, w) float disparity of the (rectified) left image, pixels
        (NaN or <= 0 invalid); skips the back end when given.
    frame_id : file stem for ``backend="precomputed"`` (``<disparity_dir>/<frame_id>.npy``).

    Returns
    -------
    :class:`FrameCloud` of the valid pixels (finite disparity, depth within
    ``[min_depth_m, max_depth_m]``, left intensity >= ``min_intensity``), on
    a ``stride`` grid.
    """
    config = config or StereoConfig()
    left, right = _check_pair(left, right)
    _check_calib_size(left.shape, calib, "left image")
    h, w = left.shape[:2]
    if scores is not None and mask is None:
        raise InputError("frame_cloud got scores but no mask; scores are per instance id of the mask")
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != (h, w):
            raise InputError(f"mask is {mask.shape}, the left image is {(h, w)}")
        if not np.issubdtype(mask.dtype, np.integer):
            raise InputError(f"mask must hold integer instance ids; got dtype {mask.dtype}")
        if mask.size and mask.min() < 0:
            raise InputError("mask holds negative instance ids; 0 is background, seeds are >= 1")
    rect = rectify_pair(left, right, calib)
    rcal = rect.calib
    bright = _bright(rect.left, config.min_intensity) if config.min_intensity > 0 else None
    max_depth = config.max_depth_m
    if config.depth_range_m is not None:
        lo, n = disparity_range(rcal, *config.depth_range_m)
        if max_depth is None:
            max_depth = float(config.depth_range_m[1])
        config = replace(config, min_disparity=lo, num_disparities=n, depth_range_m=None)

    if disparity is not None:
        disp = np.asarray(disparity, dtype=np.float32)
        if disp.shape != (h, w):
            raise InputError(f"disparity is {disp.shape}, the left image is {(h, w)}")
        disp = disp.copy()
        with np.errstate(invalid="ignore"):
            disp[~np.isfinite(disp) | (disp <= 0)] = np.nan
    elif config.backend == "precomputed":
        if frame_id is None:
            raise InputError(
                "frame_cloud with backend='precomputed' needs frame_id (the <frame_id>.npy file stem) or disparity"
            )
        disp = load_disparity(config.disparity_dir, frame_id, (h, w))
    else:
        disp = _disparity_in_roi(rect.left, rect.right, config, bright)

    z = depth_from_disparity(disp, rcal)
    keep = np.isfinite(z) & (z >= config.min_depth_m)
    if max_depth is not None:
        keep &= z <= max_depth
    if bright is not None:
        keep &= bright
    if config.stride > 1:
        grid = np.zeros_like(keep)
        grid[:: config.stride, :: config.stride] = True
        keep &= grid
    rows, cols = np.nonzero(keep)
    zz = z[rows, cols].astype(np.float64)
    K = np.asarray(rcal.K_left, dtype=np.float64)
    x = (cols - K[0, 2]) / K[0, 0] * zz
    y = (rows - K[1, 2]) / K[1, 1] * zz
    pts = np.stack([x, y, zz], axis=1)
    colors = rect.left[rows, cols]
    if colors.ndim == 1:
        colors = np.repeat(colors[:, None], 3, axis=1)

    if rect.map_left is None:
        pix = np.stack([rows, cols], axis=1).astype(np.int64)
    else:
        pts = pts @ rect.R_orig_rect.T
        K0 = np.asarray(calib.K_left, dtype=np.float64)
        u = K0[0, 0] * pts[:, 0] / pts[:, 2] + K0[0, 1] * pts[:, 1] / pts[:, 2] + K0[0, 2]
        v = K0[1, 1] * pts[:, 1] / pts[:, 2] + K0[1, 2]
        pc = np.rint(u).astype(np.int64)
        pr = np.rint(v).astype(np.int64)
        inside = (pc >= 0) & (pc < w) & (pr >= 0) & (pr < h)
        pts, colors, pr, pc = pts[inside], colors[inside], pr[inside], pc[inside]
        pix = np.stack([pr, pc], axis=1)

    if mask is None:
        inst = np.zeros(len(pts), dtype=np.int32)
        score = np.zeros(len(pts), dtype=np.float32)
    else:
        inst = mask[pix[:, 0], pix[:, 1]].astype(np.int32)
        ids = np.unique(mask)
        ids = ids[ids != 0]
        table = _score_table(ids, scores)
        score = np.zeros(len(pts), dtype=np.float32)
        on = inst > 0
        score[on] = table[np.searchsorted(ids, inst[on])]
    return FrameCloud(
        points=pts.astype(np.float32),
        colors=np.ascontiguousarray(colors, dtype=np.uint8),
        pixels=pix,
        frame=int(frame_index),
        instance=inst,
        score=score,
    )


def _score_table(ids: np.ndarray, scores: dict[int, float] | None) -> np.ndarray:
    """(len(ids),) float32 score per sorted instance id."""
    if scores is None:
        return np.ones(len(ids), dtype=np.float32)
    missing = [int(i) for i in ids if int(i) not in scores]
    if missing:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        raise InputError(f"scores has no confidence for mask instance {missing[0]}{more}")
    vals = np.array([float(scores[int(i)]) for i in ids], dtype=np.float32)
    bad = ~((vals >= 0) & (vals <= 1))
    if bad.any():
        raise InputError(f"score of instance {int(ids[bad][0])} is {vals[bad][0]}, outside [0, 1]")
    return vals


# ------------------------------------------------------------------ per-frame clouds


def _save_frame(path: Path, fc: FrameCloud) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(
                fh,
                points=fc.points,
                colors=fc.colors,
                pixels=fc.pixels,
                frame=np.int64(fc.frame),
                instance=fc.instance,
                score=fc.score,
            )


def _load_frame(path: Path) -> FrameCloud:
    with np.load(path) as z:
        return FrameCloud(
            points=z["points"],
            colors=z["colors"],
            pixels=z["pixels"],
            frame=int(z["frame"]),
            instance=z["instance"],
            score=z["score"],
        )


def depth_frame_cloud(
    left: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    *,
    frame_index: int,
    mask: np.ndarray | None = None,
    scores: dict[int, float] | None = None,
) -> FrameCloud:
    """A :class:`FrameCloud` from a depth map of the left image (no stereo)."""
    pts, pix = cam.backproject_depth(depth, K)
    r, c = pix[:, 0], pix[:, 1]
    inst = mask[r, c].astype(np.int32) if mask is not None else np.zeros(len(pts), np.int32)
    table = scores or {}
    score = np.array(
        [table.get(int(i), 1.0 if scores is None else 0.0) if i else 0.0 for i in inst], dtype=np.float32
    )
    colors = left[r, c] if left.ndim == 3 else np.repeat(left[r, c][:, None], 3, axis=1)
    return FrameCloud(
        points=pts.astype(np.float32),
        colors=colors.astype(np.uint8),
        pixels=pix.astype(np.int64),
        frame=int(frame_index),
        instance=inst,
        score=score,
    )
