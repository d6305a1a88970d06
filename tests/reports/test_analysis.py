"""reports.analysis: the computations behind the report's tables, on small hand-made inputs."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from metrics.aggregate import mean_ci
from reports.analysis import ci_rows, eligible_2d, median_panicle, pick_seed_patches, pick_views


def test_ci_rows_drops_gaps_and_keeps_empty_groups():
    """Non-finite and text cells are left out; a group without values is a row of NaN with n = 0."""
    df = pd.DataFrame(
        {
            "variant": ["a", "a", "a", "b", "b"],
            "m": [0.1, float("nan"), 0.3, float("inf"), "n/a"],
        }
    )
    ci = ci_rows(df, "variant", ["m"], ["a", "b"])
    assert list(ci.columns) == ["variant", "metric", "n", "mean", "ci_low", "ci_high"]
    a, b = ci.iloc[0], ci.iloc[1]
    want = mean_ci([0.1, 0.3])
    assert (a["n"], a["mean"], a["ci_low"], a["ci_high"]) == (2, want.mean, want.low, want.high)
    assert b["n"] == 0 and math.isnan(b["mean"]) and math.isnan(b["ci_low"]) and math.isnan(b["ci_high"])


def test_median_panicle():
    assert median_panicle([]) is None
    assert median_panicle([("p2", 0.3), ("p0", 0.1), ("p1", 0.2), ("p3", math.nan)]) == "p1"
    assert median_panicle([("p1", 0.2), ("p0", 0.2)]) == "p0"  # ties by id, lower median
    assert median_panicle([("p1", math.nan), ("p0", math.nan)]) == "p1"  # no score: the first pair


def test_pick_views_is_one_seeded_draw_per_panicle_in_order():
    count2d = {
        p: {
            "all_fully_visible": p != "c",
            "counts_90": [10 * i + j for j in range(4)],
            "views_90": list("wxyz"),
        }
        for i, p in enumerate("abcd")
    }
    sel = eligible_2d(count2d, {"a": 1.0, "b": 2.0, "c": 3.0})
    assert (sel.visible, sel.cut, sel.eligible) == (["a", "b", "d"], ["c"], ["a", "b"])
    picked, views = pick_views(count2d, sel.eligible, {"a": 1.0, "b": 2.0}, {"a": 5.0}, {}, seed=3)
    rng = np.random.default_rng(3)
    want = [int(rng.integers(4)) for _ in sel.eligible]
    assert picked["view_pick"].tolist() == want
    assert picked["count_2d"].tolist() == [float(10 * i + k) for i, k in enumerate(want)]
    assert math.isnan(picked["count_3d"].iloc[1]) and math.isnan(picked["count_3d_total"].iloc[0])
    assert len(views) == 8 and views["count_2d"].tolist() == [
        float(10 * i + j) for i in range(2) for j in range(4)
    ]


@pytest.mark.parametrize(
    ("n_seeds", "which"), [(1, ["only"]), (3, ["best", "worst"]), (8, ["best"] * 3 + ["worst"] * 3)]
)
def test_pick_seed_patches(n_seeds, which):
    seeds = pd.DataFrame(
        {"frame_id": ["000"] * n_seeds, "u": np.arange(n_seeds, dtype=float), "ssim": np.arange(n_seeds) / 10}
    )
    seeds.loc[len(seeds)] = ["000", 99.0, float("nan")]  # no score: never shown
    pick, k = pick_seed_patches(seeds, 3)
    assert pick["which"].tolist() == which and k == max(1, min(3, n_seeds // 2))
    assert pick["ssim"].iloc[0] == seeds["ssim"].max()  # the best first
    worst = pick.loc[pick["which"] == "worst", "ssim"]
    assert worst.empty or worst.iloc[0] == seeds["ssim"].min()  # the worst from the very worst up
