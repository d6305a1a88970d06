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

import lazy_loader as _lazy

# Imported on first use, so that importing one module of the package does not import the others.
__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submod_attrs={
        "count2d": ["Count2DConfig", "count2d", "fully_inside", "image_count", "views_90"],
        "config": ["CountConfig"],
        "count3d": ["SeedCount", "count_seeds"],
        "density": ["gaussian_density", "gaussian_density_brute"],
        "maxima": ["algorithm1_literal", "local_maxima", "local_maxima_indices"],
        "total": ["TotalConfig", "TotalEstimate", "estimate_total"],
    },
)
