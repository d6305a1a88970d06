"""The reconstruction pipeline end to end, and its five ablation variants.

Stages (one module each): stereo -> per-frame clouds (``reconstruct.stereo``)
labelled with seed instances (``reconstruct.segment``) -> registration
(``reconstruct.register``: IoU shift search, seed ICP, pose graph LM) ->
fusion (``reconstruct.fuse``) -> counting (``reconstruct.count``).

A variant is a :class:`PipelineConfig` (:func:`variant_config`); nothing
branches on the variant's name. Per-frame clouds do not depend on the
variant and are cached once per panicle (``<run>/<panicle>/_frames/``), so
the five variants, the noise harness and a resumed run all reuse them.
"""

from __future__ import annotations

import csv
import functools
import io
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from reconstruct import camera as cam
from reconstruct.count import CountConfig, TotalConfig, count_seeds, estimate_total, write_seed_sites_ply
from reconstruct.dataset import DatasetError, Panicle, write_poses
from reconstruct.fuse import FuseConfig, FusedCloud, fuse, seed_centres
from reconstruct.io import atomic_path, write_json, write_text
from reconstruct.provenance import provenance
from reconstruct.register import VARIANTS, RegisterConfig, make_frame, pose_errors, register
from reconstruct.segment import SegmentConfig, frame_instances
from reconstruct.stereo import FrameCloud, StereoConfig, frame_cloud

log = logging.getLogger(__name__)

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
    """Seed instances: the dataset's masks when present (``use_dataset_masks``), else the built-in segmenter."""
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
    0 or NaN = none) used instead of stereo: the way to reconstruct a monocular capture."""


def variant_config(name: str, base: PipelineConfig | None = None) -> PipelineConfig:
    """The pipeline config of a named variant (``base`` supplies the other stages)."""
    if name not in VARIANTS:
        raise ValueError(f"unknown variant {name!r}; choose from {', '.join(VARIANT_NAMES)}")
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


# ------------------------------------------------------------------ working distance


def scene_centre(poses: np.ndarray) -> np.ndarray:
    """Least-squares point closest to every camera's optical axis (world, metres)."""
    return cam.optical_axes_point(poses)


def depth_range(poses: np.ndarray, *, rel_margin: float = 0.35) -> tuple[float, float]:
    """Depth interval (m) around the scene centre seen by every camera, +/- ``rel_margin``."""
    c = scene_centre(poses)
    z = np.array([(cam.invert(T)[:3, :3] @ c + cam.invert(T)[:3, 3])[2] for T in poses])
    z = z[z > 0]
    if len(z) == 0:
        raise ValueError(
            "no camera looks towards the common scene centre; check the poses' convention (camera-to-world, OpenCV)"
        )
    return float(z.min() * (1 - rel_margin)), float(z.max() * (1 + rel_margin))


# ------------------------------------------------------------------ per-frame clouds


def _save_frame(path: Path, fc: FrameCloud) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(
                fh,
                points=fc.points,
                colors=fc.colors,
                pixels=fc.pixels,
                frame=np.int64(fc.frame),
                instance=fc.instance,
                score=fc.score,
            )


def _load_frame(path: Path) -> FrameCloud:
    with np.load(path) as z:
        return FrameCloud(
            points=z["points"],
            colors=z["colors"],
            pixels=z["pixels"],
            frame=int(z["frame"]),
            instance=z["instance"],
            score=z["score"],
        )


def load_depth(folder: Path, frame_id: str, shape: tuple[int, int]) -> np.ndarray:
    """``<folder>/<frame_id>.npy`` as (h, w) float64 metres (0 where NaN or <= 0); one-line errors naming the file."""
    path = Path(folder) / f"{frame_id}.npy"
    if not path.is_file():
        raise DatasetError(f"{path}: missing depth map for frame {frame_id}")
    try:
        d = np.load(path, allow_pickle=False).astype(np.float64)
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{path}: cannot read depth map ({exc})") from None
    if d.shape != tuple(shape):
        raise DatasetError(
            f"{path}: depth map is {d.shape[1] if d.ndim > 1 else '?'}x{d.shape[0]}, its image is {shape[1]}x{shape[0]}"
        )
    return np.where(np.isfinite(d) & (d > 0), d, 0.0)


