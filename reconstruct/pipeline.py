"""The reconstruction pipeline end to end, and its five ablation variants.

Stages (one module or package each): stereo (``reconstruct.stereo``) -> per-frame clouds
(``reconstruct.frames``) labelled with seed instances (``reconstruct.segment``)
-> registration (``reconstruct.register``: IoU shift search, each edge's
relative pose from seed landmarks (the default) or ICP, pose graph LM) -> fusion
(``reconstruct.fuse``) -> counting (``reconstruct.count``).

A variant is a :class:`~reconstruct.config.PipelineConfig` (:func:`~reconstruct.config.variant_config`);
nothing branches on the variant's name. Per-frame clouds do not depend on the variant and are cached
once per panicle (:func:`reconstruct.frames.frame_clouds`), so the five variants, the noise harness
and a resumed run all reuse them.
:func:`write_reconstruction` writes a run folder (``docs/design.md``, "The run
folder"); :func:`recount_folder` counts a finished one again.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from reconstruct import camera as cam
from reconstruct.check import DatasetError
from reconstruct.config import PipelineConfig
from reconstruct.count import (
    CountConfig,
    SeedCount,
    TotalConfig,
    TotalEstimate,
    count_seeds,
    estimate_total,
)
from reconstruct.evaluate import gt_errors
from reconstruct.frames import FrameCloud
from reconstruct.fuse import FusedCloud, fuse, seed_centres
from reconstruct.io import (
    Panicle,
    read_cloud,
    read_poses,
    read_seed_centres,
    seed_centres_csv,
    write_json,
    write_ply,
    write_poses,
    write_seed_sites_ply,
    write_text,
)
from reconstruct.monocular import fusion_voxel
from reconstruct.provenance import provenance
from reconstruct.register import make_frame, register

log = logging.getLogger(__name__)

# ------------------------------------------------------------------ one reconstruction


@dataclass(frozen=True)
class Reconstruction:
    """Everything one variant produced for one panicle (also written to its folder)."""

    poses: np.ndarray
    """(n, 4, 4) refined camera-to-world poses, one per frame (a frame without points keeps its prior)."""
    cloud: FusedCloud
    """The fused world cloud (``cloud.ply``); its ``frame`` indexes all the panicle's frames."""
    seeds: dict
    """Per-frame seed centres (columns of ``seeds.csv``)."""
    count: SeedCount
    """The 3D seed count (``count.json``, ``seed_sites.ply``)."""
    pose_error: dict | None
    """Errors against the ground truth (``pose_error.json``, :func:`reconstruct.evaluate.gt_errors`):
    millimetres and degrees by name; None without ground truth."""
    timing: dict
    """Seconds per stage (``timing.json``): ``register`` (and ``register_<step>`` from
    :class:`reconstruct.register.Registration`), ``fuse``, ``count``."""
    total: TotalEstimate | None = None
    """The visible count completed with the hidden seeds."""


def _usable(frames: list[FrameCloud]) -> np.ndarray:
    """(n,) bool: frames with at least one point."""
    return np.array([len(f.points) > 0 for f in frames])


