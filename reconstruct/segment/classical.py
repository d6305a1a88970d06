"""The classical seed segmenter (:func:`segment_seeds`), the default built-in one.

It relies on what a flash stereo rig sees: a black
background, and seeds as bright convex domes (the flash sits at the camera,
so a seed's rim, turned away from it, is darker than its centre) separated by
dark crevices.

1. Foreground: max over RGB ``>= background_level``.  Stem and branches are
   rejected by colour (green: ``(G - R) / V > green_ratio_max``), a paper
   label by its lack of colour (``(max - min) / V < chroma_min``); grey
   images skip both colour cues.
2. Seed cores: pixels at least ``core_rel`` of the smoothed local maximum
   brightness within a seed diameter; crevices between touching seeds drop out.
3. Splitting: distance transform of the cores plus the relative brightness,
   local maxima at least ``peak_distance_frac * r`` apart
   (``skimage.feature.peak_local_max``), marker watershed
   (``skimage.segmentation.watershed``) inside the cores.
4. Instances outside ``[min_area_frac, max_area_frac] * pi r**2`` are dropped;
   the rest are scored in [0, 1] from area, fill (a moment-based solidity),
   ellipticity and rim contrast (:func:`instance_scores`).

The seed radius ``r`` (pixels) is given (``seed_radius_px``) or estimated
from the image by a granulometry (:func:`estimate_seed_radius`).  Its
precision and recall on the synthetic tiers, and its time, are in
``docs/notes/segment.md``; :func:`reconstruct.evaluate.instance_precision_recall`
measures them.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy import ndimage as ndi
from skimage.feature import peak_local_max
from skimage.segmentation import watershed

from reconstruct.check import InputError
from reconstruct.segment.config import Segmentation, SegmentConfig, relabel

# ------------------------------------------------------------------ helpers


def _as_rgb(image: np.ndarray) -> np.ndarray:
    """``image`` as (h, w, 3) uint8 RGB (a gray image repeated into three channels)."""
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise InputError(f"image must be uint8 RGB; got dtype {image.dtype}")
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] != 3:
        raise InputError(f"image must be (h, w, 3) RGB or (h, w) gray; got shape {image.shape}")
    return image


def _foreground(img: np.ndarray, config: SegmentConfig) -> tuple[np.ndarray, np.ndarray]:
    """(V (h, w) float32 brightness, seed-coloured foreground (h, w) bool).

    The colour cues (green stem, grey label) apply only to colour images; a
    grey image (all channels equal) is segmented by brightness alone.
    """
    f = img.astype(np.float32)
    V = f.max(axis=2)
    fg = V >= config.background_level
    if np.array_equal(img[..., 0], img[..., 1]) and np.array_equal(img[..., 0], img[..., 2]):
        return V, fg
    Vn = np.maximum(V, 1.0)
    green = (f[..., 1] - f[..., 0]) / Vn > config.green_ratio_max
    grey = (V - f.min(axis=2)) / Vn < config.chroma_min
    return V, fg & ~green & ~grey


def estimate_seed_radius(image: np.ndarray, config: SegmentConfig | None = None) -> float:
    """Typical seed radius in an image, pixels, by granulometry.

    Grey openings of the brightness with discs of radius ``k`` (``radius_search_px``)
    remove the seed domes once a disc no longer fits inside them; the radius at
    which the removed volume grows fastest (parabola-refined) times
    ``granulometry_to_radius`` is the seed radius.  Only the foreground's bounding
    box is processed.

    image : (h, w, 3) uint8 RGB.  Returns a float radius, pixels.
    """
    config = config or SegmentConfig()
    V = _as_rgb(image).max(axis=2)  # uint8: OpenCV's fast morphology path
    ys, xs = np.nonzero(V >= config.background_level)
    lo, hi = config.radius_search_px
    if len(ys) < np.pi * lo**2:
        raise InputError(
            "estimate_seed_radius: the image has no foreground "
            f"(no pixel >= background_level {config.background_level})"
        )
    m = hi + 1
    V = V[max(ys.min() - m, 0) : ys.max() + m + 1, max(xs.min() - m, 0) : xs.max() + m + 1]
    radii = np.arange(lo - 1, hi + 2)
    volume = []
    for k in radii:
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * int(k) + 1, 2 * int(k) + 1))
        volume.append(float(cv2.morphologyEx(V, cv2.MORPH_OPEN, disc).sum(dtype=np.int64)))
    removed = -np.diff(np.asarray(volume))  # between radii[j] and radii[j] + 1
    centres = radii[:-1] + 0.5
    j = int(np.argmax(removed[1:-1])) + 1
    a, b, c = removed[j - 1], removed[j], removed[j + 1]
    den = a - 2 * b + c
    offset = 0.5 * (a - c) / den if den < 0 else 0.0
    return float(config.granulometry_to_radius * (centres[j] + np.clip(offset, -0.5, 0.5)))


def instance_scores(
    labels: np.ndarray, brightness: np.ndarray, seed_radius_px: float, *, expected_area_frac: float = 0.75
) -> dict[int, float]:
    """Shape/contrast confidence in [0, 1] of each instance.

    The geometric mean of four terms, each in [0, 1], from per-instance pixel
    moments (vectorised, no per-region loop):

    * area: ``exp(-ln(A / A0)**2 / (2 * 0.5**2))`` with ``A0 = expected_area_frac * pi r**2``;
    * fill (a cheap solidity): ``A / (4 pi sqrt(l1 l2))``, the area over that of
      the ellipse with the same second moments (l1 >= l2 the covariance
      eigenvalues); 1 for an ellipse, lower for notched or merged shapes:
      0 at 0.7, 1 from 0.9;
    * ellipticity ``sqrt(l2 / l1)`` (minor / major axis): 0 at 0.3, 1 from 0.7;
    * rim contrast ``1 - mean(V on the 1-px ring outside) / mean(V inside)``: 0 at 0, 1 from 0.3.

    labels : (h, w) int instance ids (0 = background).
    brightness : (h, w) float, V = max over RGB.
    seed_radius_px : expected full-seed radius, pixels.
    Returns id -> score for every id > 0 present.
    """
    labels = np.asarray(labels)
    if labels.shape != np.shape(brightness):
        raise InputError(f"labels {labels.shape} and brightness {np.shape(brightness)} differ in shape")
    if not labels.any():
        return {}
    lab = labels.astype(np.int64)
    n = int(lab.max()) + 1
    cnt, fill, ratio = _shape_moments(lab, n)
    V = np.asarray(brightness, dtype=np.float64)
    contrast = _rim_contrast(lab, V, n, cnt)
    with np.errstate(invalid="ignore", divide="ignore"):
        a0 = expected_area_frac * np.pi * seed_radius_px**2
        s_area = np.exp(-(np.log(np.maximum(cnt, 1) / a0) ** 2) / (2 * 0.5**2))
    s_fill = np.clip((fill - 0.7) / 0.2, 0.0, 1.0)
    s_ell = np.clip((ratio - 0.3) / 0.4, 0.0, 1.0)
    s_con = np.clip(contrast / 0.3, 0.0, 1.0)
    score = np.clip((s_area * s_fill * s_ell * s_con) ** 0.25, 0.0, 1.0)
    ids = np.nonzero(cnt)[0]
    return {int(i): float(score[i]) for i in ids if i > 0}


def _shape_moments(lab: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(area, fill, minor / major axis)``, each (n,) float64, of the ids 0..n-1 of ``lab``.

    From the pixel moments of each id (one ``bincount`` per moment).  Each
    variance gains 1/12, the variance of a uniform unit pixel, so that the
    moments are those of the pixels' area rather than of their centres.
    """
    rows, cols = np.indices(lab.shape, dtype=np.float64)
    flat = lab.ravel()

    def total(w=None):
        """Per-id sum of ``w`` (of 1 when None)."""
        return np.bincount(flat, weights=None if w is None else np.ravel(w), minlength=n)

    cnt = total()
    with np.errstate(invalid="ignore", divide="ignore"):
        my, mx = total(rows) / cnt, total(cols) / cnt
        syy = total(rows * rows) / cnt - my**2 + 1.0 / 12.0
        sxx = total(cols * cols) / cnt - mx**2 + 1.0 / 12.0
        sxy = total(rows * cols) / cnt - mx * my
    half = 0.5 * (sxx + syy)
    disc = np.sqrt(np.maximum((0.5 * (sxx - syy)) ** 2 + sxy**2, 0.0))
    l1 = np.maximum(half + disc, 1e-12)
    l2 = np.maximum(half - disc, 1e-12)
    fill = cnt / (4.0 * np.pi * np.sqrt(l1 * l2))
    return cnt, fill, np.sqrt(l2 / l1)


