"""Scoring a cloud for the experiments: the score, its ``score.json`` and per-seed CSV, the score columns.

:data:`SCORES` are the columns of :data:`metrics.score_fields.TABLE_FIELDS` that are scores (each
with a direction in :data:`metrics.score_fields.LOWER_IS_BETTER`; ``n_seeds`` is a count): the
scores that the ablation summary averages and that validation correlates with the true error.
"""

from __future__ import annotations

import csv
import io
import logging

import numpy as np

from metrics.panicle_score import MIN_COVERAGE, PanicleScore, ScoreConfig, score_panicle
from metrics.score_fields import LOWER_IS_BETTER, TABLE_FIELDS
from reconstruct.io import Panicle
from reconstruct.provenance import provenance

log = logging.getLogger(__name__)

SCORES = tuple(f for f in TABLE_FIELDS if f in LOWER_IS_BETTER)
"""The scores among the table fields, in table order (``ab_mse``, ``ab_ssim``, ``psnr``, ...)."""


def score_cloud(
    panicle: Panicle,
    points: np.ndarray,
    colors: np.ndarray,
    frame: np.ndarray | None,
    poses: np.ndarray | None,
    score_config: ScoreConfig,
) -> PanicleScore:
    """Score a cloud against a panicle's photos (:func:`metrics.panicle_score.score_panicle`).

    Parameters
    ----------
    points : (n, 3) float, metres, world frame.
    colors : (n, 3) uint8 RGB.
    frame : (n,) int source frame of each point, or its Tracks (for the leave-one-view-out score), or None.
    poses : (m, 4, 4) camera-to-world poses to render with; None for the panicle's own.
    """
    s = score_panicle(points, colors, frame, panicle, poses, score_config)
    if s.low_coverage:
        cov = s.seeds["coverage"]
        log.warning(
            "%s: the render covers %.0f%% of the sampled circles on average (less than %.0f%%): the "
            "score is flagged low_coverage in score.json and does not rank with covered ones",
            panicle.id,
            100 * float(cov.mean()) if cov.size else 0.0,
            100 * MIN_COVERAGE,
        )
    return s


def score_json(s: PanicleScore, extra: dict | None = None) -> dict:
    """The content of ``score.json``: the score, ``extra`` keys, and the provenance of its config and seed."""
    out = s.to_json()
    cfg = out.pop("config", None)
    out.update(extra or {})
    out.update(provenance(cfg, seed=(cfg or {}).get("sampler", {}).get("seed"), with_date=False))
    return out


def seed_rows_csv(s: PanicleScore) -> str:
    """``score_seeds.csv``: one row per sampled seed (empty text when no seed was sampled)."""
    rows = s.seed_rows()
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    return buf.getvalue()
