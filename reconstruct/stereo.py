"""Stereo depth: disparity, depth and per-frame point clouds.

A stereo pair (left, right) from a calibrated rig becomes a coloured point
cloud in the **left camera frame** (OpenCV: x right, y down, z forward,
metres), each point labelled with the seed instance of the left-image mask
it came from (see :func:`frame_cloud`).

Back ends (``StereoConfig.backend``)
------------------------------------
``"sgbm"``
    OpenCV semi-global block matching (``cv2.StereoSGBM``) on the left image,
    a second SGBM pass on the horizontally mirrored pair for the right
    image's disparity (``cv2.ximgproc`` is not part of opencv-python-headless),
    and a left-right consistency check in numpy.  Both images are padded on
    the left by the disparity range first, so SGBM's dead band along the left
    border (``x < min_disparity + num_disparities``) falls in the padding.
``"precomputed"``
    Disparities from any external matcher (RAFT-Stereo in the paper), one
    file per frame, ``<disparity_dir>/<frame_id>.npy`` or ``.pfm``
    (:func:`load_disparity`).

Disparity range
---------------
The rig's disparity range follows from the calibration and the working
distance, ``d = fx * b / z`` (:func:`disparity_range`,
:meth:`StereoConfig.for_calibration`).  The synthetic tiers place the panicle
surface at ``d`` of about 28-36 px (tiny, 320x240), 90-110 px (small,
640x480) and ~170 px (paper, 1440x1080).  The default range [0, 128) covers
tiny and small; use ``for_calibration`` (or ``depth_range_m``) for anything
else.

Tuning (synthetic data, ``panicle synth``, seeds 0 and 1)
---------------------------------------------------------
Defaults: SGBM_3WAY, ``block_size=3``, ``P1 = 2 * 3 * 3**2``, ``P2 = 16 * 3 * 3**2``
(colour input, 3 channels), ``pre_filter_cap=63``, ``uniqueness_ratio=10``,
speckle window 100 px / range 2 px, a 1 px left-right check.  A seed is only
~12 px across and its dome has ~1.5 px of disparity relief at the tiny tier,
so small blocks and weak smoothness win: median error on seed pixels (tiny)
was 0.57 / 0.69 / 0.96 / 1.16 % for blocks 3 / 5 / 7 / 11 px, and OpenCV's
usual ``P1 = 8 cn B**2, P2 = 32 cn B**2`` at block 5 gave 0.85 %.  Most of
what remains sits on seed borders (depth edges); on seed interiors the
median is ~0.33 % (tiny).

Measured with these defaults on seed pixels (GT mask > 0 and GT depth > 0),
every frame (tiny: 6 panicles x 16 frames; small: 5 panicles x 48 frames);
"coverage" is the fraction of those pixels with a valid disparity, time is one
pair on one shared CPU core:

    tier   disparity range         median |dz|/z  p90    > 5 %   coverage (worst frame)  s / pair
    tiny   default [0, 128)        0.56 %         2.2 %  1.8 %   95 % (92 %)             0.07
    tiny   for_calibration         0.57 %         2.3 %  2.0 %   96 % (94 %)             0.03
    small  default [0, 128)        0.19 %         0.78 % 0.06 %  91 % (86 %)             0.39
    small  for_calibration         0.19 %         0.81 % 0.06 %  92 % (89 %)             0.27

(``for_calibration`` with the GT depth range +-15 %.)  ``mode="hh"`` (full
8-path SGM) gave 0.57 % / 0.19 % median and 97 % / 94 % coverage at ~1.8x the
time and far more memory (O(W H D) bytes), so 3WAY is the default.  Without
the LR check coverage rises ~2 points and about twice as many black-background
pixels get a (spurious) disparity; ``min_intensity`` drops those when building
clouds.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace
from pathlib import Path
from typing import NamedTuple

import numpy as np

from reconstruct.dataset import Calibration

BACKENDS = ("sgbm", "precomputed")
SGBM_MODES = ("sgbm", "hh", "sgbm_3way", "hh4")
RECTIFIED_TOL = 1e-9
"""A calibration counts as rectified when ``K_left == K_right``, ``R == I`` and
the translation is ``(b, 0, 0)``, each within this tolerance (relative for K)."""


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
    """``(z_near, z_far)`` metres.  When set, :func:`frame_cloud` derives
    ``min_disparity`` / ``num_disparities`` from the calibration
    (:func:`disparity_range`), overriding the two fields above."""
    block_size: int = 3
    """SGBM matching block side, pixels (odd, >= 1).  A seed is ~12 px across at
    every tier; larger blocks flatten its dome and fatten its borders
    (median seed-pixel error on tiny: 0.57 % at 3, 0.69 % at 5, 0.96 % at 7)."""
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
    ``"hh"``: full 8-path SGM, ~2.5x slower, ~4x the memory, no better on the
    synthetic tiers.  ``"sgbm"`` (5 paths) and ``"hh4"`` are OpenCV's others."""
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
    """Match only inside the bounding box of the left image's pixels that can
    give a point (``min_intensity``), grown by this margin, plus the disparity
    range to its left in both images; ``None`` matches the whole image. Only
    with ``min_intensity > 0`` (elsewhere no point is kept anyway). A panicle
    fills a few per cent of a paper-tier frame, so this makes SGBM several
    times faster; the aggregation paths then start at the box instead of the
    image border, which changes a few disparities near the box's edge."""

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"StereoConfig.backend must be one of {BACKENDS}; got {self.backend!r}")
        if self.mode not in SGBM_MODES:
            raise ValueError(f"StereoConfig.mode must be one of {SGBM_MODES}; got {self.mode!r}")
        if self.num_disparities <= 0 or self.num_disparities % 16:
            raise ValueError(
                f"StereoConfig.num_disparities must be a positive multiple of 16; got {self.num_disparities}"
            )
        if self.block_size < 1 or self.block_size % 2 == 0:
            raise ValueError(f"StereoConfig.block_size must be odd and >= 1; got {self.block_size}")
        if not 0 < self.p1_per_block_pixel < self.p2_per_block_pixel:
            raise ValueError(
                f"StereoConfig needs 0 < p1_per_block_pixel < p2_per_block_pixel; got {self.p1_per_block_pixel}, {self.p2_per_block_pixel}"
            )
        if self.lr_check_px is not None and not self.lr_check_px >= 0:
            raise ValueError(f"StereoConfig.lr_check_px must be >= 0 or None; got {self.lr_check_px}")
        if self.stride < 1:
            raise ValueError(f"StereoConfig.stride must be >= 1; got {self.stride}")
        if self.roi_margin_px is not None and (
            isinstance(self.roi_margin_px, bool) or self.roi_margin_px < 0
        ):
            raise ValueError(f"StereoConfig.roi_margin_px must be >= 0 or None; got {self.roi_margin_px}")
        if self.depth_range_m is not None:
            zn, zf = self.depth_range_m
            if not 0 < zn < zf:
                raise ValueError(
                    f"StereoConfig.depth_range_m must be (z_near, z_far) with 0 < z_near < z_far; got {self.depth_range_m}"
                )
        if self.backend == "precomputed" and self.disparity_dir is None:
            raise ValueError(
                "StereoConfig(backend='precomputed') needs disparity_dir, the folder of <frame_id>.npy/.pfm files"
            )

    @property
    def max_disparity(self) -> int:
        """One past the largest searched disparity, pixels."""
        return self.min_disparity + self.num_disparities

    def for_calibration(
        self, calib: Calibration, depth_range_m: tuple[float, float], *, margin_px: int = 4
    ) -> StereoConfig:
        """A copy whose disparity range covers depths ``depth_range_m = (z_near, z_far)`` metres on this rig.

        The range is that of the rectified pair (:func:`rectified_calibration`);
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
    (:func:`rectified_calibration`).  Tiny tier (working distance ~6 cm): about
    (24, 16); small: about (86, 32).
    """
    if not 0 < z_near < z_far:
        raise ValueError(
            f"disparity_range needs 0 < z_near < z_far (metres); got z_near={z_near}, z_far={z_far}"
        )
    fb = _fx_baseline(calib)
    d_hi = fb / z_near
    d_lo = fb / z_far
    lo = int(np.floor(d_lo)) - int(margin_px)
    hi = int(np.ceil(d_hi)) + int(margin_px)
    n = int(16 * np.ceil((hi - lo) / 16))
    return lo, n


