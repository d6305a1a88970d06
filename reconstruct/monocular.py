"""Dense depth from posed monocular views: each frame matched with its best neighbours as a stereo pair.

A capture without a right camera (a structure-from-motion model of ordinary photos) still has
poses, and two posed views of the same camera make a stereo rig: :func:`pair_calibration` turns
frames i and j into the ``calib.json`` of a rig whose right camera is j seen from i, and the
stereo matcher (rotations of ``cv2.stereoRectify`` from the poses, SGBM, left-right check:
:func:`reconstruct.stereo.compute_disparity`) makes depth from it.  COLMAP's own dense stereo needs CUDA; this
runs on the CPU.

Per frame (:func:`monocular_depth`):

1. **Neighbours** (:func:`choose_pairs`): the frames whose baseline, relative to the depth of the
   scene centre, lies in ``[min_baseline_ratio, max_baseline_ratio]``, runs mostly along the
   image rows (SGBM matches along rows) and whose optical axis is within ``max_axis_angle_deg``,
   best first by ``|log(ratio / target_baseline_ratio)|`` (a
   baseline short enough for the views to look alike, long enough for depth resolution).
2. **Depth per pair**: the pair is matched with the camera on the right as the right image (so
   disparities are positive), and its depth is carried into frame i's pixel grid (nearest point
   per pixel when i was the right image).
3. **Consistency**: a pixel keeps a depth where at least ``min_consistent`` pairs (or all of them
   when the frame has fewer) agree within ``consistency_rel`` of their median; its depth is the mean
   of the agreeing ones.  Single-pair depth on textureless or occluded regions rarely agrees with a
   second pair, so this removes most outliers that one left-right check lets through.
4. **Object mask**: with ``object/<id>.png``, pixels on the background are dropped.

SfM models have no scale, so nothing here is in metres: the disparity range comes from the depth
range the poses imply (:func:`reconstruct.camera.depth_range`), and the fusion voxel of a
monocular reconstruction is ``voxel_px`` pixel footprints at the scene centre
(:func:`fusion_voxel`).
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from reconstruct import camera as cam
from reconstruct.check import DatasetError, InputError
from reconstruct.io import Calibration, Panicle
from reconstruct.rectify import rectify_geometry
from reconstruct.stereo import StereoConfig, bright_pixels, compute_disparity

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MonocularConfig:
    """How frames of a monocular capture are paired and their depths combined (module docstring)."""

    neighbours: int = 2
    """Stereo pairs per frame (its best neighbours)."""
    min_baseline_ratio: float = 0.03
    """Shortest baseline, as a fraction of the scene centre's depth (0.03: about 1.7 degrees)."""
    max_baseline_ratio: float = 0.45
    """Longest baseline, as a fraction of that depth (0.45: about 26 degrees, wide enough for
    object captures whose neighbouring photos are far apart)."""
    target_baseline_ratio: float = 0.15
    """Preferred baseline fraction (about 9 degrees); neighbours are ranked by their distance to it."""
    max_axis_angle_deg: float = 30.0
    """Largest angle between the two optical axes, degrees."""
    consistency_rel: float = 0.01
    """Largest relative difference from the pairs' median depth for a pair to agree."""
    min_consistent: int = 2
    """Pairs that must agree on a pixel (fewer when the frame has fewer pairs)."""
    stride: int = 2
    """Cell size of the monocular depth maps, pixels: one point per cell of stride x stride pixels
    (the median depth of the pair's points in it), so that a frame gives a quarter of its pixels
    at 2 rather than all of them."""
    voxel_px: float = 1.0
    """Fusion voxel edge, in pixel footprints (depth / focal length) at the scene centre's median depth."""
    image_scale: float = 0.5
    """Scale of the images the pairs are matched at (0.5: half size, 1/8 of the stereo work); the
    depth is binned into cells of ``stride`` pixels of the full image either way."""
    depth_margin: float = 0.35
    """Depths searched in a pair: the scene centre's depth in its left camera times (1 +- this)."""

    def __post_init__(self) -> None:
        """Refuse settings that select no pair or keep no pixel."""
        if self.neighbours < 1 or self.min_consistent < 1 or self.stride < 1:
            raise InputError("MonocularConfig: neighbours, min_consistent and stride must be >= 1")
        if not 0 < self.min_baseline_ratio <= self.target_baseline_ratio <= self.max_baseline_ratio:
            raise InputError(
                "MonocularConfig: need 0 < min_baseline_ratio <= target_baseline_ratio <= max_baseline_ratio"
            )
        if not (self.consistency_rel > 0 and self.voxel_px >= 0 and 0 < self.max_axis_angle_deg <= 180):
            raise InputError(
                "MonocularConfig: consistency_rel > 0, voxel_px >= 0, 0 < max_axis_angle_deg <= 180"
            )


