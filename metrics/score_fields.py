"""The names of a panicle score's figures: which go into tables, and which way each improves.

Apart from :mod:`metrics.panicle_score` so that what only reads or compares scores (the gates, the
report, the validation tables) knows them without importing the scoring loop and its renderers.
"""

from __future__ import annotations

TABLE_FIELDS = (
    "ab_mse",
    "ab_ssim",
    "psnr",
    "n_seeds",
    "lovo_ab_mse",
    "lovo_ab_ssim",
    "rel_ab_mse",
    "lovo_rel_ab_mse",
)
"""The :class:`metrics.panicle_score.PanicleScore` fields that score tables carry: the noise and
ablation rows and the report's tables."""

LOWER_IS_BETTER = {
    "ab_mse": True,
    "ab_ssim": False,
    "psnr": False,
    "lovo_ab_mse": True,
    "lovo_ab_ssim": False,
    "lovo_psnr": False,
    "rel_ab_mse": True,
    "lovo_rel_ab_mse": True,
}
"""Which way each score of a :class:`metrics.panicle_score.PanicleScore` improves: True where a lower
value is a better reconstruction (the errors), False where a higher one is (the similarities).
Gates, validation and the report take a score's direction from here."""