def depth_frame_cloud(
    left: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    *,
    frame_index: int,
    mask: np.ndarray | None = None,
    scores: dict[int, float] | None = None,
) -> FrameCloud:
    """A :class:`FrameCloud` from a depth map of the left image (no stereo)."""
    pts, pix = cam.backproject_depth(depth, K)
    r, c = pix[:, 0], pix[:, 1]
    inst = mask[r, c].astype(np.int32) if mask is not None else np.zeros(len(pts), np.int32)
    table = scores or {}
    score = np.array(
        [table.get(int(i), 1.0 if scores is None else 0.0) if i else 0.0 for i in inst], dtype=np.float32
    )
    colors = left[r, c] if left.ndim == 3 else np.repeat(left[r, c][:, None], 3, axis=1)
    return FrameCloud(
        points=pts.astype(np.float32),
        colors=colors.astype(np.uint8),
        pixels=pix.astype(np.int64),
        frame=int(frame_index),
        instance=inst,
        score=score,
    )


def frames_key(config: PipelineConfig) -> str:
    """Short hash of the settings a frame cloud depends on (stereo, segmentation), naming its cache folder."""
    import hashlib
    import json

    from reconstruct.provenance import config_dict

    text = json.dumps(
        {
            "stereo": config_dict(config.stereo),
            "segment": config_dict(config.segment),
            "fit_depth_range": config.fit_depth_range,
            "depth_dir": str(config.depth_dir),
        },
        sort_keys=True,
        default=str,
    )
    return hashlib.sha1(text.encode()).hexdigest()[:12]


def frame_clouds(
    panicle: Panicle,
    config: PipelineConfig,
    cache_dir: Path | None = None,
    progress: Callable[[], None] | None = None,
    only: Sequence[int] | None = None,
) -> list[FrameCloud]:
    """Stereo clouds of every frame (left camera frame), from the cache when present.

    The cache lives in ``cache_dir/<frames_key(config)>/<frame id>.npz``, so
    runs with other stereo or segmentation settings never read each other's
    clouds. Frames without valid depth or without seeds are kept (empty or
    seedless) with a warning; the caller decides whether enough frames remain.
    ``only``: the indices of the frames to make (and return), e.g. one chunk
    of a panicle's frames per worker; the cache is the same.
    """
    if panicle.calib.monocular and config.depth_dir is None:
        from reconstruct.dataset import monocular_problem

        raise DatasetError(monocular_problem(panicle.root / "calib.json"))
    if cache_dir is not None:
        cache_dir = Path(cache_dir) / frames_key(config)
    stereo = config.stereo
    if config.fit_depth_range and stereo.backend == "sgbm":
        stereo = stereo.for_calibration(panicle.calib, depth_range(panicle.poses))
    out = []
    for i, fid in enumerate(panicle.frame_ids):
        if only is not None and i not in only:
            continue
        path = cache_dir / f"{fid}.npz" if cache_dir else None
        if path is not None and path.is_file():
            out.append(_load_frame(path))
        else:
            if (
                not panicle.right_path(fid).is_file()
                and stereo.backend == "sgbm"
                and config.depth_dir is None
            ):
                raise DatasetError(
                    f"{panicle.right_path(fid)}: missing right image; stereo needs both images "
                    "(or give --disparity-dir with precomputed disparities)"
                )
            seg = frame_instances(panicle, fid, config.segment)
            left = panicle.load_left(fid)
            if config.depth_dir is not None:
                fc = depth_frame_cloud(
                    left,
                    load_depth(Path(config.depth_dir), fid, left.shape[:2]),
                    panicle.calib.K_left,
                    frame_index=i,
                    mask=seg.mask,
                    scores=seg.scores,
                )
            else:
                right = panicle.load_right(fid) if stereo.backend == "sgbm" else left
                fc = frame_cloud(
                    left,
                    right,
                    panicle.calib,
                    frame_index=i,
                    mask=seg.mask,
                    scores=seg.scores,
                    config=stereo,
                    frame_id=fid,
                )
            if path is not None:
                _save_frame(path, fc)
            out.append(fc)
        if len(out[-1].points) == 0:
            log.warning("%s frame %s: no valid disparity; frame skipped", panicle.id, fid)
        elif not np.any(out[-1].instance > 0):
            log.warning("%s frame %s: no seeds in this frame", panicle.id, fid)
        if progress:
            progress()
    return out


