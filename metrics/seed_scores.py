"""Scores of the sampled seeds: their photo patches α against their render patches β.

:func:`patch_windows` renders the square window around every seed of a frame (only the
windows: see :meth:`metrics.render.base.Renderer.render_patches`); :func:`photo_crops` cuts the
photo's squares; :func:`score_seeds` scores all seeds at once (:mod:`metrics.patches` makes the
grey, normalised patches, :mod:`metrics.similarity` compares them, on stacks of equal-size
patches): the per-seed scores of :mod:`metrics.panicle_score`, the αβ-MSE and αβ-SSIM of the
paper, the intensity PSNR, the relative gradient error and the fraction of the circle the render
covered.  Before the gradient and the Laplacian both patches may be smoothed with a small
Gaussian (``smooth_sigma_px``, see :class:`metrics.panicle_score.ScoreConfig`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from scipy.ndimage import gaussian_filter

from metrics.features import FeatureSample
from metrics.patches import centre_pixel, cut_crop, half_size, luma_stack, normalise_stack, size_groups
from metrics.render import PreparedCloud, Render, Renderer
from metrics.sampler import SeedSample
from metrics.similarity import (
    circle_means,
    gradient_mse_stack,
    laplacian_ssim_stack,
    psnr_stack,
    relative_gradient_mse_stack,
)
from reconstruct.check import InputError

PatchSample = SeedSample | FeatureSample
"""A patch to score: a sampled seed (:mod:`metrics.sampler`) or texture feature
(:mod:`metrics.features`); what is read of it is its centre ``u, v`` and ``radius_px`` (pixels),
and its ``instance`` (0 for a feature)."""

SMOOTH_TRUNCATE = 2.0
"""Truncation of the pre-smoothing Gaussian, in sigmas (a 5 x 5 kernel at 1 px)."""


def patch_windows(
    renderer: Renderer,
    cloud: PreparedCloud,
    camera: tuple[np.ndarray, int, int],
    T_world_cam: np.ndarray,
    seeds: list[PatchSample],
    exclude_label: int | None = None,
) -> list[Render]:
    """The patch window of every seed or feature in one camera: side ``2 half_size + 1`` around its centre.

    camera : ``(K, width, height)`` with K (3, 3) pixels.  T_world_cam : (4, 4) camera-to-world pose.
    exclude_label : leave out the points with this label (leave-one-view-out); None = all points.
    """
    K, W, H = camera
    centres = np.array([centre_pixel((s.u, s.v)) for s in seeds], dtype=np.int64)
    halves = np.array([half_size(s.radius_px) for s in seeds], dtype=np.int64)
    return renderer.render_patches(
        cloud, None, K, T_world_cam, W, H, centres, halves, exclude_label=exclude_label
    )


class SeedColumns(NamedTuple):
    """The scores of n seeds against one set of render windows, (n,) float64 each, in seed order.

    mse : gradient MSE over the circle (:func:`metrics.similarity.gradient_mse`).
    ssim : Laplacian SSIM over the circle (:func:`metrics.similarity.laplacian_ssim`).
    psnr : intensity PSNR over the circle, dB, of the unsmoothed patches.
    rel_mse : mse over α's own gradient energy (NaN for a flat photo patch).
    coverage : fraction of the circle's pixels the render covered, in [0, 1].
    """

    mse: np.ndarray
    ssim: np.ndarray
    psnr: np.ndarray
    rel_mse: np.ndarray
    coverage: np.ndarray


def photo_crops(photo: np.ndarray, seeds: list[PatchSample]) -> list[np.ndarray]:
    """The raw square crop of ``photo`` around every seed (:func:`metrics.patches.cut_crop`), copied,
    so that the photo itself need not be kept until the seeds are scored."""
    return [cut_crop(photo, (s.u, s.v), s.radius_px)[0].copy() for s in seeds]


def score_seeds(
    alpha_crops: Sequence[np.ndarray],
    radii: Sequence[float],
    window_sets: Sequence[Sequence[Render]],
    smooth_sigma_px: float = 0.0,
) -> list[SeedColumns]:
    """Score n seeds (or features) against one or more sets of render windows, all seeds at once.

    Parameters
    ----------
    alpha_crops : n (2s + 1, 2s + 1, 3) uint8 photo crops around the seeds (:func:`photo_crops`),
        s = :func:`metrics.patches.half_size` of each seed's radius.
    radii : n circle radii, pixels.
    window_sets : sets of n render windows of the same squares (:func:`patch_windows`), e.g. the
        plain render and the leave-one-view-out one; each set gives one :class:`SeedColumns`.
    smooth_sigma_px : Gaussian pre-smoothing of both grey patches before the gradient and the
        Laplacian, pixels (0 = none); PSNR always compares the unsmoothed patches.

    The seeds are stacked by patch size (each stack is one array; the photo side is computed
    once for all window sets) and every measure runs on the stacks
    (:mod:`metrics.similarity`'s ``*_stack`` functions): the per-seed values of the per-patch
    functions, up to the order in which the means over each circle are summed.
    """
    n = len(alpha_crops)
    if len(radii) != n or any(len(ws) != n for ws in window_sets):
        raise InputError(
            f"score_seeds needs one radius and one window per crop; got {n} crops, {len(radii)} radii "
            f"and window sets of {[len(ws) for ws in window_sets]}"
        )
    out = [tuple(np.full(n, np.nan) for _ in SeedColumns._fields) for _ in window_sets]
    for idx, circles in size_groups(alpha_crops, radii):
        alpha = _smoothed_grey(np.stack([alpha_crops[j] for j in idx]), circles, smooth_sigma_px)
        for cols, windows in zip(out, window_sets):
            beta = _smoothed_grey(np.stack([windows[j].rgb for j in idx]), circles, smooth_sigma_px)
            depth = np.stack([windows[j].depth for j in idx])
            values = _stack_scores(alpha, beta, circles, depth)
            for col, v in zip(cols, values):
                col[idx] = v
    return [SeedColumns(*cols) for cols in out]


def _smoothed_grey(crops: np.ndarray, circles: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """``(grey, smoothed grey)`` (n, h, w) of an (n, h, w, 3) uint8 stack, each normalised over its circle."""
    grey = normalise_stack(luma_stack(crops), circles)
    if sigma > 0:
        return grey, gaussian_filter(grey, (0.0, sigma, sigma), mode="nearest", truncate=SMOOTH_TRUNCATE)
    return grey, grey


def _stack_scores(alpha, beta, circles: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, ...]:
    """(mse, ssim, psnr, rel_mse, coverage) of one stack: α and β as ``(grey, smoothed)`` pairs."""
    (a0, a), (b0, b) = alpha, beta
    return (
        gradient_mse_stack(a, b, circles),
        laplacian_ssim_stack(a, b, circles),
        psnr_stack(a0, b0, circles),
        relative_gradient_mse_stack(a, b, circles),
        circle_means((depth > 0).astype(np.float64), circles),
    )
