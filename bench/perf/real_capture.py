"""The whole path on a real capture: distorted COLMAP model -> dense cloud -> score -> pose-noise response.

    python -m bench.perf.real_capture PATH [--work DIR] [--jobs 2] [--k 20]
        [--rot-deg 0.02,0.05,0.1,0.2,0.5] [--trans-rel 0.0005,0.001,0.002,0.005,0.01] [--trials 3]
        [--out bench/results/real_capture.json]

PATH holds ``sparse/0`` (a COLMAP model, any supported camera), ``images/`` and optionally
``masks/`` (object masks), e.g. ``../shared/realdata/alexander`` (never copied into the
repository: its licence is not the project's).  The benchmark

1. imports it (``panicle import colmap PATH/sparse/0 PATH/images --masks PATH/masks --points``),
   undistorting the photos;
2. reconstructs it densely from the posed monocular views (``panicle reconstruct``: each frame
   with its best neighbours as stereo pairs, :mod:`reconstruct.monocular`);
3. measures how much of each view's object mask the leave-one-view-out render of the dense and of
   the sparse cloud covers (the splat renderer, the view's own points left out);
4. scores both clouds with texture patches (``--sampler features``, leave-one-view-out);
5. injects pose noise into the dense reconstruction as ``panicle noise`` does (the frames fused
   again with the perturbed poses, rendered with them): rotations of sigma ``--rot-deg`` degrees
   per axis, and translations of sigma ``--trans-rel`` times the scene centre's median depth per
   axis (SfM models have no metric scale), ``--trials`` draws each; the sparse cloud is rendered
   with the same perturbed poses (its points are fixed: they are not the frames' own);

and prints, per score and noise type, the Spearman correlation between the injected scale and the
score over all draws (the noise-free score included), with the timings.  Everything is written to
the JSON of ``--out``.  The work folder is reused: an import or a reconstruction already there is
kept (delete it to measure them again).
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from bench.experiments import reconstruct_run, score_cloud
from bench.perf import RESULTS
from metrics.features import FeatureSamplerConfig
from metrics.panicle_score import ScoreConfig, point_labels
from metrics.render import get_renderer, prepare_cloud
from metrics.score_fields import LOWER_IS_BETTER
from reconstruct import camera as cam
from reconstruct.config import PipelineConfig
from reconstruct.frames import frame_clouds
from reconstruct.fuse import fuse
from reconstruct.io import import_colmap, load_panicle, read_cloud, read_poses, write_json
from reconstruct.monocular import fusion_voxel, scene_depths
from reports.stats import spearman

log = logging.getLogger(__name__)

SCORES = ("lovo_ab_mse", "lovo_ab_ssim", "lovo_rel_ab_mse", "ab_mse", "ab_ssim", "rel_ab_mse")
"""The scores reported (leave-one-view-out first: the ones meant for comparing reconstructions)."""
NOISE_SEED = 20261218
"""Base of the noise draws: ``SeedSequence([NOISE_SEED, kind, trial])``."""


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line (module docstring)."""
    ap = argparse.ArgumentParser(prog="python -m bench.perf.real_capture", description=__doc__.split("\n")[0])
    ap.add_argument("path", type=Path, metavar="PATH", help="capture folder: sparse/0, images/, masks/")
    ap.add_argument("--work", type=Path, default=Path("bench/results/real_capture_work"), help="work folder")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes of the reconstruction")
    ap.add_argument("--k", type=int, default=20, help="texture patches per image")
    ap.add_argument(
        "--point-size", type=int, default=2, help="splat side, pixels (2: the dense cloud's cell of 2 px)"
    )
    ap.add_argument(
        "--smooth", type=float, default=2.0, help="score's pre-smoothing sigma, pixels (the cloud's spacing)"
    )
    ap.add_argument(
        "--rot-deg", default="0.02,0.05,0.1,0.2,0.5", help="rotation noise sigmas, degrees per axis"
    )
    ap.add_argument("--trans-rel", default="0.0005,0.001,0.002,0.005,0.01", help="translation noise sigmas")
    ap.add_argument("--trials", type=int, default=3, help="draws per noise scale")
    ap.add_argument("--out", type=Path, default=RESULTS / "real_capture.json", help="JSON written")
    return ap.parse_args(argv)


