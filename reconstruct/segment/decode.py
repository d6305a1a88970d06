"""The learned segmenter's maps and their decoding to seed instances (numpy, scipy, scikit-image).

The network (:mod:`reconstruct.segment.learned`) predicts three maps per pixel, and training makes
them from exact instance masks with :func:`instance_targets`:

* **foreground**: the pixel belongs to a seed;
* **centre**: ``exp(-d² / 2σ²)`` with ``d`` the distance to the nearest seed centre, the centre of a
  seed being its innermost pixel (the maximum of its distance transform, so that it lies inside even
  a crescent cut by a neighbour);
* **distance**: the distance to the seed's own border (touching seeds' shared border included),
  divided by the seed's largest, so 1 at the centre of every seed whatever its size.

:func:`decode_instances` finds the centres as local maxima of the centre map above a threshold inside
the foreground, then grows each into its seed by a marker watershed of the negated distance map
inside the foreground: where the flash's shading is gone (ambient light), the learned distance map
still dips between touching seeds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage as ndi
from skimage.feature import peak_local_max
from skimage.segmentation import watershed

from reconstruct.check import InputError
from reconstruct.segment.config import Segmentation, relabel


@dataclass(frozen=True)
class DecodeConfig:
    """How the learned segmenter's maps become instances (pixels, probabilities)."""

    centre_sigma_px: float = 1.5
    """Width of the centre map's peaks (training targets)."""
    fg_threshold: float = 0.5
    """A pixel is foreground where its foreground probability is at least this."""
    peak_threshold: float = 0.3
    """A local maximum of the centre map is a seed centre where it is at least this."""
    min_distance_px: int = 2
    """Two seed centres are at least this far apart (``peak_local_max``'s ``min_distance``)."""
    min_area_px: int = 30
    """Instances smaller than this are dropped: slivers of seeds hidden behind others, which the network
    finds badly. Chosen with :attr:`min_score` on training frames (``docs/notes/segment.md``)."""
    min_score: float = 0.55
    """Instances whose confidence is below this are dropped."""

    def __post_init__(self) -> None:
        """Refuse values the decoder cannot use (:class:`InputError`, one line)."""
        if not (self.centre_sigma_px > 0 and 0 < self.fg_threshold < 1 and 0 < self.peak_threshold < 1):
            raise InputError(
                "DecodeConfig needs centre_sigma_px > 0 and thresholds in (0, 1); got "
                f"{self.centre_sigma_px}, {self.fg_threshold}, {self.peak_threshold}"
            )
        if self.min_distance_px < 1 or self.min_area_px < 1:
            raise InputError(
                f"DecodeConfig needs min_distance_px, min_area_px >= 1; got {self.min_distance_px}, "
                f"{self.min_area_px}"
            )


def _interior(instances: np.ndarray) -> np.ndarray:
    """The seed pixels none of whose 4 neighbours belongs to another seed (shared borders removed)."""
    p = np.pad(np.asarray(instances), 1)
    c = p[1:-1, 1:-1]
    inner = c > 0
    for nb in (p[:-2, 1:-1], p[2:, 1:-1], p[1:-1, :-2], p[1:-1, 2:]):
        inner &= ~((nb != c) & (nb > 0))
    return inner


def instance_targets(instances: np.ndarray, sigma_px: float = DecodeConfig.centre_sigma_px) -> np.ndarray:
    """(3, h, w) float32 training maps of an (h, w) instance mask: foreground, centre, distance.

    instances : (h, w) int, 0 = background, each seed one id.
    sigma_px : width of the centre peaks, pixels.
    """
    lab = np.asarray(instances)
    if lab.ndim != 2:
        raise InputError(f"instances must be (h, w); got shape {lab.shape}")
    fg = lab > 0
    out = np.zeros((3, *lab.shape), dtype=np.float32)
    out[0] = fg
    if not fg.any():
        return out
    edt = ndi.distance_transform_edt(_interior(lab))
    ids = np.unique(lab[fg])
    top = np.asarray(ndi.maximum(edt, lab, ids), dtype=np.float64)
    scale = np.ones(int(ids.max()) + 1)
    scale[ids] = np.where(top > 0, top, 1.0)
    out[2] = np.where(fg, edt / scale[lab], 0.0)
    centres = np.zeros(lab.shape, dtype=bool)
    for pos in ndi.maximum_position(np.where(fg, edt + fg, 0.0), lab, ids):
        centres[pos] = True
    d = ndi.distance_transform_edt(~centres)
    out[1] = np.exp(-(d**2) / (2.0 * sigma_px**2))
    return out


def decode_instances(
    fg_prob: np.ndarray, centre: np.ndarray, distance: np.ndarray, config: DecodeConfig | None = None
) -> Segmentation:
    """Seed instances from the three maps (see the module docstring).

    fg_prob, centre, distance : (h, w) float in [0, 1].
    Returns a :class:`~reconstruct.segment.config.Segmentation`: ids 1..n in the order of their centres
    (row-major), and each instance's confidence: the centre map's value at its centre times the mean
    foreground probability over it.
    """
    cfg = config or DecodeConfig()
    fg_prob, centre, distance = (np.asarray(a, dtype=np.float64) for a in (fg_prob, centre, distance))
    if not fg_prob.shape == centre.shape == distance.shape or fg_prob.ndim != 2:
        raise InputError(
            "the three maps must be (h, w) of one shape; got "
            f"{fg_prob.shape}, {centre.shape}, {distance.shape}"
        )
    h, w = fg_prob.shape
    fg = fg_prob >= cfg.fg_threshold
    empty = Segmentation(np.zeros((h, w), dtype=np.int32), {})
    if not fg.any():
        return empty
    peaks = peak_local_max(
        np.where(fg, centre, 0.0),
        min_distance=cfg.min_distance_px,
        threshold_abs=cfg.peak_threshold,
        exclude_border=False,
    )
    if not len(peaks):
        return empty
    peaks = peaks[np.lexsort((peaks[:, 1], peaks[:, 0]))]
    markers = np.zeros((h, w), dtype=np.int32)
    markers[peaks[:, 0], peaks[:, 1]] = np.arange(1, len(peaks) + 1, dtype=np.int32)
    labels = watershed(-distance, markers, mask=fg)
    n = len(peaks)
    area = np.bincount(labels.ravel(), minlength=n + 1)
    keep = np.flatnonzero(area[1:] >= cfg.min_area_px) + 1
    mean_fg = ndi.mean(fg_prob, labels, keep) if len(keep) else []
    conf = {
        int(k): float(np.clip(centre[peaks[k - 1, 0], peaks[k - 1, 1]] * m, 0.0, 1.0))
        for k, m in zip(keep, mean_fg)
    }
    keep = np.array([k for k in keep if conf[int(k)] >= cfg.min_score], dtype=np.int64)
    scores = {j + 1: conf[int(k)] for j, k in enumerate(keep)}
    return Segmentation(relabel(labels, keep), scores)
