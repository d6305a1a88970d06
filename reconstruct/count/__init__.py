"""Seed counting: the paper's 3D count, its completion with hidden seeds, and the 2D baseline.

- `maxima`: the paper's Algorithm 1 (`local_maxima`, `local_maxima_indices`) and its literal
  transcription (`algorithm1_literal`, the test oracle);
- `density`: the per-cluster 3D Gaussian density (`gaussian_density`, and `gaussian_density_brute`
  by its definition);
- `count3d`: DBSCAN of the per-frame seed centres, the clusters' clouds, Algorithm 1 per cluster
  (`count_seeds` -> `SeedCount`);
- `total`: the visible count completed with the seeds hidden inside the panicle
  (`estimate_total` -> `TotalEstimate`);
- `count2d`: the paper's 2D baseline (instances per image, four views 90 degrees apart).
"""

from reconstruct.count.count2d import (
    Count2DConfig,
    count2d,
    fully_inside,
    image_count,
    views_90,
)
from reconstruct.count.count3d import CountConfig, SeedCount, count_seeds
from reconstruct.count.density import gaussian_density, gaussian_density_brute
from reconstruct.count.maxima import algorithm1_literal, local_maxima, local_maxima_indices
from reconstruct.count.total import TotalConfig, TotalEstimate, estimate_total

__all__ = [
    "local_maxima_indices",
    "local_maxima",
    "algorithm1_literal",
    "gaussian_density",
    "gaussian_density_brute",
    "CountConfig",
    "SeedCount",
    "count_seeds",
    "TotalConfig",
    "TotalEstimate",
    "estimate_total",
    "Count2DConfig",
    "views_90",
    "image_count",
    "fully_inside",
    "count2d",
]
