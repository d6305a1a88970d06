"""The HTML report of a run folder (``panicle report RUN --out DIR``) and the statistics behind it.

:func:`build_report` writes the page; :class:`ReportConfig` holds its own
settings and :class:`ReportError` is what it raises on a run folder it
cannot read. :mod:`reports.stats` holds the paper's fit statistics.
"""

import lazy_loader as _lazy

# Attributes are imported on first use: ``reports.stats`` (which bench's experiments import) stays
# free of matplotlib, which ``build_report`` loads (and switches to its Agg back end) with the figures.
__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submod_attrs={
        "config": ["ReportConfig"],
        "report": ["build_report"],
        "run": ["ReportError"],
        "stats": ["LinearFit", "linear_fit", "spearman", "split_rmse"],
    },
)
