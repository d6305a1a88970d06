"""Regression gates: ``panicle check`` on a seeded synthetic tier, and a gate on a user's own score.json.

Both compare figures with one function (:func:`compare_figures`); they differ in where the baseline
and its tolerances come from (:mod:`bench.gate.check` measures them on the tier,
``python -m bench.gate.score_gate`` takes a relative tolerance).  The names are imported on first use,
so that the light score gate does not load the pipeline that ``panicle check`` runs.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submodules=["score_gate"],
    submod_attrs={
        "check": [
            "BASELINE_VERSION",
            "ERROR_FIGURES",
            "FIGURES",
            "K_SIGMA",
            "LOWER_IS_BETTER",
            "REL_FLOOR",
            "SCORE_FIGURES",
            "CheckConfig",
            "apply_overrides",
            "build_baseline",
            "compare",
            "junit_xml",
            "load_baseline",
            "measure",
            "measure_with_seeds",
            "paired_rows",
            "table",
            "write_baseline",
            "write_junit",
        ],
        "comparison": ["Comparison", "compare_figures"],
        "paired": [
            "PAIRED_SCORES",
            "PairedConfig",
            "PairedResult",
            "compare_pairs",
            "compare_seeds",
            "run_units",
        ],
    },
)