def noisy_poses(poses: np.ndarray, kind: str, sigma: float, trial: int) -> np.ndarray:
    """``poses`` (n, 4, 4) each right-multiplied by a random rotation (``kind`` "rot", sigma radians
    per axis) or translation ("trans", sigma model units per axis); the draw depends on kind and trial."""
    rng = np.random.default_rng(np.random.SeedSequence([NOISE_SEED, 0 if kind == "rot" else 1, trial]))
    z = rng.standard_normal((len(poses), 3)) * sigma
    zero = np.zeros(3)
    d = [cam.small_transform(zi, zero) if kind == "rot" else cam.small_transform(zero, zi) for zi in z]
    return np.einsum("nij,njk->nik", poses, np.stack(d))


def lovo_coverage(panicle, points, colors, sources, poses, point_size: int) -> list[float]:
    """Per view: the share of its object-mask pixels the leave-one-view-out splat render covers."""
    labels = point_labels(sources, len(points), len(panicle.frame_ids), str(panicle.root))
    cloud = prepare_cloud(points, colors, labels)
    r = get_renderer("splat", point_size=point_size)
    K, w, h = panicle.calib.K_left, panicle.calib.width, panicle.calib.height
    out = []
    for i, fid in enumerate(panicle.frame_ids):
        obj = panicle.load_object(fid)
        if obj is None:
            obj = np.ones((h, w), bool)
        depth = r.render(cloud, None, K, poses[i], w, h, exclude_label=i).depth
        out.append(float((depth[obj] > 0).mean()) if obj.any() else float("nan"))
    return out


