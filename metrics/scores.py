"""The similarity measures under their stable name ``metrics.scores`` (``metrics.scores.ssim``).

They are defined in :mod:`metrics.similarity`; this module keeps the name that the project's public
API has always listed.
"""

from metrics.similarity import (
    PSNR_CAP_DB,
    SSIM_HALF_WINDOW,
    SSIM_K1,
    SSIM_K2,
    SSIM_SIGMA,
    SSIM_TRUNCATE,
    gradient,
    gradient_energy,
    gradient_mse,
    laplacian,
    laplacian_ssim,
    psnr,
    relative_gradient_mse,
    ssim,
    ssim_map,
)

__all__ = [
    "PSNR_CAP_DB",
    "SSIM_HALF_WINDOW",
    "SSIM_K1",
    "SSIM_K2",
    "SSIM_SIGMA",
    "SSIM_TRUNCATE",
    "gradient",
    "gradient_energy",
    "gradient_mse",
    "laplacian",
    "laplacian_ssim",
    "psnr",
    "relative_gradient_mse",
    "ssim",
    "ssim_map",
]