def _check_baseline(calib: Calibration) -> float:
    b = calib.baseline
    if not b > 1e-9:
        raise ValueError(f"calibration has a zero baseline ({b} m); stereo depth needs two distinct cameras")
    return b


def _fx_baseline(calib: Calibration) -> float:
    """``fx * b`` (pixels x metres) of the rectified rig."""
    _check_baseline(calib)
    rc = rectified_calibration(calib)
    return float(rc.K_left[0, 0]) * rc.baseline


# ------------------------------------------------------------------ inputs


def _check_pair(left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    left = np.asarray(left)
    right = np.asarray(right)
    for name, img in (("left", left), ("right", right)):
        if img.dtype != np.uint8:
            raise ValueError(f"{name} image must be uint8 (8-bit RGB or gray); got dtype {img.dtype}")
        if not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] in (1, 3))):
            raise ValueError(f"{name} image must be (h, w) gray or (h, w, 3) RGB; got shape {img.shape}")
    if left.shape != right.shape:
        raise ValueError(f"left and right images differ in shape: left {left.shape}, right {right.shape}")
    if left.ndim == 3 and left.shape[2] == 1:
        left, right = left[..., 0], right[..., 0]
    return np.ascontiguousarray(left), np.ascontiguousarray(right)


def _check_calib_size(shape: tuple[int, ...], calib: Calibration, what: str) -> None:
    if tuple(shape[:2]) != (calib.height, calib.width):
        raise ValueError(
            f"{what} is {shape[1]}x{shape[0]} (w x h) but the calibration is {calib.width}x{calib.height}"
        )