# ------------------------------------------------------------------ one reconstruction


@dataclass(frozen=True)
class Reconstruction:
    """Everything one variant produced for one panicle (also written to its folder)."""

    poses: np.ndarray
    """(n, 4, 4) refined camera-to-world poses."""
    cloud: FusedCloud
    seeds: dict
    """Per-frame seed centres (columns of ``seeds.csv``)."""
    count: object
    """:class:`reconstruct.count.SeedCount`."""
    pose_error: dict | None
    timing: dict
    total: object = None
    """:class:`reconstruct.count.TotalEstimate` (visible count completed with the hidden seeds)."""


def _usable(frames: list[FrameCloud]) -> np.ndarray:
    return np.array([len(f.points) > 0 for f in frames])


def seeds_csv_text(seeds: dict, frame_ids: list[str]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["frame", "instance", "x", "y", "z", "score"])
    for f, i, (x, y, z), s in zip(seeds["frame"], seeds["instance"], seeds["xyz"], seeds["score"]):
        w.writerow(
            [frame_ids[int(f)], int(i), repr(float(x)), repr(float(y)), repr(float(z)), f"{float(s):.6g}"]
        )
    return buf.getvalue()


def gt_seed_surface(panicle: Panicle) -> np.ndarray:
    """(m, 3) world points of the GT seed surface: GT depth inside GT seed masks, back-projected with the true poses.

    Cached per panicle folder (the noise harness asks for it once per scale and trial); read-only.
    """
    return _gt_seed_surface(str(panicle.root))


@functools.lru_cache(maxsize=4)
def _gt_seed_surface(root: str) -> np.ndarray:
    from reconstruct.dataset import load_panicle

    panicle = load_panicle(Path(root), require_right=False)
    true = panicle.load_gt_poses()
    gt_pts = []
    for k, fid in enumerate(panicle.frame_ids):
        if not panicle.depth_gt_path(fid).is_file():
            continue
        depth = panicle.load_gt_depth(fid)
        if panicle.mask_path(fid).is_file():
            depth = np.where(panicle.load_mask(fid) > 0, depth, 0)
        pts, _ = cam.backproject_depth(depth, panicle.calib.K_left)
        gt_pts.append(cam.transform(true[k], pts))
    G = np.concatenate(gt_pts) if gt_pts else np.zeros((0, 3))
    G.setflags(write=False)
    return G


def gt_errors(
    panicle: Panicle, poses: np.ndarray, cloud: FusedCloud, *, max_points: int = 200_000, seed: int = 0
) -> dict:
    """Pose error against ``gt/poses_true.json`` and the cloud's Chamfer distance to the GT seed surfaces.

    The GT seed surface is every GT-depth pixel inside a GT seed mask,
    back-projected with the true pose. The reconstructed seed points are
    mapped into the true world frame with the best rigid alignment of the
    estimated onto the true camera centres (the same alignment the pose error
    uses), then ``chamfer_mm`` = mean of the two directed mean nearest-neighbour
    distances, in millimetres (both sides subsampled to ``max_points``, seeded).
    """
    from scipy.spatial import cKDTree

    true = panicle.load_gt_poses()
    err = pose_errors(poses, true)
    A = cam.umeyama(poses[:, :3, 3], true[:, :3, 3])
    rng = np.random.default_rng(seed)
    G = gt_seed_surface(panicle)
    rec = cloud.points[cloud.instance > 0].astype(np.float64)
    if len(G) and len(rec):
        G = G[rng.permutation(len(G))[:max_points]]
        R = cam.transform(A, rec[rng.permutation(len(rec))[:max_points]])
        d1 = cKDTree(G).query(R)[0].mean()
        d2 = cKDTree(R).query(G)[0].mean()
        err["chamfer_mm"] = float(0.5 * (d1 + d2) * 1000.0)
    else:
        err["chamfer_mm"] = float("nan")
    return err


