"""The report's own settings (:class:`ReportConfig`): splits, seeds and picture sizes, shown on the page."""

from __future__ import annotations

from dataclasses import dataclass

from reconstruct.check import InputError


@dataclass(frozen=True)
class ReportConfig:
    """Settings of the report's own statistics and pictures (recorded on the page)."""

    n_splits: int = 10
    """Random train/test splits of :func:`reports.stats.split_rmse`."""
    test_fraction: float = 0.25
    """Test share of each split (the paper's 75/25)."""
    split_seed: int = 0
    """Seed of the splits."""
    view_seed: int = 0
    """Seed of the pick of the single 2D view per panicle (one of the four 90° views)."""
    n_seed_patches: int = 3
    """Best and worst seeds (by patch SSIM) shown each in the qualitative figure."""
    max_cloud_points: int = 80_000
    """Points drawn in the cloud picture (a seeded random subset above this)."""
    viewer_points: int = 40_000
    """Points per variant's cloud in the 3D viewer (a seeded random subset above this); each takes 9
    bytes before base64, so this bounds the page's size (the demo's is in ``docs/notes/report.md``)."""
    render_patches: bool = True
    """Re-render the saved cloud.ply for the rendered seed patches (else photo patches only)."""

    def __post_init__(self):
        """Refuse splits that cannot be drawn (no split, or an empty train or test part)."""
        if self.n_splits < 1 or not 0 < self.test_fraction < 1:
            raise InputError(
                f"n_splits must be >= 1 and 0 < test_fraction < 1; got {self.n_splits}, {self.test_fraction}"
            )
