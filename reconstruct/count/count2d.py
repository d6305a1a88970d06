"""The 2D count baseline of the paper's "Benefits of 3D Data over 2D".

Per image, the number of seed instances the segmentation finds. For the
single-image extrapolation the paper takes views 90 degrees apart around the
panicle and only panicles that are whole inside all four frames; this module
picks the four views closest to 0, 90, 180 and 270 degrees of azimuth about
the panicle axis (on the ring of the first frame) and flags whether the
panicle lies wholly inside each (no seed pixel within ``border_px`` of the
image border).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reconstruct.camera import optical_axes_point
from reconstruct.io import Panicle
from reconstruct.segment import SegmentConfig, frame_instances


@dataclass(frozen=True)
class Count2DConfig:
    """2D baseline settings."""

    min_confidence: float = 0.5
    """Instances below this confidence are not counted."""
    border_px: int = 2
    """A seed pixel this close to the border means the panicle is cut by the frame."""


def view_azimuths(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth (rad) of each camera centre about the panicle axis, and each camera's height along it.

    The axis passes through the point closest to all optical axes, along the
    mean of the cameras' "up" directions (-y in OpenCV).
    """
    c = optical_axes_point(poses)
    up = -poses[:, :3, 1].mean(axis=0)
    up /= np.linalg.norm(up)
    ref = poses[0, :3, 3] - c
    ref -= up * (ref @ up)
    ref /= np.linalg.norm(ref)
    side = np.cross(up, ref)
    rel = poses[:, :3, 3] - c
    return np.arctan2(rel @ side, rel @ ref), rel @ up


def views_90(poses: np.ndarray) -> list[int]:
    """Indices of the four views closest to 0/90/180/270 degrees, on the ring of frame 0."""
    return _quarter_views(*view_azimuths(poses))


def _quarter_views(az: np.ndarray, h: np.ndarray) -> list[int]:
    """:func:`views_90` from each view's azimuth (rad) and height (:func:`view_azimuths`)."""
    spread = np.ptp(h) if len(h) > 1 else 0.0
    same_ring = np.abs(h - h[0]) <= 0.25 * spread + 1e-9
    cand = np.nonzero(same_ring)[0]
    out = []
    for target in (0.0, 0.5 * np.pi, np.pi, 1.5 * np.pi):
        d = np.abs(np.angle(np.exp(1j * (az[cand] - target))))
        out.append(int(cand[np.argmin(d)]))
    return out


def image_count(mask: np.ndarray, scores: dict[int, float], config: Count2DConfig) -> int:
    """Seed instances with confidence >= ``min_confidence`` in one mask."""
    ids = np.unique(mask[mask != 0])  # the seed pixels only: a few per cent of the image
    return int(sum(1 for i in ids if scores.get(int(i), 0.0) >= config.min_confidence))


def fully_inside(mask: np.ndarray, border_px: int) -> bool:
    """True when no seed pixel touches the image border band."""
    b = max(1, int(border_px))
    return not (mask[:b].any() or mask[-b:].any() or mask[:, :b].any() or mask[:, -b:].any())


def count2d(
    panicle: Panicle, segment_config: SegmentConfig | None = None, config: Count2DConfig | None = None
) -> dict:
    """The ``count2d.json`` object of one panicle (per-image counts, the four 90-degree views).

    Parameters
    ----------
    panicle : Panicle
        A loaded panicle (`reconstruct.io.load_panicle`).
    segment_config : SegmentConfig, optional
        How `reconstruct.segment.frame_instances` finds the seed instances of a frame.
    config : Count2DConfig, optional
    """
    config = config or Count2DConfig()
    per_image, inside = {}, {}
    for fid in panicle.frame_ids:
        seg = frame_instances(panicle, fid, segment_config)
        per_image[fid] = image_count(seg.mask, seg.scores, config)
        inside[fid] = fully_inside(seg.mask, config.border_px)
    az, h = view_azimuths(panicle.poses)
    idx = _quarter_views(az, h)
    ids = [panicle.frame_ids[i] for i in idx]
    return {
        "per_image": per_image,
        "views_90": ids,
        "azimuth_deg": [float(np.degrees(az[i])) for i in idx],
        "counts_90": [per_image[f] for f in ids],
        "fully_visible_90": [inside[f] for f in ids],
        "all_fully_visible": bool(all(inside[f] for f in ids)),
        "config": {"min_confidence": config.min_confidence, "border_px": config.border_px},
    }
