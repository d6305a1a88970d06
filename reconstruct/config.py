"""The pipeline's settings: one :class:`PipelineConfig` per reconstruction, and the paper's five ablation
variants as configs (:func:`variant_config`).

Apart from :mod:`reconstruct.pipeline`, which runs the stages, so that a config can be built,
pickled to a worker and read back there without importing the registration's and the counting's
libraries (Open3D, scikit-learn): the harnesses send one with every unit of work.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

from reconstruct.check import InputError
from reconstruct.count.config import CountConfig
from reconstruct.count.total import TotalConfig
from reconstruct.fuse import FuseConfig
from reconstruct.monocular import MonocularConfig
from reconstruct.register.config import VARIANTS, RegisterConfig
from reconstruct.segment import SegmentConfig
from reconstruct.stereo import StereoConfig

VARIANT_NAMES = tuple(VARIANTS)
"""``ours``, ``no-shift``, ``no-final-opt``, ``full-cloud-icp``, ``arm-kinematics``."""


@dataclass(frozen=True)
class PipelineConfig:
    """Configuration of every stage of one reconstruction."""

    variant: str = "ours"
    """Name recorded with the results (one of :data:`VARIANT_NAMES`)."""
    stereo: StereoConfig = field(default_factory=StereoConfig)
    """Stereo matching; its disparity range is fitted to each panicle's working distance."""
    segment: SegmentConfig = field(default_factory=SegmentConfig)
    """Seed instances: the dataset's masks when present (``use_dataset_masks``), else the built-in
    segmenter."""
    register: RegisterConfig = field(default_factory=RegisterConfig)
    """Pose refinement; the variants differ only here."""
    fuse: FuseConfig = field(default_factory=FuseConfig)
    """Fusion voxel size."""
    count: CountConfig = field(default_factory=CountConfig)
    """3D seed counting."""
    total: TotalConfig = field(default_factory=TotalConfig)
    """Completion of the count with the hidden seeds (``count.json``'s ``total``)."""
    min_frames: int = 4
    """Fewest usable frames (valid depth) a panicle needs."""
    fit_depth_range: bool = True
    """Fit the stereo disparity range to the depth range implied by the poses."""
    depth_dir: Path | None = None
    """Per-frame depth maps ``<depth_dir>/<frame id>.npy`` (float metres along the left camera's optical axis,
    0 or NaN = none) used instead of stereo."""
    monocular: MonocularConfig = field(default_factory=MonocularConfig)
    """How a capture without a right camera is reconstructed: each frame with its best posed neighbours
    as stereo pairs (:mod:`reconstruct.monocular`)."""


def variant_config(name: str, base: PipelineConfig | None = None) -> PipelineConfig:
    """The pipeline config of a named variant (``base`` supplies the other stages)."""
    if name not in VARIANTS:
        raise InputError(f"unknown variant {name!r}; choose from {', '.join(VARIANT_NAMES)}")
    base = base or PipelineConfig()
    return replace(base, variant=name, register=replace(VARIANTS[name], **_register_overrides(base.register)))


def _register_overrides(reg: RegisterConfig) -> dict:
    """Fields of ``reg`` that differ from the default and are not variant switches."""
    switches = {"enabled", "use_shift_search", "use_pose_graph", "icp_points", "pair_method"}
    default = RegisterConfig()
    return {
        k: getattr(reg, k)
        for k in reg.__dataclass_fields__
        if k not in switches and getattr(reg, k) != getattr(default, k)
    }