# ------------------------------------------------------------------ disparity


def _sgbm(config: StereoConfig, channels: int):
    import cv2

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


def _match(matcher, left: np.ndarray, right: np.ndarray, min_disp: int, num_disp: int) -> np.ndarray:
    """SGBM disparity of ``left`` against ``right`` for d in [min_disp, min_disp + num_disp); NaN invalid.

    The right image is shifted by ``min_disp`` so the matcher searches [0, num_disp),
    and both are padded on the left by ``num_disp`` columns so the matcher's
    dead band (x < num_disp) lies in the padding.
    """
    import cv2

    h, w = left.shape[:2]
    pad = num_disp
    # Searching d' = d - min_disp: right'(x) = right(x - min_disp).
    right_s = _shift_columns(right, min_disp)
    border = cv2.BORDER_REPLICATE
    lp = cv2.copyMakeBorder(left, 0, 0, pad, 0, border)
    rp = cv2.copyMakeBorder(right_s, 0, 0, pad, 0, border)
    raw = matcher.compute(lp, rp)[:, pad:]
    disp = raw.astype(np.float32) / 16.0
    disp[raw < 0] = np.nan
    disp += np.float32(min_disp)
    # Left columns whose match falls outside the right image cannot be trusted.
    cols = np.arange(w, dtype=np.float32)[None, :]
    disp[(cols - disp) < -0.5] = np.nan
    return disp.reshape(h, w)


def _shift_columns(img: np.ndarray, s: int) -> np.ndarray:
    """``out[:, x] = img[:, x - s]`` (replicating the border)."""
    if s == 0:
        return img
    w = img.shape[1]
    idx = np.clip(np.arange(w) - s, 0, w - 1)
    return np.ascontiguousarray(img[:, idx])


def compute_disparity(left: np.ndarray, right: np.ndarray, config: StereoConfig | None = None) -> np.ndarray:
    """Disparity of the left image of a rectified pair.

    Parameters
    ----------
    left, right : (h, w, 3) RGB or (h, w) gray, uint8; rectified (epipolar lines are rows,
        a scene point at left column x appears in the right image at x - d).
    config : :class:`StereoConfig`; its SGBM fields and disparity range are used
        (``depth_range_m`` needs a calibration: use :func:`frame_cloud` or
        :meth:`StereoConfig.for_calibration`).

    Returns
    -------
    (h, w) float32 disparity, pixels, with 1/16 px sub-pixel steps; NaN where
    there is no unique match, a speckle was removed, or the left-right check failed.
    """
    config = config or StereoConfig()
    if config.backend != "sgbm":
        raise ValueError(
            f"compute_disparity runs SGBM; backend {config.backend!r} disparities are read with load_disparity"
        )
    if config.depth_range_m is not None:
        raise ValueError(
            "compute_disparity has no calibration to turn depth_range_m into disparities; "
            "use StereoConfig.for_calibration(calib, depth_range_m) or frame_cloud"
        )
    left, right = _check_pair(left, right)
    channels = 1 if left.ndim == 2 else 3
    matcher = _sgbm(config, channels)
    disp = _match(matcher, left, right, config.min_disparity, config.num_disparities)
    if config.lr_check_px is None:
        return disp
    # Right image's disparity: SGBM on the mirrored pair (mirrored right as the reference).
    disp_r = _match(
        matcher, right[:, ::-1].copy(), left[:, ::-1].copy(), config.min_disparity, config.num_disparities
    )[:, ::-1]
    return lr_check(disp, disp_r, config.lr_check_px)


def _bright(left: np.ndarray, min_intensity: int) -> np.ndarray:
    """Pixels of the left image that may give a point (max over channels >= ``min_intensity``)."""
    return (left if left.ndim == 2 else left.max(axis=2)) >= min_intensity


