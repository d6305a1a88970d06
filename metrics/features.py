"""The texture-feature sampler: patch centres at strong, well-spread corners, for captures without seed masks.

The seed sampler λ (:mod:`metrics.sampler`) needs a seed instance mask per image.  A capture that
has none (a museum bust, a fruit, any object photographed around) can still be scored by the same
αβ measures if the patches are centred where the photo has texture to compare: a patch on a flat
wall of colour has no gradient and says nothing about the reconstruction.  Here the centres of one
image are

1. the Shi–Tomasi corners of its grey left image (``cv2.goodFeaturesToTrack``: the smaller
   eigenvalue of the structure tensor summed over ``block_size`` x ``block_size`` pixels, 3 x 3
   non-maximum suppression, at least ``quality_level`` times the strongest corner of the region,
   and no two closer than ``min_distance_px``, the stronger kept);
2. taken only in the *region* of :func:`feature_region`: where the patch circle of radius
   ``radius_px`` lies wholly on the object (the object mask eroded by a disc of that radius) and
   the square patch with its context ring (:func:`metrics.patches.half_size`) lies inside the image;
   without an object mask, the whole image less that border;
3. when more than ``k`` corners qualify, ``k`` of them drawn without replacement with
   ``numpy.random.default_rng(SeedSequence([seed, frame_index]))``, as λ draws its seeds.

Why a draw and not the ``k`` strongest: the strongest corners of a photo crowd where its contrast
is highest (a specular highlight, the hard edge of a shadow), so the score would judge one small
part of the object; the quality level has already dropped the weak ones, and a uniform draw among
the rest spreads the patches over the object.  It also gives the sampler's seed the meaning it has
for λ: another seed scores another sample of the same capture.

Every patch has the same radius (a corner has no area to size it by), and no seed instance: the
samples are :class:`FeatureSample`, whose ``instance`` is 0 (the masks' background id), so the
per-seed table of :func:`metrics.panicle_score.score_panicle` keeps its columns with ``seed`` 0 in
every row; a row is told apart by its frame and centre (two centres are ``min_distance_px`` >= 1
apart).  Leave-one-view-out needs no instance: it leaves out the points of the scored view's frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import numpy as np

from metrics.patches import circle_mask, half_size
from reconstruct.check import InputError, shape_text


@dataclass(frozen=True)
class FeatureSamplerConfig:
    """Configuration of the texture-feature sampler (``--sampler features``)."""

    name: ClassVar[str] = "features"
    """What ``score.json`` calls this sampler (its ``"sampler"`` key)."""

    k: int = 10
    """Patches sampled per image at most, as λ's K (fewer where fewer corners qualify)."""

    radius_px: float = 10.0
    """Circle radius of every patch, pixels.  The default is a seed's circle at the synthetic tiers
    (seeds span 10-20 px; λ's circles are 1.5 x their equivalent radius)."""

    min_distance_px: float = 20.0
    """Smallest distance between two centres of one image, pixels (OpenCV's ``minDistance``).  Twice
    the default radius: no two circles share a pixel."""

    quality_level: float = 0.01
    """A corner must reach this fraction of the strongest corner response in the region, in (0, 1)
    (OpenCV's ``qualityLevel``; 0.01 is OpenCV's usual choice)."""

    block_size: int = 3
    """Side of the window the structure tensor is summed over, pixels (OpenCV's ``blockSize``, whose
    default is 3)."""

    seed: int = 0
    """Base of the per-frame random streams (with the frame index, via numpy SeedSequence)."""

    def __post_init__(self):
        if isinstance(self.k, bool) or int(self.k) != self.k or self.k < 1:
            raise InputError(f"k must be an integer >= 1 patches per image; got {self.k!r}")
        if not (math.isfinite(self.radius_px) and self.radius_px >= 1.0):
            raise InputError(f"radius_px must be a patch radius >= 1 pixel; got {self.radius_px!r}")
        if not (math.isfinite(self.min_distance_px) and self.min_distance_px >= 1.0):
            raise InputError(f"min_distance_px must be >= 1 pixel; got {self.min_distance_px!r}")
        if not 0.0 < self.quality_level < 1.0:
            raise InputError(f"quality_level must be in (0, 1); got {self.quality_level!r}")
        if (
            isinstance(self.block_size, bool)
            or int(self.block_size) != self.block_size
            or self.block_size < 2
        ):
            raise InputError(
                f"block_size must be an integer >= 2 pixels (one holds no corner); got {self.block_size!r}"
            )
        if int(self.seed) != self.seed or self.seed < 0:
            raise InputError(f"seed must be an integer >= 0; got {self.seed!r}")


