"""The run-information section's line on the seeds: which patch sampler, with which seed and K."""

from __future__ import annotations

from reports.config import ReportConfig
from reports.sections.run_info import _seeds_text


def test_seeds_line_names_the_patch_sampler():
    cfg = ReportConfig()
    seeds = {"seed": 3, "renderer": "splat", "config": {"sampler": {"k": 10, "seed": 3}}}
    old = _seeds_text(None, seeds, cfg)  # a score.json from before the "sampler" key
    assert old.startswith("seed sampler seed 3 (K = 10 seeds per image, renderer splat)")
    assert _seeds_text(None, {**seeds, "sampler": "seeds"}, cfg) == old
    feats = {**seeds, "sampler": "features", "config": {"sampler": {"k": 8, "seed": 3, "radius_px": 10.0}}}
    assert _seeds_text(None, feats, cfg).startswith(
        "feature sampler seed 3 (K = 8 texture features per image, renderer splat)"
    )
