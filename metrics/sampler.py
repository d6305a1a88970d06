"""The seed sampler λ: K seeds per image along the image's vertical centre line.

The paper samples "K seeds per image along the center of the vertical axis
where the projections are cleanest".  Here a seed instance of the image's
mask is a candidate when

1. its confidence (``scores/<frame>.json``) is at least ``min_confidence``
   (an instance missing from the scores counts as confidence 0);
2. it has at least ``min_area_px`` pixels;
3. its centroid column lies in the band ``|u - W/2| <= band_frac * W``
   around the vertical centre line;
4. its patch (circle of radius ``r = clip(patch_radius_scale * sqrt(area / π),
   min_radius_px, max_radius_px)`` plus the context ring of
   :data:`metrics.patches.CONTEXT_PX`) lies inside the image;
5. where the panicle has an object mask (``object/<frame>.png``), its centre
   pixel (:func:`metrics.patches.centre_pixel` of the centroid) is object: a
   "seed" on the backdrop is a segmentation error, not part of what is scored.
   Without an object mask (the synthetic data) this filter is absent and the
   draw is the same as before it existed.

K candidates are drawn without replacement (all of them when there are fewer
than K) with ``numpy.random.default_rng(SeedSequence([seed, frame_index]))``:
the draw depends only on the config's seed, the frame's index and the mask,
never on Python's ``hash`` or the order frames are visited.

Only the band's columns plus a margin of ``2 * max_radius_px`` are read from
the mask: a panicle's masks are its largest input, and with the default band the slab
is well under half of each mask (sizes in ``docs/notes/scoring.md``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import numpy as np

from metrics.patches import CONTEXT_PX
from reconstruct.check import InputError, shape_text


@dataclass(frozen=True)
class SamplerConfig:
    """Configuration of the seed sampler λ."""

    name: ClassVar[str] = "seeds"
    """What ``score.json`` calls this sampler (its ``"sampler"`` key)."""

    k: int = 10
    """Seeds sampled per image (the paper's K)."""

    min_confidence: float = 0.5
    """Smallest instance confidence (``scores/<frame>.json``) a candidate may have, in [0, 1]."""

    band_frac: float = 0.15
    """Half-width of the vertical band around the centre line x = W/2, as a fraction of the image width W."""

    patch_radius_scale: float = 1.5
    """Circle radius = this x the seed's equivalent radius sqrt(area / π), before clamping."""

    min_radius_px: float = 5.0
    """Smallest circle radius, pixels."""

    max_radius_px: float = 40.0
    """Largest circle radius, pixels."""

    min_area_px: int = 10
    """Instances with fewer mask pixels are segmentation crumbs, not seeds."""

    seed: int = 0
    """Base of the per-frame random streams (with the frame index, via numpy SeedSequence)."""

    def __post_init__(self):
        if isinstance(self.k, bool) or int(self.k) != self.k or self.k < 1:
            raise InputError(f"k must be an integer >= 1 seeds per image; got {self.k!r}")
        if not 0.0 <= self.min_confidence <= 1.0:
            raise InputError(f"min_confidence must be in [0, 1]; got {self.min_confidence!r}")
        if not 0.0 < self.band_frac <= 0.5:
            raise InputError(
                f"band_frac must be in (0, 0.5] (fraction of the image width); got {self.band_frac!r}"
            )
        if not self.patch_radius_scale > 0:
            raise InputError(f"patch_radius_scale must be > 0; got {self.patch_radius_scale!r}")
        if not 0 < self.min_radius_px <= self.max_radius_px:
            raise InputError(
                f"need 0 < min_radius_px <= max_radius_px; got {self.min_radius_px!r}, {self.max_radius_px!r}"
            )
        if int(self.min_area_px) != self.min_area_px or self.min_area_px < 1:
            raise InputError(f"min_area_px must be an integer >= 1; got {self.min_area_px!r}")
        if int(self.seed) != self.seed or self.seed < 0:
            raise InputError(f"seed must be an integer >= 0; got {self.seed!r}")


class SeedSample(NamedTuple):
    """One sampled seed of one image.

    instance : instance id in the mask.
    u, v : centroid of the instance's mask pixels (column, row), OpenCV pixel coordinates.
    radius_px : circle radius, pixels.
    area_px : mask pixels of the instance.
    confidence : its score.
    """

    instance: int
    u: float
    v: float
    radius_px: float
    area_px: int
    confidence: float


def instance_stats(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-instance ``(ids, area, mean column, mean row)`` of an (h, w) integer mask (0 = background).

    ids ascending (int64), area in pixels (int64), means in pixels (float64).
    """
    m = np.asarray(mask)
    if m.ndim != 2 or not np.issubdtype(m.dtype, np.integer):
        raise InputError(
            f"mask must be an (h, w) integer array of instance ids; got {m.dtype} {shape_text(m.shape)}"
        )
    w = m.shape[1]
    flat = np.ascontiguousarray(m).reshape(-1)
    at = np.flatnonzero(flat)  # seed pixels only: masks are mostly background
    if at.size == 0:
        z = np.zeros(0)
        return z.astype(np.int64), z.astype(np.int64), z, z.copy()
    lab = flat[at].astype(np.int64, copy=False)
    if lab.min() < 0:
        raise InputError("mask must hold instance ids >= 0 (0 = background)")
    rows = at // w
    cols = at - rows * w
    top = int(lab.max())
    if top < max(1 << 17, 4 * lab.size):  # dense ids (uint16 masks): count without sorting
        count = np.bincount(lab, minlength=top + 1)
        sx = np.bincount(lab, weights=cols, minlength=top + 1)
        sy = np.bincount(lab, weights=rows, minlength=top + 1)
        ids = np.flatnonzero(count)
        count, sx, sy = count[ids], sx[ids], sy[ids]
    else:
        ids, inv = np.unique(lab, return_inverse=True)
        count = np.bincount(inv, minlength=ids.size)
        sx = np.bincount(inv, weights=cols, minlength=ids.size)
        sy = np.bincount(inv, weights=rows, minlength=ids.size)
    return ids.astype(np.int64), count.astype(np.int64), sx / count, sy / count


def seed_radius(area_px: float, config: SamplerConfig) -> float:
    """Circle radius (px) for a seed of ``area_px`` pixels: scale * sqrt(area / π), clamped."""
    r = config.patch_radius_scale * math.sqrt(float(area_px) / math.pi)
    return float(min(max(r, config.min_radius_px), config.max_radius_px))


def frame_rng(config: SamplerConfig, frame_index: int) -> np.random.Generator:
    """The random stream of one frame: ``default_rng(SeedSequence([config.seed, frame_index]))``."""
    if int(frame_index) != frame_index or frame_index < 0:
        raise InputError(f"frame index must be an integer >= 0; got {frame_index!r}")
    return np.random.default_rng(np.random.SeedSequence([int(config.seed), int(frame_index)]))


def slab_columns(width: int, config: SamplerConfig) -> tuple[int, int]:
    """Columns ``[c0, c1)`` whose mask pixels the sampler reads: the band grown by 2 x max_radius_px."""
    grow = config.band_frac * width + 2.0 * config.max_radius_px
    return max(0, int(math.floor(width / 2.0 - grow))), min(width, int(math.ceil(width / 2.0 + grow)) + 1)


def _check_object(object_mask: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray | None:
    """The object mask as (h, w) bool of the seed mask's ``shape`` (None stays None)."""
    if object_mask is None:
        return None
    obj = np.asarray(object_mask)
    if obj.dtype != bool or obj.shape != shape:
        raise InputError(
            f"object_mask must be a {shape_text(shape)} bool array like the seed mask; "
            f"got {obj.dtype} {shape_text(obj.shape)}"
        )
    return obj


def _candidate_table(
    mask: np.ndarray,
    scores: Mapping[int, float],
    config: SamplerConfig,
    object_mask: np.ndarray | None = None,
) -> tuple[np.ndarray, ...]:
    """Columns (ids, u, v, radius, area, confidence) of the instances that pass λ's filters, by id."""
    m = np.asarray(mask)
    if m.ndim != 2:
        raise InputError(
            f"mask must be an (h, w) integer array of instance ids; got shape {shape_text(m.shape)}"
        )
    h, w = m.shape
    obj = _check_object(object_mask, (h, w))
    c0, c1 = slab_columns(w, config)
    ids, area, cu, cv = instance_stats(m[:, c0:c1])
    cu = cu + c0
    conf = np.array([float(scores.get(i, 0.0)) for i in ids.tolist()])
    radius = np.clip(
        config.patch_radius_scale * np.sqrt(area / np.pi), config.min_radius_px, config.max_radius_px
    )
    s = np.ceil(radius).astype(np.int64) + CONTEXT_PX  # patch half size, as metrics.patches.half_size
    x, y = np.floor(cu + 0.5).astype(np.int64), np.floor(cv + 0.5).astype(np.int64)
    ok = (
        (conf >= config.min_confidence)
        & (area >= config.min_area_px)
        & (np.abs(cu - w / 2.0) <= config.band_frac * w)
    )
    ok &= (x - s >= 0) & (y - s >= 0) & (x + s < w) & (y + s < h)
    cut = [m[:, c0]] if c0 > 0 else []
    if c1 < w:
        cut.append(m[:, c1 - 1])
    if cut:
        ok &= ~np.isin(ids, np.concatenate(cut))
    if obj is not None:  # the centre pixels of the rows still in are inside the image
        ok[ok] = obj[y[ok], x[ok]]
    return ids[ok], cu[ok], cv[ok], radius[ok], area[ok], conf[ok]


def _samples(table: tuple[np.ndarray, ...], rows) -> list[SeedSample]:
    """The :class:`SeedSample` of each row index in ``rows`` of a candidate table."""
    ids, cu, cv, radius, area, conf = table
    return [
        SeedSample(int(ids[j]), float(cu[j]), float(cv[j]), float(radius[j]), int(area[j]), float(conf[j]))
        for j in rows
    ]


def candidates(
    mask: np.ndarray,
    scores: Mapping[int, float],
    config: SamplerConfig,
    *,
    object_mask: np.ndarray | None = None,
) -> list[SeedSample]:
    """Every instance that passes λ's filters (confidence, area, band, patch inside, on the object), by id.

    Only the column slab of :func:`slab_columns` is read (the band plus a margin of twice
    the largest patch radius); an instance that reaches a cut edge of the slab is larger
    than any patch and is skipped.  ``object_mask`` : (h, w) bool, True = object, or None
    (no object filter).
    """
    table = _candidate_table(mask, scores, config, object_mask)
    return _samples(table, range(table[0].size))


def sample_seeds(
    mask: np.ndarray,
    scores: Mapping[int, float],
    config: SamplerConfig,
    rng_key: int,
    *,
    object_mask: np.ndarray | None = None,
) -> list[SeedSample]:
    """λ: up to ``config.k`` seeds of one image, deterministic in ``(config.seed, rng_key)``.

    Parameters
    ----------
    mask : (h, w) integer instance ids, 0 = background.
    scores : instance id -> confidence in [0, 1].
    config : :class:`SamplerConfig`.
    rng_key : the frame's index in its panicle (>= 0); seeds the frame's random stream.
    object_mask : (h, w) bool, True = object (``object/<frame>.png``), or None.  Seeds whose
        centre pixel is background are dropped before the draw, so K are still drawn where K
        are on the object.

    Returns the sampled seeds sorted by instance id (an empty list when no instance qualifies):
    ``candidates(...)[j]`` for ``j`` in ``sorted(rng.choice(len(candidates), k, replace=False))``.
    """
    rng = frame_rng(config, rng_key)
    table = _candidate_table(mask, scores, config, object_mask)
    n = table[0].size
    if n <= config.k:
        return _samples(table, range(n))
    return _samples(table, np.sort(rng.choice(n, size=config.k, replace=False)).tolist())
