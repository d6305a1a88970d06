"""The comparison both gates share: each figure against its baseline, in its bad direction, with a tolerance.

``panicle check`` (:mod:`bench.gate.check`) and ``python -m bench.gate.score_gate`` differ only in
how they make the tolerances: the first reads them from its baseline file (measured run-to-run
spread plus a floor), the second takes one relative tolerance for every figure.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import NamedTuple


class Comparison(NamedTuple):
    """One figure compared with its baseline."""

    name: str
    baseline: float
    value: float
    delta: float
    """``value - baseline``."""
    tolerance: float
    """How far the figure may move in its bad direction before it counts as worse."""
    worse: bool
    """It moved in its bad direction by more than ``tolerance`` (or, where the caller asks for it, it is
    not finite)."""


def compare_figures(
    values: Mapping[str, float],
    baseline: Mapping[str, float],
    lower_is_better: Mapping[str, bool],
    tolerances: Mapping[str, float],
    *,
    nonfinite_is_worse: bool,
) -> list[Comparison]:
    """Every figure of ``baseline`` (in its order) against ``values``.

    A figure is worse when it moved in its bad direction (up where ``lower_is_better``, down
    elsewhere) by more than its tolerance.  Raises ``KeyError`` where ``values`` lacks a figure of
    ``baseline``: callers decide what a missing figure means.

    nonfinite_is_worse : also count a NaN or infinite value as worse (a broken run).  ``panicle check``
        does; the score gate does not, and keeps its plain comparison: a NaN is never worse there, an
        infinite value only where it lies in the bad direction (``ab_mse = inf`` is, ``ab_ssim = inf``
        is not), so its exit codes stay what they always were.
    """
    out = []
    for name, b in baseline.items():
        v = values[name]
        bad = (v - b) if lower_is_better[name] else (b - v)
        worse = (nonfinite_is_worse and not math.isfinite(v)) or bad > tolerances[name]
        out.append(Comparison(name, b, v, v - b, tolerances[name], bool(worse)))
    return out
