"""Reconstruct and count: from a panicle's stereo pairs and arm poses to a fused cloud and a seed count.

The stages, one module or package each (docs/design.md maps every step of the paper to its
function): :mod:`reconstruct.io` (dataset format v1, clouds, run folders, importers),
:mod:`reconstruct.stereo` and :mod:`reconstruct.rectify` (disparities), :mod:`reconstruct.segment`
(seed instances), :mod:`reconstruct.frames` (per-frame labelled clouds), :mod:`reconstruct.register`
(pose refinement), :mod:`reconstruct.fuse` (one cloud), :mod:`reconstruct.count` (seed count) and
:mod:`reconstruct.pipeline`, which chains them per ablation variant; :mod:`reconstruct.evaluate`
compares a result with synthetic ground truth.  The names below are imported on first use, so that
importing one stage does not import every library behind the others.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submodules=[
        "camera",
        "check",
        "config",
        "constants",
        "count",
        "evaluate",
        "frames",
        "fuse",
        "io",
        "pipeline",
        "provenance",
        "rectify",
        "register",
        "segment",
        "stereo",
    ],
    submod_attrs={
        "check": ["DatasetError", "InputError"],
        "constants": ["SEED_DIAMETER_M", "SEED_RADIUS_M"],
        "count": ["CountConfig", "count_seeds", "estimate_total", "local_maxima"],
        "frames": ["FrameCloud", "frame_cloud"],
        "fuse": ["FuseConfig", "FusedCloud", "fuse"],
        "io": ["load_dataset", "load_panicle", "read_cloud"],
        "config": ["VARIANT_NAMES", "PipelineConfig", "variant_config"],
        "pipeline": ["reconstruct_panicle"],
        "register": ["RegisterConfig", "register"],
        "segment": ["SegmentConfig", "segment_seeds"],
        "stereo": ["StereoConfig", "compute_disparity"],
    },
)