def pair_calibration(calib: Calibration, T_left: np.ndarray, T_right: np.ndarray) -> Calibration:
    """The stereo ``Calibration`` of two posed views of one camera: ``T_left_right`` is the right
    camera's pose in the left camera's frame (``inv(T_left) @ T_right``), both cameras ``K_left``."""
    T_lr = cam.invert(np.asarray(T_left, np.float64)) @ np.asarray(T_right, np.float64)
    return Calibration(
        width=calib.width, height=calib.height, K_left=calib.K_left, K_right=calib.K_left, T_left_right=T_lr
    )


def scene_depths(poses: np.ndarray) -> np.ndarray:
    """(n,) depth of the scene centre (:func:`reconstruct.camera.optical_axes_point`) in each camera."""
    c = cam.optical_axes_point(poses)
    return np.array([(cam.invert(T)[:3, :3] @ c + cam.invert(T)[:3, 3])[2] for T in poses])


def choose_pairs(poses: np.ndarray, config: MonocularConfig) -> list[list[int]]:
    """For each frame, the indices of its stereo neighbours, best first (possibly none).

    poses : (n, 4, 4) camera-to-world.  A frame that sees the scene centre behind it gets none.
    """
    poses = np.asarray(poses, np.float64)
    z = scene_depths(poses)
    centres, axes = poses[:, :3, 3], poses[:, :3, 2]
    cos_max = math.cos(math.radians(config.max_axis_angle_deg))
    out = []
    for i in range(len(poses)):
        if not z[i] > 0:
            out.append([])
            continue
        ratio = np.linalg.norm(centres - centres[i], axis=1) / z[i]
        cos = axes @ axes[i] / (np.linalg.norm(axes, axis=1) * np.linalg.norm(axes[i]))
        ok = (ratio >= config.min_baseline_ratio) & (ratio <= config.max_baseline_ratio) & (cos >= cos_max)
        ok[i] = False
        b = (cam.invert(poses[i])[:3, :3] @ (centres - centres[i]).T).T  # baselines in camera i's axes
        ok &= np.abs(b[:, 0]) >= np.abs(b[:, 1])  # rectified rows need a mostly horizontal baseline
        cand = np.flatnonzero(ok)
        cost = np.abs(np.log(ratio[cand] / config.target_baseline_ratio))
        out.append([int(j) for j in cand[np.argsort(cost, kind="stable")][: config.neighbours]])
    return out


def check_pairs(
    panicle: Panicle, pairs: list[list[int]], config: MonocularConfig, *, warn: bool = True
) -> None:
    """Refuse a capture where no frame has a neighbour (one line naming ``poses.json``); with ``warn``,
    log the frames without one (once per panicle: the callers that make it in chunks warn in one)."""
    if not any(pairs):
        raise DatasetError(
            f"{panicle.root / 'poses.json'}: no two frames make a stereo pair (baseline between "
            f"{config.min_baseline_ratio:g} and {config.max_baseline_ratio:g} of the scene depth, "
            f"optical axes within {config.max_axis_angle_deg:g} degrees): "
            "the views are too close together or too far apart for depth from posed monocular views"
        )
    lonely = [panicle.frame_ids[i] for i, p in enumerate(pairs) if not p]
    if lonely and warn:
        log.warning(
            "%s: %d of %d frames have no stereo neighbour and get no depth (first: %s)",
            panicle.id,
            len(lonely),
            len(pairs),
            lonely[0],
        )


def scaled_calibration(calib: Calibration, scale: float) -> Calibration:
    """The calibration of the images resized by ``scale`` (pixel centres kept: ``(c + 0.5) s - 0.5``)."""
    if scale == 1:
        return calib
    K = np.array(calib.K_left, np.float64)
    K[:2, :2] *= scale
    K[:2, 2] = (K[:2, 2] + 0.5) * scale - 0.5
    w, h = round(calib.width * scale), round(calib.height * scale)
    return Calibration(width=w, height=h, K_left=K, K_right=None, T_left_right=None)