def reconstruct_panicle(
    panicle: Panicle,
    frames: list[FrameCloud],
    config: PipelineConfig,
    out_dir: Path | None = None,
    *,
    workers: int = 1,
) -> Reconstruction:
    """Register, fuse and count one panicle from its per-frame clouds; write the run layout to ``out_dir``.

    ``workers``: threads for registration (:func:`reconstruct.register.register`); the result does
    not depend on it.
    """
    timing: dict[str, float] = {}
    usable = _usable(frames)
    if usable.sum() < config.min_frames:
        raise DatasetError(
            f"{panicle.root}: only {int(usable.sum())} frames with valid depth; "
            f"reconstruction needs at least {config.min_frames}"
        )
    K, w, h = panicle.calib.K_left, panicle.calib.width, panicle.calib.height
    priors = panicle.poses
    idx = np.nonzero(usable)[0]
    reg_frames = [
        make_frame(
            frames[i].points,
            frames[i].instance,
            frames[i].score,
            K,
            w,
            h,
            priors[i],
            name=f"{panicle.id}/{panicle.frame_ids[i]}",
            pixels=frames[i].pixels,
        )
        for i in idx
    ]
    t0 = time.perf_counter()
    poses = priors.copy()
    if any(np.any(frames[i].instance > 0) for i in idx):
        reg = register(reg_frames, config.register, workers=workers)
        timing.update({f"register_{k}": v for k, v in reg.timings.items()})
        poses[idx] = reg.poses
    else:
        log.warning(
            "%s: no seed in any frame: the seed-based registration has nothing to hold on to; "
            "keeping the given poses",
            panicle.id,
        )
    timing["register"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    fuse_config = config.fuse
    if panicle.calib.monocular and config.depth_dir is None:  # SfM units: a voxel of pixel footprints
        fuse_config = replace(fuse_config, voxel_m=fusion_voxel(priors, K, config.monocular))
    cloud = fuse([frames[i] for i in idx], poses[idx], fuse_config)
    cloud = FusedCloud(cloud.points, cloud.colors, idx[cloud.frame].astype(np.int32), cloud.instance)
    seeds = seed_centres(frames, poses)
    timing["fuse"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    seed_pts = cloud.seed_cloud.points.astype(np.float64)
    count = count_seeds(seeds["xyz"], seed_pts, config.count)
    total = estimate_total(count.sites, seed_pts, *cam.ring_axis(poses), config.total)
    timing["count"] = time.perf_counter() - t0
    perr = gt_errors(panicle, poses, cloud) if panicle.has_gt else None
    rec = Reconstruction(poses, cloud, seeds, count, perr, timing, total)
    if out_dir is not None:
        write_reconstruction(out_dir, panicle, rec, config)
    return rec


def write_reconstruction(
    out_dir: Path, panicle: Panicle, rec: Reconstruction, config: PipelineConfig
) -> None:
    """Write the run folder of one panicle x variant (``docs/design.md``, "The run folder").

    ``cloud.ply``, ``poses.json``, ``seeds.csv``, ``seed_cloud.ply``, ``count.json``,
    ``seed_sites.ply``, ``pose_error.json`` (with ground truth), ``timing.json``, and
    ``run.json`` (config and provenance) last: it marks the folder complete.
    """
    out_dir = Path(out_dir)
    write_ply(out_dir / "cloud.ply", rec.cloud.points, rec.cloud.colors, rec.cloud.frame)
    write_poses(out_dir / "poses.json", panicle.frame_ids, rec.poses)
    write_text(out_dir / "seeds.csv", seed_centres_csv(rec.seeds, panicle.frame_ids))
    seeds = rec.cloud.seed_cloud
    write_ply(out_dir / "seed_cloud.ply", seeds.points, seeds.colors, seeds.frame)
    write_json(out_dir / "count.json", count_json(rec.count, rec.total))
    write_seed_sites_ply(out_dir / "seed_sites.ply", rec.count.sites)
    if rec.pose_error is not None:
        write_json(out_dir / "pose_error.json", rec.pose_error)
    write_json(out_dir / "timing.json", rec.timing)
    write_json(
        out_dir / "run.json",
        {
            "panicle": panicle.id,
            "dataset": str(panicle.root.parent),
            "variant": config.variant,
            **provenance(config),
        },
    )


def count_json(count: SeedCount, total: TotalEstimate | None = None) -> dict:
    """Content of ``count.json``: the count of `count_seeds`, and its completion with hidden seeds
    under ``total``."""
    out = count.to_json_dict()
    if total is not None:
        out["total_estimate"] = round(float(total.total), 1)
        out["total"] = total.to_json_dict()
    return out


def recount_folder(
    folder: Path, config: CountConfig | None = None, total_config: TotalConfig | None = None
) -> tuple[SeedCount, TotalEstimate | None]:
    """Count a finished reconstruction folder again from ``seeds.csv``, ``seed_cloud.ply`` and ``poses.json``;
    rewrites count.json and seed_sites.ply. Returns the :class:`~reconstruct.count.SeedCount` and the
    :class:`~reconstruct.count.TotalEstimate` (None without a seed cloud or poses)."""
    folder = Path(folder)
    centres = read_seed_centres(folder / "seeds.csv")
    mask_points = None
    if (folder / "seed_cloud.ply").is_file():
        cloud = read_cloud(folder / "seed_cloud.ply", require_colors=False)
        mask_points = cloud.points.astype(np.float64)
    res = count_seeds(centres, mask_points, config)
    total = None
    if mask_points is not None and (folder / "poses.json").is_file():
        poses = np.stack([f.T_world_cam for f in read_poses(folder / "poses.json")])
        total = estimate_total(res.sites, mask_points, *cam.ring_axis(poses), total_config)
    write_json(folder / "count.json", count_json(res, total))
    write_seed_sites_ply(folder / "seed_sites.ply", res.sites)
    return res, total