def reconstruct_panicle(
    panicle: Panicle,
    frames: list[FrameCloud],
    config: PipelineConfig,
    out_dir: Path | None = None,
    *,
    workers: int = 1,
) -> Reconstruction:
    """Register, fuse and count one panicle from its per-frame clouds; write the run layout to ``out_dir``.

    ``workers``: threads for registration (:func:`reconstruct.register.register`); the result does not depend on it.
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
            frames[i].instance.astype(np.int64),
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
    reg = register(reg_frames, config.register, workers=workers)
    timing["register"] = time.perf_counter() - t0
    timing.update({f"register_{k}": v for k, v in reg.timings.items()})
    poses = priors.copy()
    poses[idx] = reg.poses
    t0 = time.perf_counter()
    cloud = fuse([frames[i] for i in idx], poses[idx], config.fuse)
    cloud = FusedCloud(cloud.points, cloud.colors, idx[cloud.frame].astype(np.int32), cloud.instance)
    seeds = seed_centres(frames, poses)
    timing["fuse"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    seed_pts = cloud.points[cloud.instance > 0].astype(np.float64)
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
    """The run layout of DESIGN.md for one panicle x variant (``run.json`` last: it marks completion)."""
    from metrics.cloud_io import write_ply

    out_dir = Path(out_dir)
    write_ply(out_dir / "cloud.ply", rec.cloud.points, rec.cloud.colors, rec.cloud.frame)
    write_poses(out_dir / "poses.json", panicle.frame_ids, rec.poses)
    write_text(out_dir / "seeds.csv", seeds_csv_text(rec.seeds, panicle.frame_ids))
    seed_pts = rec.cloud.instance > 0
    write_ply(
        out_dir / "seed_cloud.ply",
        rec.cloud.points[seed_pts],
        rec.cloud.colors[seed_pts],
        rec.cloud.frame[seed_pts],
    )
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


def count_json(count, total=None) -> dict:
    """Content of ``count.json``: the count of `count_seeds`, and its completion with hidden seeds under ``total``."""
    out = count.to_json_dict()
    if total is not None:
        out["total_estimate"] = round(float(total.total), 1)
        out["total"] = total.to_json_dict()
    return out


def read_seeds_csv(path: Path) -> np.ndarray:
    """(k, 3) world seed centres of a run's ``seeds.csv`` (empty when it has no rows)."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    try:
        return np.array(
            [[float(r["x"]), float(r["y"]), float(r["z"])] for r in rows], dtype=np.float64
        ).reshape(-1, 3)
    except (KeyError, ValueError) as exc:
        raise DatasetError(f"{path}: expected columns frame,instance,x,y,z,score ({exc})") from None


def recount_folder(folder: Path, config: CountConfig | None = None, total_config: TotalConfig | None = None):
    """Count a finished reconstruction folder again from ``seeds.csv``, ``seed_cloud.ply`` and ``poses.json``;
    rewrites count.json and seed_sites.ply. Returns the :class:`~reconstruct.count.SeedCount` and the
    :class:`~reconstruct.count.TotalEstimate` (None without a seed cloud or poses)."""
    from metrics.cloud_io import read_cloud
    from reconstruct.dataset import read_poses

    folder = Path(folder)
    centres = read_seeds_csv(folder / "seeds.csv")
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
