"""Per-frame point clouds: one stereo pair (or depth map) -> a labelled cloud in the left camera frame.

A stereo pair from a calibrated rig becomes a coloured point cloud in the
**left camera frame** (OpenCV: x right, y down, z forward, metres), each
point labelled with the seed instance of the left-image mask it came from
and that instance's confidence (:func:`frame_cloud`; :func:`depth_frame_cloud`
does the same from a depth map).  :func:`frame_clouds` makes every frame's cloud of a panicle and
caches them, one ``.npz`` per frame (:func:`save_frame_cloud`, :func:`load_frame_cloud`) in a folder
named after the settings they depend on (:func:`frames_key`), so that every ablation variant, the
noise harness and a resumed run reuse them.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Protocol

import numpy as np

from reconstruct import camera as cam
from reconstruct.check import DatasetError, InputError
from reconstruct.io import (
    Calibration,
    Panicle,
    atomic_path,
    load_depth,
    load_disparity,
    monocular_problem,
)
from reconstruct.monocular import MonocularConfig, check_pairs, choose_pairs, monocular_depth
from reconstruct.provenance import config_dict
from reconstruct.rectify import Rectified, check_calib_size, check_pair, rectify_pair
from reconstruct.segment import SegmentConfig, frame_instances, scores_at
from reconstruct.stereo import (
    StereoConfig,
    bright_pixels,
    depth_from_disparity,
    disparity_in_roi,
    disparity_range,
)
from reconstruct.units import RECORD_SUFFIX, unit_key, write_record

log = logging.getLogger(__name__)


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
        """Number of points."""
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
    calib : the rig; a non-rectified one is rectified first (:func:`reconstruct.rectify.rectify_pair`)
        and the points are mapped back to the original left camera frame.
    frame_index : stored in :attr:`FrameCloud.frame`.
    mask : (h, w) int seed instance ids of the left image (0 = background), or None (no seeds).
    scores : instance id -> confidence in [0, 1]; None gives every instance 1.0.
        Every id in ``mask`` needs a score.
    config : :class:`~reconstruct.stereo.StereoConfig` (defaults: SGBM, [0, 128) px).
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
    left, right = check_pair(left, right)
    check_calib_size(left.shape, calib, "left image")
    h, w = left.shape[:2]
    mask = _checked_mask(mask, scores, (h, w))
    rect = rectify_pair(left, right, calib)
    bright = bright_pixels(rect.left, config.min_intensity) if config.min_intensity > 0 else None
    config, max_depth = _fit_disparity_range(config, rect.calib)
    disp = _frame_disparity(rect, config, bright, disparity, frame_id, (h, w))
    z = depth_from_disparity(disp, rect.calib)
    rows, cols = np.nonzero(_kept_pixels(z, config, max_depth, bright))
    K = np.asarray(rect.calib.K_left, dtype=np.float64)
    pts = cam.backproject_pixels(rows, cols, z[rows, cols].astype(np.float64), K)
    colors = rect.left[rows, cols]
    if colors.ndim == 1:
        colors = np.repeat(colors[:, None], 3, axis=1)
    pts, colors, pix = _to_original_frame(pts, colors, rows, cols, rect, calib)
    inst, score = _instance_labels(mask, scores, pix)
    return FrameCloud(
        points=pts.astype(np.float32),
        colors=np.ascontiguousarray(colors, dtype=np.uint8),
        pixels=pix,
        frame=int(frame_index),
        instance=inst,
        score=score,
    )


# ------------------------------------------------------------------ steps of frame_cloud


def _checked_mask(mask: np.ndarray | None, scores: dict | None, size: tuple[int, int]) -> np.ndarray | None:
    """``mask`` as an array after checking it: (h, w) = ``size``, integer ids >= 0; scores need a mask."""
    if scores is not None and mask is None:
        raise InputError("frame_cloud got scores but no mask; scores are per instance id of the mask")
    if mask is None:
        return None
    mask = np.asarray(mask)
    if mask.shape != size:
        raise InputError(f"mask is {mask.shape}, the left image is {size}")
    if not np.issubdtype(mask.dtype, np.integer):
        raise InputError(f"mask must hold integer instance ids; got dtype {mask.dtype}")
    if mask.size and mask.min() < 0:
        raise InputError("mask holds negative instance ids; 0 is background, seeds are >= 1")
    return mask


def _fit_disparity_range(config: StereoConfig, rcal: Calibration) -> tuple[StereoConfig, float | None]:
    """``(config, max depth or None)`` with ``depth_range_m`` turned into the rectified rig's disparities.

    Without ``depth_range_m`` the config is returned as it is; with it, ``z_far``
    is the largest depth kept unless ``max_depth_m`` is set.
    """
    max_depth = config.max_depth_m
    if config.depth_range_m is not None:
        lo, n = disparity_range(rcal, *config.depth_range_m)
        if max_depth is None:
            max_depth = float(config.depth_range_m[1])
        config = replace(config, min_disparity=lo, num_disparities=n, depth_range_m=None)
    return config, max_depth


def _frame_disparity(
    rect: Rectified,
    config: StereoConfig,
    bright: np.ndarray | None,
    disparity: np.ndarray | None,
    frame_id: str | None,
    size: tuple[int, int],
) -> np.ndarray:
    """(h, w) float32 disparity of the rectified left image, NaN invalid.

    The one given (``disparity``, values <= 0 made NaN), else the precomputed
    file of ``frame_id``, else SGBM (:func:`reconstruct.stereo.disparity_in_roi`).
    """
    if disparity is not None:
        disp = np.asarray(disparity, dtype=np.float32)
        if disp.shape != size:
            raise InputError(f"disparity is {disp.shape}, the left image is {size}")
        disp = disp.copy()
        with np.errstate(invalid="ignore"):
            disp[~np.isfinite(disp) | (disp <= 0)] = np.nan
        return disp
    if config.backend == "precomputed":
        if frame_id is None:
            raise InputError(
                "frame_cloud with backend='precomputed' needs frame_id (the <frame_id>.npy file stem) "
                "or disparity"
            )
        return load_disparity(config.disparity_dir, frame_id, size)
    return disparity_in_roi(rect.left, rect.right, config, bright)


def _kept_pixels(
    z: np.ndarray, config: StereoConfig, max_depth: float | None, bright: np.ndarray | None
) -> np.ndarray:
    """(h, w) bool: finite depth in ``[min_depth_m, max_depth]``, bright, on the ``stride`` grid."""
    keep = np.isfinite(z) & (z >= config.min_depth_m)
    if max_depth is not None:
        keep &= z <= max_depth
    if bright is not None:
        keep &= bright
    if config.stride > 1:
        grid = np.zeros_like(keep)
        grid[:: config.stride, :: config.stride] = True
        keep &= grid
    return keep


def _to_original_frame(
    pts: np.ndarray,
    colors: np.ndarray,
    rows: np.ndarray,
    cols: np.ndarray,
    rect: Rectified,
    calib: Calibration,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points of the rectified left camera in the original one, and the original pixel of each.

    pts, colors : (n, 3) points and colours of the rectified pixels ``(rows, cols)``.
    Without rectification (``rect.map_left`` None) nothing changes; otherwise
    points that project outside the original image are dropped (with their colours).
    Returns ``(points (m, 3) float64, colors (m, 3), pixels (m, 2) int64 (row, col))``.
    """
    if rect.map_left is None:
        return pts, colors, np.stack([rows, cols], axis=1).astype(np.int64)
    h, w = calib.height, calib.width
    pts = pts @ rect.R_orig_rect.T
    K0 = np.asarray(calib.K_left, dtype=np.float64)
    u = K0[0, 0] * pts[:, 0] / pts[:, 2] + K0[0, 1] * pts[:, 1] / pts[:, 2] + K0[0, 2]
    v = K0[1, 1] * pts[:, 1] / pts[:, 2] + K0[1, 2]
    pc = np.rint(u).astype(np.int64)
    pr = np.rint(v).astype(np.int64)
    inside = (pc >= 0) & (pc < w) & (pr >= 0) & (pr < h)
    pts, colors, pr, pc = pts[inside], colors[inside], pr[inside], pc[inside]
    return pts, colors, np.stack([pr, pc], axis=1)


