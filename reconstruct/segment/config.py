"""The segmenters' settings and result: :class:`SegmentConfig`, :class:`Segmentation`, :func:`scores_at`."""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import NamedTuple

import numpy as np

from reconstruct.check import InputError


def shipped_weights() -> Path:
    """The learned segmenter's shipped weights: ``reconstruct/segment/weights/seednet.pt``."""
    return Path(str(resources.files("reconstruct.segment").joinpath("weights/seednet.pt")))


SEGMENTERS = ("classical", "learned")
"""The built-in segmenters: the classical one (:mod:`reconstruct.segment.classical`, the default) and
the network trained on the suite's synthetic frames (:mod:`reconstruct.segment.learned`)."""


@dataclass(frozen=True)
class SegmentConfig:
    """Which segmenter runs, and the parameters of the classical one (all lengths scale with the seed
    radius)."""

    use_dataset_masks: bool = True
    """:func:`frame_instances` reads ``masks/<id>.png`` (+ scores) when the dataset has it;
    False always runs the built-in segmenter."""
    segmenter: str = "classical"
    """The built-in segmenter (:data:`SEGMENTERS`): ``classical`` (the default) or ``learned``."""
    model: str | None = None
    """Weights file of the ``learned`` segmenter; None = the weights shipped with the package
    (:data:`reconstruct.segment.learned.SHIPPED_WEIGHTS`)."""
    seed_radius_px: float | None = None
    """Expected image radius of a full seed, pixels; None estimates it per image
    (:func:`estimate_seed_radius`)."""
    radius_search_px: tuple[int, int] = (2, 16)
    """Opening-disc radii (pixels) searched by the granulometry when estimating the radius."""
    granulometry_to_radius: float = 1.3
    """Seed radius / granulometry peak radius.  A grey opening removes a dome
    before the disc reaches the dome's outline, so the peak radius is smaller
    than the seed's; the ratio was measured on the synthetic tiers
    (``docs/notes/segment.md``)."""
    background_level: int = 25
    """Foreground: max over RGB >= this grey level (the flash background is black,
    sensor noise stays below ~10)."""
    green_ratio_max: float = 0.05
    """Pixels with ``(G - R) / max(RGB)`` above this are stem or branch, not seed."""
    chroma_min: float = 0.04
    """Pixels with ``(max - min) / max`` of RGB below this are grey (label, highlights) and not seed."""
    smooth_frac: float = 0.2
    """Gaussian sigma of the brightness smoothing, as a fraction of the seed radius."""
    core_rel: float = 0.7
    """A pixel is seed core when at least this fraction of the smoothed local
    maximum brightness within one seed diameter (crevices fall below)."""
    brightness_weight: float = 1.0
    """Weight of the relative brightness against the distance transform (in radii) in the
    watershed elevation."""
    peak_distance_frac: float = 0.4
    """Minimum distance between two seed markers, as a fraction of the seed radius."""
    min_area_frac: float = 0.15
    """Instances smaller than this fraction of ``pi r**2`` are dropped."""
    max_area_frac: float = 3.0
    """Instances larger than this fraction of ``pi r**2`` are dropped (label, merged clumps)."""
    expected_area_frac: float = 0.75
    """Typical core area of a full seed, as a fraction of ``pi r**2`` (score peak)."""
    min_score: float = 0.0
    """Instances scoring below this are dropped."""

    def __post_init__(self) -> None:
        """Refuse values the segmenter cannot use (:class:`InputError`, one line naming the field)."""
        if self.segmenter not in SEGMENTERS:
            raise InputError(
                f"SegmentConfig.segmenter must be one of {', '.join(SEGMENTERS)}; got {self.segmenter!r}"
            )
        if self.seed_radius_px is not None and not self.seed_radius_px > 0:
            raise InputError(f"SegmentConfig.seed_radius_px must be > 0 or None; got {self.seed_radius_px}")
        lo, hi = self.radius_search_px
        if not 1 <= lo < hi:
            raise InputError(
                "SegmentConfig.radius_search_px must be (lo, hi) with 1 <= lo < hi; "
                f"got {self.radius_search_px}"
            )
        if not 0 < self.core_rel < 1:
            raise InputError(f"SegmentConfig.core_rel must be in (0, 1); got {self.core_rel}")
        if not 0 <= self.min_area_frac < self.max_area_frac:
            raise InputError(
                "SegmentConfig needs 0 <= min_area_frac < max_area_frac; "
                f"got {self.min_area_frac}, {self.max_area_frac}"
            )
        if not 0 <= self.min_score <= 1:
            raise InputError(f"SegmentConfig.min_score must be in [0, 1]; got {self.min_score}")


class Segmentation(NamedTuple):
    """Seed instances of one image."""

    mask: np.ndarray
    """(h, w) int32 instance ids, 0 = background; ids are 1..n, contiguous."""
    scores: dict[int, float]
    """Instance id -> confidence in [0, 1], one entry per id in ``mask``."""


def relabel(labels: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Keep the listed ids of ``labels`` and number them 1..n in order; int32."""
    lut = np.zeros(int(labels.max()) + 1 if labels.size else 1, dtype=np.int32)
    lut[np.asarray(keep, dtype=np.int64)] = np.arange(1, len(keep) + 1, dtype=np.int32)
    return lut[labels]


def scores_at(instance: np.ndarray, scores: dict[int, float] | None) -> np.ndarray:
    """(n,) float64 confidence of each point's seed instance.

    instance : (n,) int instance ids, 0 (or below) = not a seed.
    scores : instance id -> confidence; None gives every instance 1.0.

    A point off the seeds scores 0, and so does one whose instance is missing from ``scores``.  The
    lookup is one ``searchsorted`` of the points' ids in the sorted ids of ``scores``.
    """
    inst = np.asarray(instance).astype(np.int64, copy=False)
    if scores is None:
        return np.where(inst > 0, 1.0, 0.0)
    keys = np.fromiter((int(k) for k in scores), np.int64, len(scores))
    vals = np.fromiter((float(v) for v in scores.values()), np.float64, len(scores))
    order = np.argsort(keys)
    keys, vals = keys[order], vals[order]
    out = np.zeros(len(inst))
    if len(keys):
        pos = np.clip(np.searchsorted(keys, inst), 0, len(keys) - 1)
        hit = (keys[pos] == inst) & (inst > 0)
        out[hit] = vals[pos[hit]]
    return out
