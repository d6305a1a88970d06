"""The per-seed scoring the score used before its seeds were batched: one seed at a time with the
per-patch functions of ``metrics.similarity`` (``gradient_mse``, ``laplacian_ssim``, ``psnr``,
``relative_gradient_mse``).  The batched ``metrics.seed_scores.score_seeds`` is tested against it."""

from __future__ import annotations

from typing import NamedTuple

from scipy.ndimage import gaussian_filter

from metrics.patches import cut_patch, patch_from_crop
from metrics.seed_scores import SMOOTH_TRUNCATE
from metrics.similarity import gradient_mse, laplacian_ssim, psnr, relative_gradient_mse


class SeedScores(NamedTuple):
    """One seed's scores against one render (the columns of ``metrics.seed_scores.SeedColumns``)."""

    mse: float
    ssim: float
    psnr: float
    rel_mse: float
    coverage: float


def score_seed(photo, window, seed, smooth_sigma_px: float = 0.0) -> SeedScores:
    """One seed: α cut from ``photo`` against β from its render ``window`` (the pre-batch code)."""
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
