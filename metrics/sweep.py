"""Every patch comparison the paper considered, on one seed's photo and render patches.

The paper chose αβ-MSE on gradients and αβ-SSIM on Laplacians after checking "all combinations of
RGB/grayscale, normalized/unnormalized, and intensity/gradient/Laplacian" against injected pose
noise.  :data:`COMBINATIONS` lists them: colour (``rgb``, ``grey``) × normalisation (``minmax`` per
patch over the circle, ``none``) × representation (``intensity``, ``gradient``, ``laplacian``) ×
comparison (``mse``, ``ssim``), plus PSNR of the intensities for each colour × normalisation.
:func:`combination_values` computes all of them for one seed from the two crops its score already
has (render once, compare many), :func:`combination_table` for many seeds at once.

Definitions, on the circle's pixels (as :mod:`metrics.similarity`):

* grey is :func:`metrics.patches.luma`; rgb compares each channel and averages the three results;
* ``minmax`` maps the circle's min/max to 0/1 per patch and channel; ``none`` keeps 0-255 as 0-1;
* intensity is the patch; gradient the pair ``(∂x, ∂y)`` (:func:`metrics.similarity.gradient`),
  whose MSE is the mean of ``|∇α - ∇β|²`` and whose SSIM the mean of the two components' SSIMs;
  laplacian is :func:`metrics.similarity.laplacian`;
* the SSIM map (Gaussian window, Wang et al.) is averaged over the circle, with the data range of
  :func:`metrics.similarity.ssim_map`'s default;
* the Gaussian pre-smoothing of :class:`metrics.panicle_score.ScoreConfig` (``smooth``) applies to
  the gradient and Laplacian representations only, as in the score.

So ``grey/minmax/gradient/mse`` is the score's ``mse`` and ``grey/minmax/laplacian/ssim`` its
``ssim``: to the last bit of the score's batched values (the same stacked arithmetic), and within
1e-12 of the per-patch functions of :mod:`metrics.similarity`, which sum each circle's mean in
another order (both tested).  :func:`combination_table` computes every combination of many seeds
at once (stacks by patch size, as the score).
Higher is better for SSIM and PSNR, lower for MSE (:data:`LOWER_IS_BETTER`).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
from scipy.ndimage import gaussian_filter

from metrics.patches import luma_stack, normalise_stack, size_groups
from metrics.seed_scores import SMOOTH_TRUNCATE
from metrics.similarity import (
    PSNR_CAP_DB,
    circle_means,
    laplacian_stack,
    ssim_map_stack,
    stack_ranges,
)
from reconstruct.check import InputError

COLOURS = ("grey", "rgb")
NORMALISATIONS = ("minmax", "none")
REPRESENTATIONS = ("intensity", "gradient", "laplacian")
COMPARISONS = ("mse", "ssim")
COMBINATIONS = tuple(
    "/".join(c) for c in itertools.product(COLOURS, NORMALISATIONS, REPRESENTATIONS, COMPARISONS)
) + tuple(f"{c}/{n}/intensity/psnr" for c in COLOURS for n in NORMALISATIONS)
"""Every combination, named ``colour/normalisation/representation/comparison``."""
PAPER = ("grey/minmax/gradient/mse", "grey/minmax/laplacian/ssim")
"""The paper's two choices."""
LOWER_IS_BETTER = {c: c.endswith("/mse") for c in COMBINATIONS}
"""Which way each combination improves."""


def _planes(crops: np.ndarray) -> np.ndarray:
    """(m, 4, s, s) float64 planes in [0, 1] of an (m, s, s, 3) uint8 stack of crops: the grey plane
    (:func:`metrics.patches.luma_stack`), then the three RGB channels."""
    rgb = np.moveaxis(crops.astype(np.float64) / 255.0, -1, 1)
    return np.concatenate([luma_stack(crops)[:, None], rgb], axis=1)


_PLANES = {"grey": [0], "rgb": [1, 2, 3]}
"""Which of :func:`_planes`' planes each colour compares."""

_GROUPS = tuple(itertools.product(COLOURS, NORMALISATIONS))
"""(colour, normalisation) in :data:`COMBINATIONS`' order; :func:`_stack` holds their planes in turn."""

_ROWS = {g: [] for g in _GROUPS}
"""The rows of :func:`_stack`'s eight planes that belong to each (colour, normalisation)."""
for _g in _GROUPS:
    _start = sum(len(_PLANES[c]) for c, _ in _GROUPS[: _GROUPS.index(_g)])
    _ROWS[_g] = list(range(_start, _start + len(_PLANES[_g[0]])))


def _flat(x: np.ndarray) -> np.ndarray:
    """(m, P, s, s) -> (m P, s, s): every plane of every seed as one stack."""
    return x.reshape(-1, *x.shape[2:])


def _stack(crops: np.ndarray, circles: np.ndarray) -> np.ndarray:
    """(m, 8, s, s): for each seed the planes of every (colour, normalisation) of :data:`_GROUPS`, in
    that order (``minmax``: :func:`metrics.patches.normalise_stack` over the seed's circle)."""
    planes = _planes(crops)
    m, k = planes.shape[:2]
    norm = normalise_stack(_flat(planes), np.repeat(circles, k, axis=0)).reshape(planes.shape)
    by_norm = {"minmax": norm, "none": planes}
    return np.concatenate([by_norm[n][:, _PLANES[c]] for c, n in _GROUPS], axis=1)


