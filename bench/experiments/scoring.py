"""TODO: module docstring."""

from __future__ import annotations

import csv
import io

from metrics.panicle_score import TABLE_FIELDS


def score_cloud(panicle, points, colors, frame, poses, score_config):
    """Score a cloud against a panicle's photos (:class:`metrics.score.PanicleScore`)."""
    from metrics.panicle_score import score_panicle

    return score_panicle(points, colors, frame, panicle, poses, score_config)


def score_json(s, extra: dict | None = None) -> dict:
    from reconstruct.provenance import provenance

    out = s.to_json()
    cfg = out.pop("config", None)
    out.update(extra or {})
    out.update(provenance(cfg, seed=(cfg or {}).get("sampler", {}).get("seed"), with_date=False))
    return out


SCORE_FIELDS = TABLE_FIELDS
"""The scores of a :class:`metrics.score.PanicleScore` that go into the noise and ablation rows."""


def seed_rows_csv(s) -> str:
    rows = s.seed_rows()
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    return buf.getvalue()
