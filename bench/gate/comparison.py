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
    """It moved in its bad direction by more than ``tolerance``, or it is not finite."""


def compare_figures(
    values: Mapping[str, float],
    baseline: Mapping[str, float],
    lower_is_better: Mapping[str, bool],
    tolerances: Mapping[str, float],
) -> list[Comparison]:
    """Every figure of ``baseline`` (in its order) against ``values``.

    A figure is worse when it moved in its bad direction (up where ``lower_is_better``, down
    elsewhere) by more than its tolerance, or when its value is NaN or infinite (a broken run).
    Raises ``KeyError`` where ``values`` lacks a figure of ``baseline``: callers decide what a
    missing figure means.
    """
    out = []
    for name, b in baseline.items():
        v = values[name]
        bad = (v - b) if lower_is_better[name] else (b - v)
        worse = (not math.isfinite(v)) or bad > tolerances[name]
        out.append(Comparison(name, b, v, v - b, tolerances[name], bool(worse)))
    return out