def _ssim_means(a: np.ndarray, b: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """(n,) SSIM map of every pair of planes of two (n, s, s) stacks averaged over its mask
    (:func:`metrics.similarity.ssim_map_stack`, data range per pair as :func:`metrics.similarity.ssim_map`'s
    default); a pair whose planes are one and the same constant gives 1."""
    ranges = stack_ranges(a, b)
    flat = ranges == 0
    out = circle_means(ssim_map_stack(a, b, np.where(flat, 1.0, ranges)), masks)
    out[flat] = 1.0
    return out


def _table(alpha: np.ndarray, beta: np.ndarray, circles: np.ndarray, smooth: float) -> np.ndarray:
    """(m, len(COMBINATIONS)) of m seeds of one patch size: (m, s, s, 3) uint8 crops, (m, s, s) circles."""
    a, b = _stack(alpha, circles), _stack(beta, circles)
    m, k = a.shape[:2]
    masks = np.repeat(circles, k, axis=0)
    sa, sb = a, b
    if smooth > 0:
        sigma = (0.0, 0.0, smooth, smooth)
        sa = gaussian_filter(a, sigma, mode="nearest", truncate=SMOOTH_TRUNCATE)
        sb = gaussian_filter(b, sigma, mode="nearest", truncate=SMOOTH_TRUNCATE)
    gya, gxa = np.gradient(sa, axis=(2, 3))
    gyb, gxb = np.gradient(sb, axis=(2, 3))
    la, lb = laplacian_stack(_flat(sa)), laplacian_stack(_flat(sb))

    def means(x):
        return circle_means(_flat(x), masks).reshape(m, k)

    per_plane = {
        "intensity/mse": means((a - b) ** 2),
        "gradient/mse": means((gxa - gxb) ** 2 + (gya - gyb) ** 2),
        "laplacian/mse": circle_means((la - lb) ** 2, masks).reshape(m, k),
        "intensity/ssim": _ssim_means(_flat(a), _flat(b), masks).reshape(m, k),
        "gradient/ssim": 0.5 * _ssim_means(_flat(gya), _flat(gyb), masks).reshape(m, k)
        + 0.5 * _ssim_means(_flat(gxa), _flat(gxb), masks).reshape(m, k),
        "laplacian/ssim": _ssim_means(la, lb, masks).reshape(m, k),
    }
    floor = 10.0 ** (-PSNR_CAP_DB / 10.0)  # metrics.similarity.psnr's, data range 1
    values = {}
    for colour, norm in _GROUPS:
        rows = _ROWS[(colour, norm)]
        for key, v in per_plane.items():
            values[f"{colour}/{norm}/{key}"] = v[:, rows].mean(axis=1)
        mse = per_plane["intensity/mse"][:, rows]
        psnr = 10.0 * np.log10(1.0 / np.maximum(mse, floor))
        values[f"{colour}/{norm}/intensity/psnr"] = psnr.mean(axis=1)
    return np.stack([values[name] for name in COMBINATIONS], axis=1)


def combination_table(
    alpha_crops: Sequence[np.ndarray],
    beta_crops: Sequence[np.ndarray],
    radii: Sequence[float],
    smooth: float = 0.0,
) -> np.ndarray:
    """(n, len(COMBINATIONS)) float: every combination of n seeds' photo crops α and render crops β.

    alpha_crops, beta_crops : n (s, s, 3) uint8 RGB squares around the seeds (the score's α squares
        and their render windows), s = 2 :func:`metrics.patches.half_size` + 1 of each radius.
    radii : n circle radii, pixels.  smooth : pre-smoothing sigma, pixels.
    The seeds are stacked by patch size and every plane of every seed is filtered in one pass; a
    flat patch gives what the underlying measure gives (:mod:`metrics.similarity`).
    """
    n = len(alpha_crops)
    if len(beta_crops) != n or len(radii) != n:
        raise InputError(
            f"combination_table needs one render crop and one radius per photo crop; got {n}, "
            f"{len(beta_crops)} and {len(radii)}"
        )
    out = np.full((n, len(COMBINATIONS)), np.nan)
    for idx, circles in size_groups(alpha_crops, radii):
        alpha = np.stack([alpha_crops[j] for j in idx])
        beta = np.stack([beta_crops[j] for j in idx])
        out[idx] = _table(alpha, beta, circles, smooth)
    return out


def combination_values(
    alpha_crop: np.ndarray, beta_crop: np.ndarray, circle: np.ndarray, smooth: float = 0.0
) -> np.ndarray:
    """(len(COMBINATIONS),) float: every combination of one seed's photo crop α and render crop β.

    alpha_crop, beta_crop : (s, s, 3) uint8 RGB squares around the seed (the score's α square and
        its render window), circle : (s, s) bool, smooth : pre-smoothing sigma, pixels.
    One seed of :func:`combination_table`.
    """
    a, b, c = (np.asarray(x)[None] for x in (alpha_crop, beta_crop, circle))
    return _table(a, b, c, smooth)[0]