def pair_depth(
    images: tuple[np.ndarray, np.ndarray],
    calib: Calibration,
    poses: tuple[np.ndarray, np.ndarray],
    centre: np.ndarray,
    stereo: StereoConfig,
    config: MonocularConfig,
    full: Calibration,
) -> np.ndarray:
    """(ceil(h / s), ceil(w / s)) float32 depth of frame i from the pair (i, j) on cells of
    ``s = config.stride`` pixels of the full image (the median depth per cell), NaN where none.

    images, poses : frame i's and frame j's (images at ``config.image_scale``).
    centre : (3,) the scene centre (world; :func:`reconstruct.camera.optical_axes_point`).
    calib : the calibration of those images; full : the full images' (the cells are its pixels).
    The camera further right (in frame i's axes) is the pair's right image, so that disparities
    are positive; when that is i, the points (in j's frame) are moved to frame i.
    Either way the points are binned by the cell of frame i they project into, so that the depth
    maps of all pairs of a frame share one grid (rectification moves pixels off any grid).
    """
    T_i, T_j = poses
    x_j_in_i = (cam.invert(T_i) @ np.append(T_j[:3, 3], 1.0))[0]
    k = 0 if x_j_in_i >= 0 else 1  # the rig's left camera: i, or j when j is on i's left
    rig = pair_calibration(calib, poses[k], poses[1 - k])
    c = cam.transform(cam.invert(poses[k]), np.asarray(centre, np.float64)[None])[0]
    z = float(c[2])
    depths = (z * (1 - config.depth_margin), z * (1 + config.depth_margin))
    X = rectified_points(images[k], images[1 - k], rig, stereo, depths, c)
    if k == 1 and len(X):
        X = cam.transform(cam.invert(T_i) @ T_j, X)
    return binned_depth(X, full, config.stride)


