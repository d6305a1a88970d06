"""The report's sections, one function each, from a scanned run folder to HTML."""

from reports.sections.counts import section_2d3d, section_counts
from reports.sections.run_info import header, section_timing
from reports.sections.scores import section_ablation, section_noise, section_validation
from reports.sections.views import section_qualitative

__all__ = [
    "section_ablation",
    "section_noise",
    "section_validation",
    "section_counts",
    "section_2d3d",
    "section_qualitative",
    "section_timing",
    "header",
]
