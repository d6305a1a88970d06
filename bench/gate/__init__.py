"""Regression gates: ``panicle check`` on a seeded synthetic tier, and a gate on a user's own score.json."""

from bench.gate.check import (
    BASELINE_VERSION,
    ERROR_FIGURES,
    FIGURES,
    K_SIGMA,
    LOWER_IS_BETTER,
    REL_FLOOR,
    SCORE_FIGURES,
    CheckConfig,
    apply_overrides,
    build_baseline,
    compare,
    junit_xml,
    load_baseline,
    measure,
    table,
    write_baseline,
    write_junit,
)
from bench.gate.compare import Comparison, compare_figures

__all__ = [
    "LOWER_IS_BETTER",
    "FIGURES",
    "SCORE_FIGURES",
    "ERROR_FIGURES",
    "K_SIGMA",
    "REL_FLOOR",
    "BASELINE_VERSION",
    "CheckConfig",
    "apply_overrides",
    "measure",
    "build_baseline",
    "compare",
    "Comparison",
    "compare_figures",
    "table",
    "junit_xml",
    "load_baseline",
    "write_baseline",
    "write_junit",
]