def rectified_points(
    left: np.ndarray,
    right: np.ndarray,
    rig: Calibration,
    stereo: StereoConfig,
    depths: tuple[float, float],
    centre: np.ndarray,
) -> np.ndarray:
    """(n, 3) float64 points (left camera frame) of a converging pair, matched within ``depths`` (near, far).

    The rotations that make epipolar lines rows are ``cv2.stereoRectify``'s; the rectified camera
    matrices are chosen here.  OpenCV's (zero-disparity principal points, only valid pixels) zoom a
    converging pair in and put its object a disparity ``f b / z`` apart, a large part of the image
    width, so that little of it is in both images (``docs/notes/real_capture.md``).  Here both
    keep the original focal length, the left one is centred on the
    scene ``centre`` (a point in the left camera's frame), and the right one is shifted so that
    the farthest depth has a disparity of a few pixels: the object overlaps in both images, SGBM
    searches disparities from 0, and depth is ``f b / (d + f b / far - margin)``.  SGBM settings
    (block size, uniqueness, left-right check) and the darkest pixel given a depth
    (``min_intensity``) are ``stereo``'s.
    """
    geo = rectify_geometry(rig)
    R1, R2 = np.asarray(geo.R1, np.float64), np.asarray(geo.R2, np.float64)
    f, b = float(rig.K_left[0, 0]), float(geo.calib.baseline)
    near, far = depths
    margin = 4.0
    w, h = int(rig.width), int(rig.height)
    c = R1 @ np.asarray(centre, np.float64)  # the scene centre in the rectified left camera
    cx1, cy = (w - 1) / 2 - f * c[0] / c[2], (h - 1) / 2 - f * c[1] / c[2]
    offset = f * b / far - margin  # cx2 - cx1: disparity d = f b / z - offset >= margin up to far
    K1 = np.array([[f, 0.0, cx1], [0.0, f, cy], [0.0, 0.0, 1.0]])
    K2 = np.array([[f, 0.0, cx1 + offset], [0.0, f, cy], [0.0, 0.0, 1.0]])
    K = np.asarray(rig.K_left, np.float64)
    ml = cv2.initUndistortRectifyMap(K, np.zeros(5), R1, K1, (w, h), cv2.CV_32FC1)
    mr = cv2.initUndistortRectifyMap(K, np.zeros(5), R2, K2, (w, h), cv2.CV_32FC1)
    lr = cv2.remap(left, *ml, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    rr = cv2.remap(right, *mr, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    span = f * b / near - offset + margin
    cfg = replace(stereo, min_disparity=0, num_disparities=16 * int(np.ceil(span / 16)), depth_range_m=None)
    disp = compute_disparity(lr, rr, cfg)
    with np.errstate(invalid="ignore", divide="ignore"):
        z = f * b / (disp + offset)
    keep = np.isfinite(z) & (disp > 0) & (z >= near) & (z <= far)
    if stereo.min_intensity > 0:  # as the stereo stage: no depth on the dark backdrop
        keep &= bright_pixels(lr, stereo.min_intensity)
    rows, cols = np.nonzero(keep)
    pts = cam.backproject_pixels(rows, cols, z[rows, cols].astype(np.float64), K1)
    return pts @ R1  # rectified -> original left camera: R1^T X


def binned_depth(X: np.ndarray, calib: Calibration, s: int) -> np.ndarray:
    """(ceil(h / s), ceil(w / s)) float32: the median depth of the points ``X`` (camera frame) per
    cell of ``s`` x ``s`` pixels they project into (the lower middle one of an even count); NaN for
    an empty cell.  The median, not the nearest: one stray near point must not set a cell."""
    h, w = calib.height, calib.width
    out = np.full((-(-h // s), -(-w // s)), np.nan, np.float32)
    X = X[X[:, 2] > 0] if len(X) else X
    if len(X) == 0:
        return out
    uv = (np.asarray(calib.K_left, np.float64) @ X.T).T
    col = np.rint(uv[:, 0] / uv[:, 2]).astype(np.int64)
    row = np.rint(uv[:, 1] / uv[:, 2]).astype(np.int64)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    cell = (row[inside] // s) * out.shape[1] + col[inside] // s
    z = X[inside, 2]
    order = np.lexsort((z, cell))
    cell, z = cell[order], z[order]
    starts = np.flatnonzero(np.r_[True, cell[1:] != cell[:-1]])
    counts = np.diff(np.r_[starts, cell.size])
    out.flat[cell[starts]] = z[starts + (counts - 1) // 2].astype(np.float32)
    return out


def cell_depth_to_image(cells: np.ndarray, calib: Calibration, s: int) -> np.ndarray:
    """(h, w) float32 depth map with each cell's depth at its centre pixel (0 elsewhere)."""
    h, w = calib.height, calib.width
    out = np.zeros((h, w), np.float32)
    r, c = np.nonzero(np.isfinite(cells))
    rr, cc = np.minimum(r * s + s // 2, h - 1), np.minimum(c * s + s // 2, w - 1)
    out[rr, cc] = cells[r, c]
    return out


def consistent_depth(depths: list[np.ndarray], config: MonocularConfig) -> np.ndarray:
    """(h, w) float32 depth where enough pairs agree (module docstring, step 3); NaN elsewhere."""
    if not depths:
        raise InputError("consistent_depth needs at least one depth map")
    D = np.stack(depths).astype(np.float64)
    valid = np.isfinite(D)
    need = min(config.min_consistent, len(depths))
    enough = valid.sum(axis=0) >= need
    out = np.full(D.shape[1:], np.nan, np.float32)
    if not enough.any():
        return out
    Dv = D[:, enough]
    med = np.nanmedian(Dv, axis=0)  # every column kept has at least one finite depth
    agree = np.isfinite(Dv) & (np.abs(Dv - med) <= config.consistency_rel * med)
    n_agree = agree.sum(axis=0)
    mean = np.where(agree, Dv, 0.0).sum(axis=0) / np.maximum(n_agree, 1)
    vals = np.where(n_agree >= need, mean, np.nan).astype(np.float32)
    out[enough] = vals
    return out


def monocular_depth(
    panicle: Panicle,
    i: int,
    pairs: list[int],
    stereo: StereoConfig,
    config: MonocularConfig,
    object_mask: np.ndarray | None = None,
) -> np.ndarray:
    """(h, w) float32 depth of frame ``i`` from its stereo ``pairs`` (module docstring); 0 = none.

    One depth per cell of ``config.stride`` pixels, at the cell's centre pixel.  ``stereo``: the
    pipeline's stereo settings; ``object_mask``: (h, w) bool, or None.
    """
    full = panicle.calib
    if not pairs:
        return np.zeros((full.height, full.width), np.float32)
    poses = panicle.poses
    centre = cam.optical_axes_point(poses)
    small = scaled_calibration(full, config.image_scale)
    load = functools.partial(_load_scaled, panicle, (small.width, small.height))
    left_i = load(i)
    depths = [
        pair_depth((left_i, load(j)), small, (poses[i], poses[j]), centre, stereo, config, full)
        for j in pairs
    ]
    depth = cell_depth_to_image(consistent_depth(depths, config), panicle.calib, config.stride)
    if object_mask is not None:
        depth[~object_mask] = 0.0
    return depth


def _load_scaled(panicle: Panicle, size: tuple[int, int], i: int) -> np.ndarray:
    """Frame ``i``'s left image resized to ``size`` (width, height) with area averaging."""
    img = panicle.load_left(panicle.frame_ids[i])
    if (img.shape[1], img.shape[0]) == size:
        return img
    return cv2.resize(img, size, interpolation=cv2.INTER_AREA)


def fusion_voxel(poses: np.ndarray, K: np.ndarray, config: MonocularConfig) -> float:
    """The fusion voxel edge of a monocular reconstruction: ``voxel_px`` pixel footprints (model units)."""
    z = scene_depths(np.asarray(poses, np.float64))
    z = z[z > 0]
    if z.size == 0:
        return 0.0
    return float(config.voxel_px * np.median(z) / float(K[0, 0]))
