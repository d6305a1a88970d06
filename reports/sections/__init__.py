"""The report's sections, one function each, from a scanned run folder to HTML."""

import lazy_loader as _lazy

# Imported on first use, so that importing one module of the package does not import the others.
__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submod_attrs={
        "cloud3d": ["section_pose_ring", "section_viewer"],
        "counts": ["section_2d3d", "section_counts"],
        "run_info": ["header", "section_timing"],
        "scores": ["section_ablation", "section_noise", "section_validation"],
        "sweep": ["section_sweep"],
        "verdict": ["section_verdict"],
        "views": ["section_qualitative"],
    },
)
