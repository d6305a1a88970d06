"""Scores of one sampled seed: its photo patch α against its render patch β.

:func:`patch_windows` renders the square window around every seed of a frame (only the
windows: see :meth:`metrics.render.base.Renderer.render_patches`); :func:`score_seed` cuts
α from the photo and β from the seed's window (:mod:`metrics.patches`) and computes the
per-seed scores of :mod:`metrics.panicle_score`: the αβ-MSE and αβ-SSIM of the paper, the
intensity PSNR, the relative gradient error and the fraction of the circle the render
covered.  Before the gradient and the Laplacian both patches may be smoothed with a small
Gaussian (``smooth_sigma_px``, see :class:`metrics.panicle_score.ScoreConfig`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.ndimage import gaussian_filter

from metrics.features import FeatureSample
from metrics.patches import centre_pixel, cut_patch, half_size, patch_from_crop
from metrics.render import PreparedCloud, Render, Renderer
from metrics.sampler import SeedSample
from metrics.similarity import gradient_mse, laplacian_ssim, psnr, relative_gradient_mse

PatchSample = SeedSample | FeatureSample
"""A patch to score: a sampled seed (:mod:`metrics.sampler`) or texture feature
(:mod:`metrics.features`); what is read of it is its centre ``u, v`` and ``radius_px`` (pixels),
and its ``instance`` (0 for a feature)."""

SMOOTH_TRUNCATE = 2.0
"""Truncation of the pre-smoothing Gaussian, in sigmas (a 5 x 5 kernel at 1 px)."""


class SeedScores(NamedTuple):
    """The scores of one seed against one render.

    mse : gradient MSE over the circle (:func:`metrics.similarity.gradient_mse`).
    ssim : Laplacian SSIM over the circle (:func:`metrics.similarity.laplacian_ssim`).
    psnr : intensity PSNR over the circle, dB, of the unsmoothed patches.
    rel_mse : mse over α's own gradient energy (NaN for a flat photo patch).
    coverage : fraction of the circle's pixels the render covered, in [0, 1].
    """

    mse: float
    ssim: float
    psnr: float
    rel_mse: float
    coverage: float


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


def score_seed(
    photo: np.ndarray, window: Render, seed: PatchSample, smooth_sigma_px: float = 0.0
) -> SeedScores:
    """Score one seed (or feature): α cut from ``photo`` (h, w, 3) uint8 against β from its ``window``.

    smooth_sigma_px : Gaussian pre-smoothing of both grey patches before the gradient and the
        Laplacian, pixels (0 = none); PSNR always compares the unsmoothed patches.
    """
    alpha = cut_patch(photo, (seed.u, seed.v), seed.radius_px)
    beta = patch_from_crop(window.rgb, seed.radius_px, alpha.origin)
    c = alpha.circle
    coverage = float((window.depth > 0)[c].mean())
    a, b = alpha.gray, beta.gray
    if smooth_sigma_px > 0:
        a = gaussian_filter(a, smooth_sigma_px, mode="nearest", truncate=SMOOTH_TRUNCATE)
        b = gaussian_filter(b, smooth_sigma_px, mode="nearest", truncate=SMOOTH_TRUNCATE)
    return SeedScores(
        gradient_mse(a, b, c),
        laplacian_ssim(a, b, c),
        psnr(alpha.gray, beta.gray, c),
        relative_gradient_mse(a, b, c),
        coverage,
    )
