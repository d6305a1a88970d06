"""Parsed command-line options turned into the configs of the stages (variants, pipeline, panicles, score)."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from metrics.features import FeatureSamplerConfig
from metrics.panicle_score import ScoreConfig
from metrics.sampler import SamplerConfig
from reconstruct.check import InputError
from reconstruct.config import VARIANT_NAMES, PipelineConfig
from reconstruct.io import Dataset, load_dataset
from reconstruct.segment import SegmentConfig
from reconstruct.stereo import StereoConfig


def variants(names: list[str] | None) -> list[str]:
    """Variant names from repeated and/or comma-separated options (default ``["ours"]``), each checked."""
    names = names or ["ours"]
    flat = [n for item in names for n in item.split(",") if n]
    bad = [n for n in flat if n not in VARIANT_NAMES]
    if bad:
        raise InputError(f"unknown variant {bad[0]!r}; choose from {', '.join(VARIANT_NAMES)}")
    return flat


def pipeline_base(args: argparse.Namespace) -> PipelineConfig:
    """The pipeline config that ``--own-segmentation``, ``--depth-dir`` and ``--disparity-dir`` ask for."""
    base = PipelineConfig()
    model = getattr(args, "segmenter_model", None)
    if model is not None and not Path(model).is_file():
        raise InputError(f"{model}: --segmenter-model is not a file")
    base = replace(
        base,
        segment=SegmentConfig(
            use_dataset_masks=not getattr(args, "own_segmentation", False),
            segmenter=getattr(args, "segmenter", "classical") or "classical",
            model=model,
        ),
    )
    if getattr(args, "depth_dir", None):
        d = folder_option(args.depth_dir, "--depth-dir")
        base = replace(base, depth_dir=d, fit_depth_range=False)
    if getattr(args, "disparity_dir", None):
        d = folder_option(args.disparity_dir, "--disparity-dir")
        base = replace(
            base, stereo=StereoConfig(backend="precomputed", disparity_dir=d), fit_depth_range=False
        )
    return base


def folder_option(value: str, option: str) -> Path:
    """The folder an option names; :class:`InputError` naming the option where it is not a folder."""
    d = Path(value)
    if not d.is_dir():
        raise InputError(f"{d}: {option} is not a folder")
    return d


def select_panicles(dataset: Path, wanted: list[str] | None) -> tuple[Dataset, list[str]]:
    """The dataset and the ids of the panicles ``--panicle`` names (all without it), in dataset order."""
    ds = load_dataset(dataset)
    ids = list(ds.panicle_ids)
    if wanted:
        missing = [p for p in wanted if p not in ids]
        if missing:
            raise InputError(f"{dataset}: no panicle {missing[0]!r} (have {', '.join(ids)})")
        ids = [p for p in ids if p in wanted]
    return ds, ids


FEATURE_OPTIONS = {"patch_radius": "radius_px", "min_distance": "min_distance_px"}
"""The feature sampler's own options: argparse name (``--patch-radius``, ...) -> its
:class:`~metrics.features.FeatureSamplerConfig` field."""


def sampler_config(args: argparse.Namespace) -> SamplerConfig | FeatureSamplerConfig:
    """The patch sampler of ``--sampler``, ``--k``, ``--score-seed`` and the feature options.

    ``--patch-radius`` and ``--min-distance`` with the seed sampler are refused: it sizes each
    circle from its seed's area and spaces nothing, so they would be ignored without a word.
    """
    given = {f: getattr(args, a) for a, f in FEATURE_OPTIONS.items() if getattr(args, a, None) is not None}
    kind = getattr(args, "sampler", "seeds")
    if kind == "features":
        return replace(FeatureSamplerConfig(), k=args.k, seed=args.score_seed, **given)
    if kind != "seeds":
        raise InputError(f"unknown sampler {kind!r}; choose seeds or features")
    if given:
        option = "--" + next(a for a, f in FEATURE_OPTIONS.items() if f in given).replace("_", "-")
        raise InputError(
            f"{option} applies to --sampler features (the seed sampler sizes each circle by its seed)"
        )
    return replace(SamplerConfig(), k=args.k, seed=args.score_seed)


def score_config(args: argparse.Namespace) -> ScoreConfig:
    """The score config of the ``scoring`` options (``--renderer``, ``--sampler``, ``--k``, ...)."""
    return ScoreConfig(
        sampler=sampler_config(args),
        renderer=args.renderer,
        point_size=args.point_size,
        leave_one_view_out=not args.no_lovo,
        smooth_sigma_px=args.smooth,
    )
