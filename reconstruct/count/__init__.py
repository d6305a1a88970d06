"""Seed counting: the paper's 3D count, its completion with hidden seeds, and the 2D baseline."""

from reconstruct.count.count2d import (
    Count2DConfig,
    count2d,
    fully_inside,
    image_count,
    view_azimuths,
    views_90,
)
from reconstruct.count.count3d import CountConfig, SeedCount, count_seeds
from reconstruct.count.density import gaussian_density
from reconstruct.count.maxima import local_maxima, local_maxima_indices
from reconstruct.count.total import TotalConfig, TotalEstimate, estimate_total

__all__ = [
    "local_maxima_indices",
    "local_maxima",
    "gaussian_density",
    "CountConfig",
    "SeedCount",
    "count_seeds",
    "TotalConfig",
    "TotalEstimate",
    "estimate_total",
    "Count2DConfig",
    "view_azimuths",
    "views_90",
    "image_count",
    "fully_inside",
    "count2d",
]
