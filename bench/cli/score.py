"""``panicle score``: the ground-truth-free score of a cloud, or of every cloud of a run."""

from __future__ import annotations

import argparse
import json
import logging
from dataclasses import replace
from pathlib import Path

import numpy as np

from bench.cli.common import EXIT_OK
from bench.cli.options import score_config
from bench.experiments import score_cloud, score_json, seed_rows_csv
from metrics.panicle_score import ScoreConfig
from reconstruct.check import DatasetError, InputError
from reconstruct.io import Panicle, load_panicle, read_cloud, read_poses, write_json, write_text

log = logging.getLogger("panicle")

PATCH_WORDS = {"seeds": "seeds", "features": "feature patches"}
"""What the summary line calls the patches of each sampler (by its ``name``)."""


def run(args: argparse.Namespace) -> int:
    """Score ``--cloud`` against ``--panicle`` (or every ``cloud.ply`` of ``--dataset RUN``)."""
    cfg = score_config(args)
    if args.dataset:
        run_dir = Path(args.dataset)
        clouds = sorted(run_dir.glob("*/*/cloud.ply"))
        if not clouds:
            raise InputError(f"{run_dir}: no <panicle>/<variant>/cloud.ply to score")
        for c in clouds:
            meta = json.loads((c.parent / "run.json").read_text())
            p = load_panicle(Path(meta["dataset"]) / meta["panicle"], require_right=False)
            score_one(p, c, c.parent / "poses.json", c.parent / "score.json", cfg)
        return EXIT_OK
    if not args.cloud or not args.panicle:
        raise InputError("give --cloud FILE --panicle DATASET/ID (or --dataset RUN)")
    p = load_panicle(Path(args.panicle), require_right=False)
    out = Path(args.out) if args.out else Path(args.cloud).with_name("score.json")
    score_one(p, Path(args.cloud), Path(args.poses) if args.poses else None, out, cfg)
    return EXIT_OK


def panicle_poses(panicle: Panicle, poses_path: Path) -> np.ndarray:
    """(n, 4, 4) camera-to-world poses from ``poses_path``, in the panicle's frame order.

    Raises :class:`DatasetError` when the file's frame ids are not exactly the panicle's.
    """
    frames = read_poses(poses_path)
    by_id = {f.id: f.T_world_cam for f in frames}
    missing = [fid for fid in panicle.frame_ids if fid not in by_id]
    extra = [f.id for f in frames if f.id not in set(panicle.frame_ids)]
    if missing or extra:
        raise DatasetError(
            f"{poses_path}: frame ids do not match {panicle.root / 'poses.json'} "
            f"({'missing ' + missing[0] if missing else 'unknown ' + extra[0]})"
        )
    return np.stack([by_id[fid] for fid in panicle.frame_ids])


def score_one(
    panicle: Panicle, cloud_path: Path, poses_path: Path | None, out: Path, cfg: ScoreConfig
) -> None:
    """Score one cloud file; writes ``out`` (score.json) and ``<out stem>_seeds.csv`` beside it.

    poses_path : poses to render with; None renders with the panicle's own ``poses.json``.
    A cloud without per-point frame ids is scored without the leave-one-view-out score (with a warning).
    """
    cloud = read_cloud(cloud_path)
    poses = None if poses_path is None else panicle_poses(panicle, poses_path)
    if cloud.frame is None and cfg.leave_one_view_out:
        log.warning("%s has no per-point frame ids: leave-one-view-out score skipped", cloud_path)
        cfg = replace(cfg, leave_one_view_out=False)
    try:
        s = score_cloud(panicle, cloud.points, cloud.colors, cloud.sources, poses, cfg)
    except DatasetError:
        raise
    except InputError as exc:  # about the cloud and its frame ids: name the cloud's file
        raise DatasetError(f"{cloud_path}: {exc}") from None
    write_text(out.with_name(out.stem + "_seeds.csv"), seed_rows_csv(s))
    write_json(out, score_json(s, {"cloud": str(cloud_path)}))
    lovo = (
        f"  (leave-one-view-out: ab-MSE {s.lovo_ab_mse:.4g}, ab-SSIM {s.lovo_ab_ssim:.4f}, relative ab-MSE "
        f"{s.lovo_rel_ab_mse:.4f})"
        if s.lovo_ab_mse is not None
        else ""
    )
    print(
        f"{panicle.id}: ab-MSE {s.ab_mse:.4g}  ab-SSIM {s.ab_ssim:.4f}  PSNR {s.psnr:.2f} dB  "
        f"relative ab-MSE {s.rel_ab_mse:.4f}  "
        f"({s.n_seeds} {PATCH_WORDS[cfg.sampler.name]} in {s.n_images} images){lovo} -> {out}"
        + (
            "  [LOW COVERAGE: the render misses most sampled circles; not comparable]"
            if s.low_coverage
            else ""
        )
    )