def _instance_labels(
    mask: np.ndarray | None, scores: dict[int, float] | None, pix: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``(instance (n,) int32, score (n,) float32)`` of the points at pixels ``pix`` (0, 0.0 off seeds).

    Every instance of ``mask`` needs a score in [0, 1] (:func:`_check_scores`).
    """
    n = len(pix)
    if mask is None:
        return np.zeros(n, dtype=np.int32), np.zeros(n, dtype=np.float32)
    inst = mask[pix[:, 0], pix[:, 1]].astype(np.int32)
    _check_scores(np.unique(mask[mask != 0]), scores)  # unique of the seed pixels only: a few per cent
    return inst, scores_at(inst, scores).astype(np.float32)


def _check_scores(ids: np.ndarray, scores: dict[int, float] | None) -> None:
    """Refuse ``scores`` that lack one of the instance ``ids`` or hold a confidence outside [0, 1].

    A confidence is checked as the float32 it is stored as.
    """
    if scores is None:
        return
    missing = [int(i) for i in ids if int(i) not in scores]
    if missing:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        raise InputError(f"scores has no confidence for mask instance {missing[0]}{more}")
    vals = np.array([float(scores[int(i)]) for i in ids], dtype=np.float32)
    bad = ~((vals >= 0) & (vals <= 1))
    if bad.any():
        raise InputError(f"score of instance {int(ids[bad][0])} is {vals[bad][0]}, outside [0, 1]")


# ------------------------------------------------------------------ per-frame clouds


def save_frame_cloud(path: Path, fc: FrameCloud) -> None:
    """Write a frame cloud to ``path`` (``.npz``, uncompressed), atomically.

    Arrays ``points``, ``colors``, ``pixels``, ``frame`` (int64 scalar),
    ``instance`` and ``score``, in this order, as :func:`numpy.savez` writes
    them: the cache's bytes are part of a run's fingerprint.
    """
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


def load_frame_cloud(path: Path) -> FrameCloud:
    """Read a frame cloud written by :func:`save_frame_cloud` (the file is opened here, so that a
    damaged one is closed again when numpy refuses it)."""
    with open(path, "rb") as fh, np.load(fh) as z:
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
    """A :class:`FrameCloud` from a depth map of the left image (no stereo).

    Parameters
    ----------
    left : (h, w, 3) RGB or (h, w) gray uint8, the image the depth map belongs to.
    depth : (h, w) float, metres along the optical axis; 0 or NaN = no point.
    K : (3, 3) camera matrix of the left camera.
    frame_index : stored in :attr:`FrameCloud.frame`.
    mask : (h, w) int seed instance ids (0 = background), or None (no seeds).
    scores : instance id -> confidence; None gives every instance 1.0, and an
        instance missing from ``scores`` gets 0.0 (:func:`reconstruct.segment.scores_at`).
    """
    pts, pix = cam.backproject_depth(depth, K)
    r, c = pix[:, 0], pix[:, 1]
    inst = mask[r, c].astype(np.int32) if mask is not None else np.zeros(len(pts), np.int32)
    score = scores_at(inst, scores).astype(np.float32)
    colors = left[r, c] if left.ndim == 3 else np.repeat(left[r, c][:, None], 3, axis=1)
    return FrameCloud(
        points=pts.astype(np.float32),
        colors=colors.astype(np.uint8),
        pixels=pix.astype(np.int64),
        frame=int(frame_index),
        instance=inst,
        score=score,
    )


class FrameSettings(Protocol):
    """The settings a frame cloud depends on; a :class:`reconstruct.config.PipelineConfig` has them."""

    @property
    def stereo(self) -> StereoConfig:
        """Stereo matching (its disparity range is fitted to the panicle when ``fit_depth_range``)."""

    @property
    def segment(self) -> SegmentConfig:
        """Seed instances: the dataset's masks or the built-in segmenter."""

    @property
    def fit_depth_range(self) -> bool:
        """Fit the stereo disparity range to the depth range the poses imply."""

    @property
    def depth_dir(self) -> Path | None:
        """Per-frame depth maps ``<depth_dir>/<frame id>.npy`` used instead of stereo, or None."""

    @property
    def monocular(self) -> MonocularConfig:
        """How frames of a capture without a right camera are paired (:mod:`reconstruct.monocular`)."""


# ------------------------------------------------------------------ the frames of a panicle


def weights_digest(model: str | None) -> str:
    """SHA-256 of the learned segmenter's weights file (``model``, None = the shipped one); ``missing``
    where there is none (loading it then fails with its own message)."""
    from reconstruct.segment.config import shipped_weights

    path = Path(model) if model is not None else shipped_weights()
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else "missing"


def frames_key(config: FrameSettings, *, monocular: bool = False, objects: bool = False) -> str:
    """Short hash of the settings a frame cloud depends on (stereo, segmentation; for a ``monocular``
    capture the pairing too; whether ``objects`` masks cut the background), naming its cache folder.

    Without either flag the key is what it was before they existed, so existing caches stay valid.
    """
    settings = {
        "stereo": config_dict(config.stereo),
        "segment": config_dict(config.segment),
        "fit_depth_range": config.fit_depth_range,
        "depth_dir": str(config.depth_dir),
    }
    if monocular:
        settings["monocular"] = config_dict(config.monocular)
    if objects:
        settings["object_masks"] = True
    if config.segment.segmenter == "learned":  # the weights are an input: a retrained file is another key
        settings["segmenter_weights"] = weights_digest(config.segment.model)
    text = json.dumps(settings, sort_keys=True, default=str)
    return hashlib.sha1(text.encode()).hexdigest()[:12]


def frame_clouds(
    panicle: Panicle,
    config: FrameSettings,
    cache_dir: Path | None = None,
    progress: Callable[[], None] | None = None,
    only: Sequence[int] | None = None,
) -> list[FrameCloud]:
    """Stereo clouds of every frame (left camera frame), from the cache when present.

    The cache lives in ``cache_dir/<frames_key(config)>/<frame id>.npz``, so
    runs with other stereo or segmentation settings never read each other's
    clouds. Frames without valid depth or without seeds are kept (empty or
    seedless) with a warning; the caller decides whether enough frames remain.
    ``only``: the indices of the frames to make (and return), e.g. one chunk
    of a panicle's frames per worker; the cache is the same.
    """
    mono = panicle.calib.monocular and config.depth_dir is None
    if mono and config.stereo.backend != "sgbm":
        raise DatasetError(monocular_problem(panicle.root / "calib.json"))
    if cache_dir is not None:
        cache_dir = Path(cache_dir) / frames_key(config, monocular=mono, objects=panicle.has_objects)
    stereo = config.stereo
    pairs = None
    if mono:
        pairs = choose_pairs(panicle.poses, config.monocular)
        check_pairs(panicle, pairs, config.monocular, warn=only is None or 0 in only)
    elif config.fit_depth_range and stereo.backend == "sgbm":
        stereo = _fitted_stereo(panicle, stereo)
    if stereo.backend == "sgbm":
        _check_stereo_size(panicle, stereo, mono)
    key = None if cache_dir is None else unit_key({"frames": cache_dir.name}, [panicle.root])
    out = []
    stale = []
    for i, fid in enumerate(panicle.frame_ids):
        if only is not None and i not in only:
            continue
        path = cache_dir / f"{fid}.npz" if cache_dir else None
        fc = None if path is None else _cached_frame_cloud(path, key, stale)
        if fc is None:
            try:
                fc = (
                    _make_frame_cloud(panicle, i, config, stereo)
                    if pairs is None
                    else _monocular_frame_cloud(panicle, i, pairs[i], config)
                )
            except DatasetError:
                raise
            except InputError as exc:  # a stage's message names its argument; say which capture it was
                if str(exc).startswith("rectify_pair"):  # the rig itself
                    raise DatasetError(f"{panicle.root / 'calib.json'}: {exc}") from None
                raise DatasetError(f"{panicle.root}: frame {fid}: {exc}") from None
            if path is not None:
                save_frame_cloud(path, fc)
                write_record(path.with_suffix(RECORD_SUFFIX), key, [path])
        out.append(fc)
        if len(fc.points) == 0:
            log.warning("%s frame %s: no valid disparity; frame skipped", panicle.id, fid)
        elif not np.any(fc.instance > 0) and (panicle.has_masks or not mono):
            log.warning("%s frame %s: no seeds in this frame", panicle.id, fid)
        if progress:
            progress()
    if stale:
        log.warning(
            "%s: %d cached frame cloud(s) cannot be reused and were made again (first: frame %s, %s)",
            panicle.id,
            len(stale),
            *stale[0],
        )
    return out


def _fitted_stereo(panicle: Panicle, stereo: StereoConfig) -> StereoConfig:
    """``stereo`` with the disparity range of the depths the poses put the panicle at; a pose set no
    camera of which looks at the scene, or a rig that cannot be rectified, names its file."""
    try:
        zrange = cam.depth_range(panicle.poses)
    except InputError as exc:
        raise DatasetError(f"{panicle.root / 'poses.json'}: {exc}") from None
    try:
        return stereo.for_calibration(panicle.calib, zrange)
    except InputError as exc:  # the rig cannot be rectified
        raise DatasetError(f"{panicle.root / 'calib.json'}: {exc}") from None


def _check_stereo_size(panicle: Panicle, stereo: StereoConfig, mono: bool) -> None:
    """Refuse an SGBM search too large to allocate, before it is: full 8-path SGBM holds a width x
    height x disparities cost volume (int16, twice), which must fit the free memory; and no rig
    needs more disparities than the image is wide (a baseline in the wrong unit does)."""
    w, h = panicle.calib.width, panicle.calib.height
    if stereo.mode in ("hh", "hh4"):
        need = 2 * w * h * stereo.num_disparities * 2
        have = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else None
        if have and need > have:
            raise DatasetError(
                f"{panicle.root / 'calib.json'}: full 8-path SGBM (stereo.mode={stereo.mode}) of "
                f"{w}x{h} images over {stereo.num_disparities} disparities needs about "
                f"{need / 2**30:.1f} GiB, {have / 2**30:.1f} GiB are free; "
                "use stereo.mode=sgbm_3way (the default) or a narrower depth range"
            )
    if not mono and stereo.num_disparities > w:
        raise DatasetError(
            f"{panicle.root / 'calib.json'}: the stereo search spans {stereo.num_disparities} disparities, "
            f"more than the image is wide ({w} px): is the baseline of T_left_right in "
            "metres, and are the poses' distances to the panicle right?"
        )


def _cached_frame_cloud(path: Path, key: str, stale: list) -> FrameCloud | None:
    """The frame cloud cached at ``path`` when its record (``<frame id>.record.json``) holds ``key``
    (same settings, inputs and code) and it reads back whole; else None, noting why in ``stale``.

    Only the record's key is compared, not the cloud's hash: a paper-tier frame cloud is tens of MB,
    read by every unit, and a damaged ``.npz`` fails to load (zip CRC) anyway.
    """
    record = path.with_suffix(RECORD_SUFFIX)
    if not path.is_file():
        return None
    try:
        same = json.loads(record.read_text()).get("key") == key
    except (OSError, ValueError, AttributeError):
        same = False
    if not same:
        stale.append((path.stem, "made with other inputs or code, or unfinished"))
        return None
    try:
        return load_frame_cloud(path)
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        stale.append((path.stem, "damaged"))
        return None


def _monocular_frame_cloud(panicle: Panicle, i: int, pairs: list[int], config: FrameSettings) -> FrameCloud:
    """The cloud of frame ``i`` of a capture without a right camera, from its stereo ``pairs``.

    Its seed instances are the dataset's masks when there are any; without, the frame has no
    seeds: the built-in segmenter is tuned to flash-lit panicles, not to whatever else a
    monocular capture shows.  Background pixels of the object mask are dropped.
    """
    fid = panicle.frame_ids[i]
    seg = frame_instances(panicle, fid, config.segment) if panicle.has_masks else None
    depth = monocular_depth(panicle, i, pairs, config.stereo, config.monocular, panicle.load_object(fid))
    return depth_frame_cloud(
        panicle.load_left(fid),
        depth,
        panicle.calib.K_left,
        frame_index=i,
        mask=None if seg is None else seg.mask,
        scores=None if seg is None else seg.scores,
    )


def _make_frame_cloud(panicle: Panicle, i: int, config: FrameSettings, stereo: StereoConfig) -> FrameCloud:
    """The cloud of frame ``i``: its seed instances, then stereo (``stereo``) or its depth map.

    ``stereo`` is ``config.stereo`` with the disparity range fitted to the panicle.
    """
    fid = panicle.frame_ids[i]
    if not panicle.right_path(fid).is_file() and stereo.backend == "sgbm" and config.depth_dir is None:
        raise DatasetError(
            f"{panicle.right_path(fid)}: missing right image; stereo needs both images "
            "(or give --disparity-dir with precomputed disparities)"
        )
    seg = frame_instances(panicle, fid, config.segment)
    left = panicle.load_left(fid)
    if config.depth_dir is not None:
        depth = load_depth(Path(config.depth_dir), fid, left.shape[:2])
        fc = depth_frame_cloud(
            left, depth, panicle.calib.K_left, frame_index=i, mask=seg.mask, scores=seg.scores
        )
    else:
        right = panicle.load_right(fid) if stereo.backend == "sgbm" else left
        fc = frame_cloud(
            left,
            right,
            panicle.calib,
            frame_index=i,
            mask=seg.mask,
            scores=seg.scores,
            config=stereo,
            frame_id=fid,
        )
    return on_object(fc, panicle.load_object(fid))


def on_object(fc: FrameCloud, obj: np.ndarray | None) -> FrameCloud:
    """``fc`` without the points whose pixel is background in the object mask ``obj`` (None: all kept)."""
    if obj is None:
        return fc
    keep = obj[fc.pixels[:, 0], fc.pixels[:, 1]]
    if keep.all():
        return fc
    return FrameCloud(
        points=fc.points[keep],
        colors=fc.colors[keep],
        pixels=fc.pixels[keep],
        frame=fc.frame,
        instance=fc.instance[keep],
        score=fc.score[keep],
    )