def _score_row(s) -> dict:
    return {k: getattr(s, k) for k in SCORES}


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark (module docstring); prints a table, writes JSON."""
    args = parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    path = args.path
    work = args.work
    ds, name = work / "data", path.name
    result: dict = {"capture": str(path), "timings_s": {}}
    folder = ds / name
    if not (folder / "poses.json").is_file():
        t = time.perf_counter()
        masks = path / "masks" if (path / "masks").is_dir() else None
        imp = import_colmap(path / "sparse" / "0", path / "images", folder, masks_dir=masks, points=True)
        result["timings_s"]["import"] = time.perf_counter() - t
        result["import"] = {
            "frames": len(imp.frame_ids),
            "camera_model": imp.camera_model,
            "points": imp.points,
        }
    p = load_panicle(folder, require_right=False)
    run = work / "run"
    base = PipelineConfig()
    if not (run / name / "ours" / "run.json").is_file():
        t = time.perf_counter()
        reconstruct_run(ds, run, [name], ["ours"], base, score=None, jobs=args.jobs)
        result["timings_s"]["reconstruct"] = time.perf_counter() - t
    dense = read_cloud(run / name / "ours" / "cloud.ply")
    sparse = read_cloud(folder / "colmap_points.ply")
    poses = np.stack([f.T_world_cam for f in read_poses(folder / "poses.json")])
    result["points"] = {"dense": len(dense.points), "sparse": len(sparse.points)}

    t = time.perf_counter()
    cov = {
        k: lovo_coverage(p, c.points, c.colors, c.sources, poses, args.point_size)
        for k, c in (("dense", dense), ("sparse", sparse))
    }
    result["timings_s"]["coverage"] = time.perf_counter() - t
    result["lovo_object_coverage"] = {
        k: {
            "min": float(np.nanmin(v)),
            "median": float(np.nanmedian(v)),
            "mean": float(np.nanmean(v)),
            "per_view": v,
        }
        for k, v in cov.items()
    }

    score = ScoreConfig(
        sampler=FeatureSamplerConfig(k=args.k),
        leave_one_view_out=True,
        point_size=args.point_size,
        smooth_sigma_px=args.smooth,
    )
    result["score_config"] = {"k": args.k, "point_size": args.point_size, "smooth_sigma_px": args.smooth}
    t = time.perf_counter()
    clean = {
        k: _score_row(score_cloud(p, c.points, c.colors, c.sources, poses, score))
        for k, c in (("dense", dense), ("sparse", sparse))
    }
    result["timings_s"]["score_both"] = time.perf_counter() - t
    result["scores"] = clean

    frames = frame_clouds(p, base, cache_dir=run / name / "_frames")
    fuse_cfg = replace(base.fuse, voxel_m=fusion_voxel(poses, p.calib.K_left, base.monocular))
    depth = float(np.median(scene_depths(poses)))
    sigmas = {
        "rot": [np.radians(float(v)) for v in args.rot_deg.split(",")],
        "trans": [float(v) * depth for v in args.trans_rel.split(",")],
    }
    noise_rows = []
    t = time.perf_counter()
    for kind, levels in sigmas.items():
        for level, sigma in enumerate(levels, start=1):
            for trial in range(args.trials):
                P = noisy_poses(poses, kind, sigma, trial)
                cloud = fuse(frames, P, fuse_cfg)
                d = score_cloud(p, cloud.points, cloud.colors, cloud.frame, P, score)
                s = score_cloud(p, sparse.points, sparse.colors, sparse.sources, P, score)
                noise_rows.append(
                    {
                        "kind": kind,
                        "level": level,
                        "sigma": sigma,
                        "trial": trial,
                        "dense": _score_row(d),
                        "sparse": _score_row(s),
                    }
                )
                print(
                    f"{kind} level {level} trial {trial}: dense lovo_ab_ssim {d.lovo_ab_ssim:.4f} "
                    f"sparse {s.lovo_ab_ssim:.4f}",
                    file=sys.stderr,
                )
    result["timings_s"]["noise"] = time.perf_counter() - t
    result["noise"] = noise_rows
    result["spearman"] = _spearman(noise_rows, clean)
    _print(result)
    write_json(args.out, result)
    print(f"wrote {args.out}")
    return 0


def _spearman(rows: list[dict], clean: dict) -> dict:
    """Per cloud, noise kind and score: Spearman of (level, score) over the draws and the clean score
    (level 0), signed so that +1 means the score gets worse with more noise."""
    out: dict = {}
    for cloud in ("dense", "sparse"):
        for kind in ("rot", "trans"):
            sel = [r for r in rows if r["kind"] == kind]
            for k in SCORES:
                x = [0] + [r["level"] for r in sel]
                y = [clean[cloud][k]] + [r[cloud][k] for r in sel]
                sign = 1.0 if LOWER_IS_BETTER[k] else -1.0
                out[f"{cloud}/{kind}/{k}"] = sign * spearman(x, y)
    return out


def _print(result: dict) -> None:
    """The table of the run."""
    print(
        f"capture {result['capture']}: {result['points']['dense']} dense, "
        f"{result['points']['sparse']} sparse points"
    )
    for k, v in result["timings_s"].items():
        print(f"  {k:12s} {v:8.1f} s")
    for k, v in result["lovo_object_coverage"].items():
        print(
            f"  LOVO coverage of the object masks, {k}: min {v['min']:.3f} "
            f"median {v['median']:.3f} mean {v['mean']:.3f}"
        )
    print(
        f"{'score':18s} {'dense':>10s} {'sparse':>10s}   "
        "Spearman (+1 = worse with noise): dense rot / trans, sparse rot / trans"
    )
    for k in SCORES:
        sp = result["spearman"]
        print(
            f"{k:18s} {result['scores']['dense'][k]:10.4f} {result['scores']['sparse'][k]:10.4f}   "
            f"{sp[f'dense/rot/{k}']:+.3f} / {sp[f'dense/trans/{k}']:+.3f}   "
            f"{sp[f'sparse/rot/{k}']:+.3f} / {sp[f'sparse/trans/{k}']:+.3f}"
        )


if __name__ == "__main__":
    sys.exit(main())