def _rim_contrast(lab: np.ndarray, V: np.ndarray, n: int, cnt: np.ndarray) -> np.ndarray:
    """(n,) rim contrast ``1 - mean(V on the 1-px ring outside) / mean(V inside)`` of the ids of ``lab``.

    ``cnt`` (n,) is each id's number of pixels.

    The ring of an instance is the background pixels its 3x3 grey dilation
    reaches (a background pixel next to two instances counts for the larger id).
    """
    grown = ndi.grey_dilation(lab, size=3)
    ring = (lab == 0) & (grown > 0)
    ring_sum = np.bincount(grown[ring], weights=V[ring], minlength=n)
    ring_cnt = np.bincount(grown[ring], minlength=n)
    with np.errstate(invalid="ignore", divide="ignore"):
        inside = np.bincount(lab.ravel(), weights=np.ravel(V), minlength=n) / cnt
        rim = np.where(ring_cnt > 0, ring_sum / np.maximum(ring_cnt, 1), 0.0)
        return np.where(inside > 0, 1.0 - rim / inside, 0.0)


# ------------------------------------------------------------------ segmenter


def segment_seeds(image_rgb: np.ndarray, config: SegmentConfig | None = None) -> Segmentation:
    """Classical seed instance segmentation of one image (see the module docstring).

    image_rgb : (h, w, 3) uint8 RGB (or (h, w) gray) photo, dark background.
    config : :class:`SegmentConfig`.

    Returns a :class:`Segmentation`: (h, w) int32 ids 1..n (0 = not a seed) and
    a confidence in [0, 1] per id.
    """
    config = config or SegmentConfig()
    img = _as_rgb(image_rgb)
    h, w = img.shape[:2]
    V, seedlike = _foreground(img, config)
    empty = Segmentation(np.zeros((h, w), dtype=np.int32), {})
    if not seedlike.any():
        return empty
    if config.seed_radius_px is not None:
        r = float(config.seed_radius_px)
    else:
        try:
            r = estimate_seed_radius(img, config)
        except InputError:  # no foreground to measure a seed radius on: no seeds
            return empty

    Vs = cv2.GaussianBlur(V, (0, 0), max(config.smooth_frac * r, 0.5))
    local_max = ndi.maximum_filter(Vs, size=int(2 * r) + 1)
    core = seedlike & (V >= config.core_rel * local_max)
    core = ndi.binary_opening(core, iterations=1)
    if not core.any():
        return empty
    dist = ndi.distance_transform_edt(core)
    elev = dist / r + config.brightness_weight * Vs / np.maximum(local_max, 1.0)
    elev = cv2.GaussianBlur(elev.astype(np.float32), (0, 0), max(0.5, 0.15 * r))
    comps, _n = ndi.label(core)
    peaks = peak_local_max(
        elev,
        min_distance=max(1, int(round(config.peak_distance_frac * r))),
        labels=comps,
        exclude_border=False,
    )
    markers = np.zeros((h, w), dtype=np.int32)
    markers[peaks[:, 0], peaks[:, 1]] = np.arange(1, len(peaks) + 1, dtype=np.int32)
    labels = watershed(-elev, markers, mask=core)

    ids, areas = np.unique(labels[labels > 0], return_counts=True)
    full = np.pi * r * r
    ok = (areas >= config.min_area_frac * full) & (areas <= config.max_area_frac * full)
    labels = relabel(labels, ids[ok])
    scores = instance_scores(labels, V, r, expected_area_frac=config.expected_area_frac)
    if config.min_score > 0:
        keep = np.array([i for i in sorted(scores) if scores[i] >= config.min_score], dtype=np.int64)
        labels = relabel(labels, keep)
        scores = {j + 1: scores[int(i)] for j, i in enumerate(keep)}
    return Segmentation(labels.astype(np.int32, copy=False), scores)