def _disparity_in_roi(
    left: np.ndarray, right: np.ndarray, config: StereoConfig, bright: np.ndarray | None
) -> np.ndarray:
    """`compute_disparity` of the whole pair, or of the window ``config.roi_margin_px`` selects around
    ``bright`` (`_bright` of ``left``; None without an intensity threshold) with NaN outside."""
    m = config.roi_margin_px
    if m is None or bright is None:
        return compute_disparity(left, right, config)
    h, w = bright.shape
    rows = np.flatnonzero(bright.any(axis=1))
    cols = np.flatnonzero(bright.any(axis=0))
    out = np.full((h, w), np.nan, dtype=np.float32)
    if rows.size == 0:
        return out
    r0, r1 = max(0, rows[0] - m), min(h, rows[-1] + m + 1)
    # Left pixels of the box match right columns down to x - (min_disparity + num_disparities).
    c0 = max(0, cols[0] - m - max(0, config.min_disparity + config.num_disparities))
    c1 = min(w, cols[-1] + m + 1)
    sub = compute_disparity(
        np.ascontiguousarray(left[r0:r1, c0:c1]), np.ascontiguousarray(right[r0:r1, c0:c1]), config
    )
    out[r0:r1, c0:c1] = sub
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
        raise ValueError(
            f"lr_check needs two (h, w) disparities of one shape; got {disp_left.shape} and {disp_right.shape}"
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
    _check_baseline(calib)
    if not is_rectified(calib):
        raise ValueError(
            "depth_from_disparity needs a rectified calibration (K_left == K_right, baseline along x); "
            "pass rectify_pair(...).calib or rectified_calibration(calib)"
        )
    fb = _fx_baseline(calib)
    disp = np.asarray(disp, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(np.isfinite(disp) & (disp > 0), fb / disp, np.nan)
    return z.astype(np.float32)


# ------------------------------------------------------------------ precomputed


def load_disparity(folder: str | Path, frame_id: str, shape: tuple[int, int]) -> np.ndarray:
    """Read one precomputed disparity: ``<folder>/<frame_id>.npy`` (preferred) or ``.pfm``.

    folder : folder of per-frame disparities (pixels of the rectified left image).
    frame_id : the frame's id (file stem).
    shape : expected ``(h, w)``.

    Returns (h, w) float32, pixels; NaN where the file holds NaN, inf or <= 0.
    """
    folder = Path(folder)
    npy, pfm = folder / f"{frame_id}.npy", folder / f"{frame_id}.pfm"
    if npy.is_file():
        try:
            d = np.load(npy, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise ValueError(f"{npy}: cannot read disparity ({exc})") from None
        path = npy
    elif pfm.is_file():
        d = read_pfm(pfm)
        path = pfm
    else:
        raise ValueError(
            f"{npy}: no precomputed disparity for frame {frame_id} (looked for {npy.name} and {pfm.name} in {folder})"
        )
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[..., 0]
    if d.shape != tuple(shape):
        raise ValueError(f"{path}: disparity is {d.shape}, expected (h, w) = {tuple(shape)}")
    if not np.issubdtype(d.dtype, np.number) or np.iscomplexobj(d):
        raise ValueError(f"{path}: disparity must be a real numeric array; got dtype {d.dtype}")
    d = d.astype(np.float32)
    with np.errstate(invalid="ignore"):
        d[~np.isfinite(d) | (d <= 0)] = np.nan
    return d


def read_pfm(path: str | Path) -> np.ndarray:
    """Read a PFM image (``Pf`` gray or ``PF`` colour) as float32, top row first."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ValueError(f"{path}: cannot read ({exc.strerror})") from None
    head = re.match(rb"(P[fF])\s+(\d+)\s+(\d+)\s+([-+0-9.eE]+)\s", data)
    if head is None:
        raise ValueError(f"{path}: not a PFM file (bad header; expected 'Pf' or 'PF', width, height, scale)")
    kind = head.group(1).decode("ascii")
    w, h = int(head.group(2)), int(head.group(3))
    try:
        scale = float(head.group(4))
    except ValueError:
        raise ValueError(f"{path}: not a PFM file (bad scale {head.group(4)!r})") from None
    pos = head.end()
    if w <= 0 or h <= 0 or scale == 0:
        raise ValueError(f"{path}: bad PFM header (width {w}, height {h}, scale {scale})")
    c = 3 if kind == "PF" else 1
    dtype = np.dtype("<f4" if scale < 0 else ">f4")
    n = w * h * c
    if len(data) - pos < n * 4:
        raise ValueError(f"{path}: truncated PFM ({len(data) - pos} data bytes, expected {n * 4})")
    arr = np.frombuffer(data, dtype=dtype, count=n, offset=pos).astype(np.float32)
    arr = arr.reshape((h, w, c) if c == 3 else (h, w))
    return np.ascontiguousarray(arr[::-1])


def write_pfm(path: str | Path, image: np.ndarray) -> None:
    """Write an (h, w) or (h, w, 3) float image as little-endian PFM (top row first in ``image``)."""
    from reconstruct.io import atomic_path

    image = np.asarray(image, dtype="<f4")
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
        raise ValueError(f"write_pfm needs an (h, w) or (h, w, 3) array; got shape {image.shape}")
    kind = "PF" if image.ndim == 3 else "Pf"
    header = f"{kind}\n{image.shape[1]} {image.shape[0]}\n-1.0\n".encode("ascii")
    with atomic_path(path) as tmp:
        tmp.write_bytes(header + np.ascontiguousarray(image[::-1]).tobytes())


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


class _Geometry(NamedTuple):
    calib: Calibration
    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray


def _rectify_geometry(calib: Calibration) -> _Geometry:
    """``cv2.stereoRectify`` of a non-rectified rig: rectified calibration and OpenCV's R1, R2, P1, P2."""
    import cv2

    _check_baseline(calib)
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
        raise ValueError(
            "rectify_pair: the rig is vertical (baseline mostly along y); only horizontal rigs are supported"
        )
    if P2[0, 3] >= 0:
        raise ValueError(
            "rectify_pair: the right camera is left of the left camera (baseline along -x); "
            "swap the images and invert T_left_right"
        )
    K_new = np.asarray(P1[:3, :3], dtype=np.float64).copy()
    T_new = np.eye(4)
    T_new[0, 3] = -float(P2[0, 3]) / float(P2[0, 0])
    calib_r = Calibration(
        width=calib.width, height=calib.height, K_left=K_new, K_right=K_new.copy(), T_left_right=T_new
    )
    return _Geometry(calib_r, R1, R2, P1, P2)


def rectified_calibration(calib: Calibration) -> Calibration:
    """The calibration of the rectified pair :func:`rectify_pair` produces (``calib`` itself when rectified)."""
    return calib if is_rectified(calib) else _rectify_geometry(calib).calib


def rectify_pair(left: np.ndarray, right: np.ndarray, calib: Calibration) -> Rectified:
    """Rectify a stereo pair (no-op when the calibration is already rectified).

    Uses ``cv2.stereoRectify`` (zero-disparity principal points, ``alpha=0``:
    only valid pixels) and ``cv2.initUndistortRectifyMap`` with no lens
    distortion (dataset images are undistorted).  Points triangulated from
    the rectified pair are in the *rectified* left camera frame; map them to
    the original left camera frame with ``X = R_orig_rect @ X_rect``
    (:func:`frame_cloud` does this).

    left, right : (h, w[, 3]) uint8 images of the calibration's size.
    Returns a :class:`Rectified`.
    """
    import cv2

    left, right = _check_pair(left, right)
    _check_calib_size(left.shape, calib, "left image")
    _check_baseline(calib)
    if is_rectified(calib):
        return Rectified(left, right, calib, np.eye(3), None)
    geo = _rectify_geometry(calib)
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
        raise ValueError("frame_cloud got scores but no mask; scores are per instance id of the mask")
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != (h, w):
            raise ValueError(f"mask is {mask.shape}, the left image is {(h, w)}")
        if not np.issubdtype(mask.dtype, np.integer):
            raise ValueError(f"mask must hold integer instance ids; got dtype {mask.dtype}")
        if mask.size and mask.min() < 0:
            raise ValueError("mask holds negative instance ids; 0 is background, seeds are >= 1")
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
            raise ValueError(f"disparity is {disp.shape}, the left image is {(h, w)}")
        disp = disp.copy()
        with np.errstate(invalid="ignore"):
            disp[~np.isfinite(disp) | (disp <= 0)] = np.nan
    elif config.backend == "precomputed":
        if frame_id is None:
            raise ValueError(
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
        raise ValueError(f"scores has no confidence for mask instance {missing[0]}{more}")
    vals = np.array([float(scores[int(i)]) for i in ids], dtype=np.float32)
    bad = ~((vals >= 0) & (vals <= 1))
    if bad.any():
        raise ValueError(f"score of instance {int(ids[bad][0])} is {vals[bad][0]}, outside [0, 1]")
    return vals