class FeatureSample(NamedTuple):
    """One sampled texture feature of one image.

    u, v : the corner's pixel (column, row), OpenCV pixel coordinates (whole pixels).
    radius_px : circle radius, pixels (the config's ``radius_px``).
    rank : the corner's place among the image's qualifying corners, strongest first (0 = strongest).
    """

    u: float
    v: float
    radius_px: float
    rank: int

    @property
    def instance(self) -> int:
        """0: a texture feature is no seed instance (0 is the masks' background id)."""
        return 0


def feature_region(
    shape: tuple[int, int], radius_px: float, object_mask: np.ndarray | None = None
) -> np.ndarray:
    """(h, w) bool: the pixels where a feature patch of ``radius_px`` may be centred.

    Pixels at least :func:`metrics.patches.half_size` from every image edge (the square patch with
    its context ring fits), and, with an ``object_mask`` ((h, w) bool, True = object), whose whole
    circle of ``radius_px`` (:func:`metrics.patches.circle_mask`, the circle the patch compares)
    is object: the mask eroded by that circle (pixels beyond the image count as background, which
    the border already excludes).
    """
    h, w = int(shape[0]), int(shape[1])
    s = half_size(radius_px)
    region = np.zeros((h, w), bool)
    region[s : h - s, s : w - s] = True
    if object_mask is None:
        return region
    obj = np.asarray(object_mask)
    if obj.dtype != bool or obj.shape != (h, w):
        raise InputError(
            f"object_mask must be a {shape_text((h, w))} bool array like the image; "
            f"got {obj.dtype} {shape_text(obj.shape)}"
        )
    import cv2  # OpenCV only where corners are found: the config above travels to workers without it

    kernel = circle_mask(radius_px).astype(np.uint8)
    eroded = cv2.erode(obj.astype(np.uint8), kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return region & (eroded > 0)


def _gray(image: np.ndarray) -> np.ndarray:
    """(h, w) uint8 grey of an (h, w, 3) uint8 RGB or (h, w) uint8 image (BT.601 weights, OpenCV's)."""
    import cv2

    img = np.asarray(image)
    if img.dtype != np.uint8 or not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3)):
        raise InputError(f"image must be (h, w, 3) or (h, w) uint8; got {img.dtype} {shape_text(img.shape)}")
    return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)


def corners(
    image: np.ndarray, config: FeatureSamplerConfig, object_mask: np.ndarray | None = None
) -> np.ndarray:
    """(n, 2) float64 ``(u, v)`` of every corner that qualifies in the region, strongest first.

    image : (h, w, 3) uint8 RGB or (h, w) uint8.  object_mask : (h, w) bool or None.
    See the module docstring for what qualifies.
    """
    import cv2

    gray = _gray(image)
    region = feature_region(gray.shape, config.radius_px, object_mask)
    if not region.any():
        return np.zeros((0, 2))
    found = cv2.goodFeaturesToTrack(
        gray,
        maxCorners=0,  # no cap: every corner that qualifies, so the draw below picks among all of them
        qualityLevel=float(config.quality_level),
        minDistance=float(config.min_distance_px),
        mask=region.astype(np.uint8),
        blockSize=int(config.block_size),
        useHarrisDetector=False,
    )
    if found is None:
        return np.zeros((0, 2))
    return found.reshape(-1, 2).astype(np.float64)


def sample_features(
    image: np.ndarray,
    config: FeatureSamplerConfig,
    rng_key: int,
    *,
    object_mask: np.ndarray | None = None,
) -> list[FeatureSample]:
    """Up to ``config.k`` texture-feature patches of one image, deterministic in ``(config.seed, rng_key)``.

    Parameters
    ----------
    image : (h, w, 3) uint8 RGB (the left photo) or (h, w) uint8 grey.
    config : :class:`FeatureSamplerConfig`.
    rng_key : the frame's index in its panicle (>= 0); seeds the frame's random stream.
    object_mask : (h, w) bool, True = object (``object/<frame>.png``), or None (whole image).

    Returns the samples strongest first (an empty list when no corner qualifies):
    ``corners(...)[j]`` for ``j`` in ``sorted(rng.choice(n, k, replace=False))`` when more than
    ``k`` qualify, else all of them.
    """
    if int(rng_key) != rng_key or rng_key < 0:
        raise InputError(f"frame index must be an integer >= 0; got {rng_key!r}")
    rng = np.random.default_rng(np.random.SeedSequence([int(config.seed), int(rng_key)]))
    uv = corners(image, config, object_mask)
    n = len(uv)
    rows = range(n) if n <= config.k else np.sort(rng.choice(n, size=config.k, replace=False)).tolist()
    r = float(config.radius_px)
    return [FeatureSample(float(uv[j, 0]), float(uv[j, 1]), r, int(j)) for j in rows]
