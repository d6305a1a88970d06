"""Stereo disparity and depth of a rectified pair.

Back ends (``StereoConfig.backend``)
------------------------------------
``"sgbm"``
    OpenCV semi-global block matching (``cv2.StereoSGBM``) on the left image,
    a second SGBM pass on the horizontally mirrored pair for the right
    image's disparity (``cv2.ximgproc`` is not part of opencv-python-headless),
    and a left-right consistency check in numpy (:func:`lr_check`).  Each
    pass sees the columns its output needs plus the disparity range to their
    left (replicating the border outside the image), so SGBM's dead band
    (``x < num_disparities`` of what it is given) falls outside the output
    (:func:`match_columns`).
``"precomputed"``
    Disparities from any external matcher (RAFT-Stereo in the paper), one
    file per frame, ``<disparity_dir>/<frame_id>.npy`` or ``.pfm``
    (:func:`reconstruct.io.load_disparity`).

The disparity range follows from the calibration and the working distance,
``d = fx * b / z`` (:func:`disparity_range`, :meth:`StereoConfig.for_calibration`).
A seed is only ~12 px across with little disparity relief, so the defaults
are small blocks and weak smoothness.  The measurements behind the defaults
are in ``docs/notes/stereo.md``.  :func:`reconstruct.frames.frame_cloud`
turns a pair into a labelled point cloud.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

from reconstruct.check import InputError
from reconstruct.io import Calibration
from reconstruct.rectify import check_baseline, check_pair, fx_baseline, is_rectified

BACKENDS = ("sgbm", "precomputed")
"""Values of ``StereoConfig.backend``."""
SGBM_MODES = ("sgbm", "hh", "sgbm_3way", "hh4")
"""Values of ``StereoConfig.mode`` (OpenCV's ``STEREO_SGBM_MODE_*``)."""


# ------------------------------------------------------------------ config


@dataclass(frozen=True)
class StereoConfig:
    """How disparities are computed and turned into a point cloud."""

    backend: str = "sgbm"
    """``"sgbm"`` (OpenCV semi-global matching) or ``"precomputed"`` (files in ``disparity_dir``)."""
    min_disparity: int = 0
    """Smallest disparity searched, pixels (may be negative)."""
    num_disparities: int = 128
    """Width of the searched disparity range, pixels; a positive multiple of 16.
    Searched disparities are ``[min_disparity, min_disparity + num_disparities)``."""
    depth_range_m: tuple[float, float] | None = None
    """``(z_near, z_far)`` metres.  When set, :func:`reconstruct.frames.frame_cloud` derives
    ``min_disparity`` / ``num_disparities`` from the calibration
    (:func:`disparity_range`), overriding the two fields above."""
    block_size: int = 3
    """SGBM matching block side, pixels (odd, >= 1).  A seed is ~12 px across at
    every tier; larger blocks flatten its dome and fatten its borders
    (``docs/notes/stereo.md``)."""
    p1_per_block_pixel: int = 2
    """SGBM smoothness penalty for a +-1 px disparity change is
    ``P1 = p1_per_block_pixel * channels * block_size**2`` (OpenCV's recipe uses 8;
    weaker smoothing keeps the seed domes' relief)."""
    p2_per_block_pixel: int = 16
    """Penalty for larger jumps: ``P2 = p2_per_block_pixel * channels * block_size**2`` (> P1;
    OpenCV's recipe uses 32)."""
    uniqueness_ratio: int = 10
    """Percent by which the best matching cost must beat the second best, else invalid."""
    speckle_window_size: int = 100
    """Disparity blobs smaller than this many pixels are invalidated (0 disables)."""
    speckle_range_px: int = 2
    """Largest disparity step, pixels, inside one speckle blob."""
    pre_filter_cap: int = 63
    """Clipping of SGBM's x-derivative prefilter (OpenCV ``preFilterCap``)."""
    mode: str = "sgbm_3way"
    """``"sgbm_3way"``: 3 aggregation paths per pass, fastest, the default.
    ``"hh"``: full 8-path SGM, slower and O(W H D) memory for no better depth on
    the synthetic tiers (``docs/notes/stereo.md``).  ``"sgbm"`` (5 paths) and
    ``"hh4"`` are OpenCV's others."""
    lr_check_px: float | None = 1.0
    """Left-right consistency tolerance, pixels: a left disparity d at column x is
    kept when the right disparity at ``round(x - d)`` is within this of d.
    ``None`` disables the check (and the second SGBM pass)."""
    disparity_dir: Path | None = None
    """Folder of precomputed disparities (``backend="precomputed"``)."""
    min_depth_m: float = 0.0
    """Points nearer than this (metres, along z) are dropped."""
    max_depth_m: float | None = None
    """Points farther than this (metres, along z) are dropped; ``None`` keeps all.
    With ``depth_range_m`` set, its ``z_far`` is used when this is ``None``."""
    min_intensity: int = 12
    """Left-image pixels darker than this (grey level 0-255, max over channels)
    give no point: the flash background is black, and matches there are noise.
    0 keeps every pixel."""
    stride: int = 1
    """Keep every ``stride``-th row and column of the left image (subsampling)."""
    roi_margin_px: int | None = 32
    """Match only where a point can come from (:func:`roi`): the left disparity
    inside the bounding box of the left image's pixels that can give a point
    (``min_intensity``) grown by this margin, and for the LR check the right
    disparity of the right image's own bright columns, grown alike, that the
    box's matches can reach; ``None`` matches the whole image. Only with
    ``min_intensity > 0`` (elsewhere no point is kept anyway). A panicle fills
    a few per cent of a paper-tier frame, so this skips most of SGBM's work;
    the aggregation paths then start in the dark margin instead of at the
    image border, which changes a few disparities near the box's edge
    (``docs/notes/stereo.md``)."""

    def __post_init__(self) -> None:
        """Refuse values SGBM cannot use (:class:`InputError`, one line naming the field)."""
        if self.backend not in BACKENDS:
            raise InputError(f"StereoConfig.backend must be one of {BACKENDS}; got {self.backend!r}")
        if self.mode not in SGBM_MODES:
            raise InputError(f"StereoConfig.mode must be one of {SGBM_MODES}; got {self.mode!r}")
        if self.num_disparities <= 0 or self.num_disparities % 16:
            raise InputError(
                f"StereoConfig.num_disparities must be a positive multiple of 16; got {self.num_disparities}"
            )
        if self.block_size < 1 or self.block_size % 2 == 0:
            raise InputError(f"StereoConfig.block_size must be odd and >= 1; got {self.block_size}")
        if not 0 < self.p1_per_block_pixel < self.p2_per_block_pixel:
            raise InputError(
                "StereoConfig needs 0 < p1_per_block_pixel < p2_per_block_pixel; "
                f"got {self.p1_per_block_pixel}, {self.p2_per_block_pixel}"
            )
        if self.lr_check_px is not None and not self.lr_check_px >= 0:
            raise InputError(f"StereoConfig.lr_check_px must be >= 0 or None; got {self.lr_check_px}")
        if self.stride < 1:
            raise InputError(f"StereoConfig.stride must be >= 1; got {self.stride}")
        if self.roi_margin_px is not None and (
            isinstance(self.roi_margin_px, bool) or self.roi_margin_px < 0
        ):
            raise InputError(f"StereoConfig.roi_margin_px must be >= 0 or None; got {self.roi_margin_px}")
        if self.depth_range_m is not None:
            zn, zf = self.depth_range_m
            if not 0 < zn < zf:
                raise InputError(
                    "StereoConfig.depth_range_m must be (z_near, z_far) with 0 < z_near < z_far; "
                    f"got {self.depth_range_m}"
                )
        if self.backend == "precomputed" and self.disparity_dir is None:
            raise InputError(
                "StereoConfig(backend='precomputed') needs disparity_dir, "
                "the folder of <frame_id>.npy/.pfm files"
            )

    @property
    def max_disparity(self) -> int:
        """One past the largest searched disparity, pixels."""
        return self.min_disparity + self.num_disparities

    def for_calibration(
        self, calib: Calibration, depth_range_m: tuple[float, float], *, margin_px: int = 4
    ) -> StereoConfig:
        """A copy whose disparity range covers depths ``depth_range_m = (z_near, z_far)`` metres on this rig.

        The range is that of the rectified pair (:func:`reconstruct.rectify.rectified_calibration`);
        ``max_depth_m`` becomes ``z_far`` unless already set.
        """
        lo, n = disparity_range(calib, depth_range_m[0], depth_range_m[1], margin_px=margin_px)
        far = self.max_depth_m if self.max_depth_m is not None else float(depth_range_m[1])
        return replace(self, min_disparity=lo, num_disparities=n, depth_range_m=None, max_depth_m=far)


def disparity_range(
    calib: Calibration, z_near: float, z_far: float, *, margin_px: int = 4
) -> tuple[int, int]:
    """``(min_disparity, num_disparities)`` covering depths ``[z_near, z_far]`` metres.

    Disparity is ``fx * b / z`` (pixels); the range is widened by ``margin_px``
    on each side and its width rounded up to a multiple of 16 (SGBM's
    requirement).  ``fx`` and ``b`` are the rectified rig's
    (:func:`reconstruct.rectify.rectified_calibration`).
    """
    if not 0 < z_near < z_far:
        raise InputError(
            f"disparity_range needs 0 < z_near < z_far (metres); got z_near={z_near}, z_far={z_far}"
        )
    fb = fx_baseline(calib)
    d_hi = fb / z_near
    d_lo = fb / z_far
    lo = int(np.floor(d_lo)) - int(margin_px)
    hi = int(np.ceil(d_hi)) + int(margin_px)
    n = int(16 * np.ceil((hi - lo) / 16))
    return lo, n


# ------------------------------------------------------------------ disparity


def sgbm_matcher(config: StereoConfig, channels: int):
    """The ``cv2.StereoSGBM`` of ``config`` for ``channels``-channel images; searches [0, num_disparities)."""
    modes = {
        "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
        "hh": cv2.STEREO_SGBM_MODE_HH,
        "sgbm_3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
        "hh4": cv2.STEREO_SGBM_MODE_HH4,
    }
    area = channels * config.block_size**2
    return cv2.StereoSGBM.create(
        minDisparity=0,
        numDisparities=config.num_disparities,
        blockSize=config.block_size,
        P1=config.p1_per_block_pixel * area,
        P2=config.p2_per_block_pixel * area,
        disp12MaxDiff=-1,
        preFilterCap=config.pre_filter_cap,
        uniquenessRatio=config.uniqueness_ratio,
        speckleWindowSize=config.speckle_window_size,
        speckleRange=config.speckle_range_px,
        mode=modes[config.mode],
    )


def match_columns(
    matcher,
    ref: np.ndarray,
    tgt: np.ndarray,
    cols: tuple[int, int],
    min_disp: int,
    num_disp: int,
    *,
    mirrored: bool = False,
) -> np.ndarray:
    """SGBM disparity of reference columns ``cols = (x0, x1)`` over d in [min_disp, min_disp + num_disp).

    ref, tgt : (h, w[, 3]) uint8 rows of a rectified pair; reference column x matches
        target column x - d.  With ``mirrored`` both are read right to left (column x
        of the mirrored image is column w - 1 - x), which makes the right image's
        disparity (right x matches left x + d) a left-image problem.
    cols : ``(x0, x1)`` in the (mirrored) reference's columns, 0 <= x0 < x1 <= w.

    SGBM sees only the columns the output needs: reference columns ``[x0 - num_disp, x1)``
    (its dead band, x < num_disp, is the first ``num_disp`` of them) and the target
    columns ``min_disp`` further left, which is the search ``[0, num_disp)`` of OpenCV
    shifted by ``min_disp``.  Columns outside the image replicate the border.
    Returns (h, x1 - x0) float32 disparity, pixels, with 1/16 px steps, NaN invalid.
    """
    w = ref.shape[1]
    x0, x1 = cols
    xs = np.arange(x0 - num_disp, x1)
    ref_idx = np.clip(xs, 0, w - 1)
    tgt_idx = np.clip(xs - min_disp, 0, w - 1)
    if mirrored:
        ref_idx, tgt_idx = w - 1 - ref_idx, w - 1 - tgt_idx
    raw = matcher.compute(ref[:, ref_idx], tgt[:, tgt_idx])[:, num_disp:]
    disp = raw.astype(np.float32) / 16.0
    disp[raw < 0] = np.nan
    disp += np.float32(min_disp)
    # Reference columns whose match falls outside the target image cannot be trusted.
    x = np.arange(x0, x1, dtype=np.float32)[None, :]
    disp[(x - disp) < -0.5] = np.nan
    return disp


def compute_disparity(left: np.ndarray, right: np.ndarray, config: StereoConfig | None = None) -> np.ndarray:
    """Disparity of the left image of a rectified pair.

    Parameters
    ----------
    left, right : (h, w, 3) RGB or (h, w) gray, uint8; rectified (epipolar lines are rows,
        a scene point at left column x appears in the right image at x - d).
    config : :class:`StereoConfig`; its SGBM fields and disparity range are used
        (``depth_range_m`` needs a calibration: use :func:`reconstruct.frames.frame_cloud` or
        :meth:`StereoConfig.for_calibration`).

    Returns
    -------
    (h, w) float32 disparity, pixels, with 1/16 px sub-pixel steps; NaN where
    there is no unique match, a speckle was removed, or the left-right check failed.
    """
    config = _sgbm_config(config)
    left, right = check_pair(left, right)
    w = left.shape[1]
    return _disparity_window(left, right, config, (0, w), (0, w))


def _sgbm_config(config: StereoConfig | None) -> StereoConfig:
    """``config`` (default :class:`StereoConfig`) when SGBM can run it without a calibration."""
    config = config or StereoConfig()
    if config.backend != "sgbm":
        raise InputError(
            f"compute_disparity runs SGBM; backend {config.backend!r} disparities "
            "are read with load_disparity"
        )
    if config.depth_range_m is not None:
        raise InputError(
            "compute_disparity has no calibration to turn depth_range_m into disparities; "
            "use StereoConfig.for_calibration(calib, depth_range_m) or frame_cloud"
        )
    return config


def _disparity_window(
    left: np.ndarray,
    right: np.ndarray,
    config: StereoConfig,
    left_cols: tuple[int, int],
    right_cols: tuple[int, int] | None,
) -> np.ndarray:
    """(h, w) float32 left disparity of ``left_cols``, LR-checked against ``right_cols``; NaN elsewhere.

    left, right : (h, w[, 3]) uint8 rows of a rectified pair (already cut to the rows wanted).
    left_cols : left columns whose disparity is computed.
    right_cols : right columns whose disparity (mirrored SGBM pass) the LR check reads; a left
        match landing outside them fails the check.  None: no right column (every match fails).
        Unused when ``config.lr_check_px`` is None.
    """
    h, w = left.shape[:2]
    matcher = sgbm_matcher(config, 1 if left.ndim == 2 else 3)
    lo, n = config.min_disparity, config.num_disparities
    disp = np.full((h, w), np.nan, dtype=np.float32)
    disp[:, left_cols[0] : left_cols[1]] = match_columns(matcher, left, right, left_cols, lo, n)
    if config.lr_check_px is None:
        return disp
    disp_r = np.full((h, w), np.nan, dtype=np.float32)
    if right_cols is not None:
        a, b = right_cols
        # Mirrored, right column x is column w - 1 - x: the window [a, b) becomes [w - b, w - a).
        mirrored = match_columns(matcher, right, left, (w - b, w - a), lo, n, mirrored=True)
        disp_r[:, a:b] = mirrored[:, ::-1]
    return lr_check(disp, disp_r, config.lr_check_px)


def bright_pixels(image: np.ndarray, min_intensity: int) -> np.ndarray:
    """(h, w) bool: pixels that may give a point (max over channels >= ``min_intensity``).

    image : (h, w) gray or (h, w, 3) RGB uint8 (the left image; the right one to find where
        its matches can lie).
    min_intensity : grey level 0-255 (``StereoConfig.min_intensity``).
    """
    if image.ndim == 2:
        return image >= min_intensity
    # Channel by channel: numpy's reduction over a length-3 last axis is several times slower.
    grey = np.maximum(np.maximum(image[..., 0], image[..., 1]), image[..., 2])
    return grey >= min_intensity


class Roi(NamedTuple):
    """Where :func:`disparity_in_roi` matches: rows, left columns and right columns (half-open).

    rows : ``(r0, r1)`` image rows of both images.
    left_cols : ``(x0, x1)`` left columns whose disparity is computed.
    right_cols : ``(x0, x1)`` right columns whose disparity the LR check reads, or None
        when no right pixel can be a match.
    """

    rows: tuple[int, int]
    left_cols: tuple[int, int]
    right_cols: tuple[int, int] | None


def roi(bright_left: np.ndarray, bright_right: np.ndarray | None, config: StereoConfig) -> Roi | None:
    """The region :func:`disparity_in_roi` matches; None when no left pixel can give a point.

    Rows and left columns are the bounding box of ``bright_left`` grown by
    ``config.roi_margin_px``.  Right columns are those of ``bright_right`` grown by the same
    margin (a correct match of a bright left pixel is the same bright surface point), cut to
    the columns a left column of the box can reach, ``[x0 - max_disparity + 1, x1 - min_disparity)``;
    all of those when ``bright_right`` is None.

    bright_left, bright_right : (h, w) bool :func:`bright_pixels` of the left and right image.
    """
    m = int(config.roi_margin_px or 0)
    h, w = bright_left.shape
    rows = np.flatnonzero(bright_left.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(bright_left.any(axis=0))
    r0, r1 = max(0, int(rows[0]) - m), min(h, int(rows[-1]) + m + 1)
    x0, x1 = max(0, int(cols[0]) - m), min(w, int(cols[-1]) + m + 1)
    a = max(0, x0 - config.max_disparity + 1)
    b = min(w, x1 - config.min_disparity)
    if bright_right is not None:
        rcols = np.flatnonzero(bright_right[r0:r1].any(axis=0))
        if rcols.size == 0:
            return Roi((r0, r1), (x0, x1), None)
        a, b = max(a, int(rcols[0]) - m), min(b, int(rcols[-1]) + m + 1)
    return Roi((r0, r1), (x0, x1), (a, b) if a < b else None)


def disparity_in_roi(
    left: np.ndarray, right: np.ndarray, config: StereoConfig, bright: np.ndarray | None
) -> np.ndarray:
    """:func:`compute_disparity` where a point can come from, NaN elsewhere.

    The region is :func:`roi`: the left disparity of the box around ``bright`` grown by
    ``config.roi_margin_px``, checked against the right disparity of the right image's own
    bright columns (grown alike) that the box can reach.  Each SGBM pass sees only the
    columns its window needs plus the disparity range (:func:`match_columns`), so the work
    is about (box width + disparity range) x box height x disparities per pass.  The whole
    pair is matched when ``roi_margin_px`` is None or ``bright`` is None.

    left, right : rectified pair, as for :func:`compute_disparity`.
    bright : (h, w) bool :func:`bright_pixels` of ``left``, or None (no intensity threshold).

    Returns (h, w) float32 disparity, pixels, NaN invalid.
    """
    if config.roi_margin_px is None or bright is None:
        return compute_disparity(left, right, config)
    config = _sgbm_config(config)
    left, right = check_pair(left, right)
    h, w = bright.shape
    out = np.full((h, w), np.nan, dtype=np.float32)
    region = roi(bright, bright_pixels(right, config.min_intensity), config)
    if region is None:
        return out
    r0, r1 = region.rows
    out[r0:r1] = _disparity_window(left[r0:r1], right[r0:r1], config, region.left_cols, region.right_cols)
    return out


def lr_check(disp_left: np.ndarray, disp_right: np.ndarray, tol_px: float) -> np.ndarray:
    """Left-right consistency: invalidate left disparities the right view disagrees with.

    disp_left : (h, w) float, left-image disparity (left x matches right x - d), NaN invalid.
    disp_right : (h, w) float, right-image disparity (right x matches left x + d), NaN invalid.
    tol_px : float, largest allowed ``|d_left - d_right|`` at the matched pixel.

    Returns a float32 copy of ``disp_left`` with NaN where the check fails
    (including matches that leave the right image or land on an invalid pixel).
    """
    disp_left = np.asarray(disp_left, dtype=np.float32)
    disp_right = np.asarray(disp_right, dtype=np.float32)
    if disp_left.shape != disp_right.shape or disp_left.ndim != 2:
        raise InputError(
            "lr_check needs two (h, w) disparities of one shape; "
            f"got {disp_left.shape} and {disp_right.shape}"
        )
    h, w = disp_left.shape
    out = disp_left.copy()
    valid = np.isfinite(out)
    rows, cols = np.nonzero(valid)
    xr = np.rint(cols - out[rows, cols]).astype(np.int64)
    inside = (xr >= 0) & (xr < w)
    ok = np.zeros(len(rows), dtype=bool)
    dr = disp_right[rows[inside], xr[inside]]
    with np.errstate(invalid="ignore"):
        ok[inside] = np.abs(dr - out[rows[inside], cols[inside]]) <= tol_px
    out[rows[~ok], cols[~ok]] = np.nan
    return out


def depth_from_disparity(disp: np.ndarray, calib: Calibration) -> np.ndarray:
    """Depth ``z = fx * b / d`` of a rectified rig.

    disp : (h, w) float disparity, pixels; NaN or <= 0 invalid.
    calib : a rectified :class:`Calibration` (``K_left == K_right``, pure x baseline b).

    Returns (h, w) float32 z-depth, metres, NaN where invalid.
    """
    check_baseline(calib)
    if not is_rectified(calib):
        raise InputError(
            "depth_from_disparity needs a rectified calibration (K_left == K_right, baseline along x); "
            "pass rectify_pair(...).calib or rectified_calibration(calib)"
        )
    fb = fx_baseline(calib)
    disp = np.asarray(disp)
    z = np.full(disp.shape, np.nan, dtype=np.float32)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(disp) & (disp > 0)
    # Divided in float64 at the valid pixels only: a panicle's few per cent of the frame.
    z[ok] = fb / disp[ok].astype(np.float64)
    return z
