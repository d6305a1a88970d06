"""Where does the score's optimum lie? The αβ scores of a perfect-geometry cloud under known pose errors.

    python -m bench.perf.metric_bias DATASET [DATASET ...] [--panicles p000,p001,p002]
        [--renderers splat,surfel] [--out bench/results/metric_bias.json]

For synthetic panicles of each DATASET (same ``--seed`` and tier, e.g. one made with
``panicle synth --lighting flash`` and one with ``--lighting ambient``), every frame's
cloud is built from the ground truth: GT depth at every pixel that has one, coloured
from the left photo, seed instances from ``masks/``.  The clouds are fused (default
:class:`reconstruct.fuse.FuseConfig`) and scored with each renderer
(:class:`metrics.panicle_score.ScoreConfig` as ``panicle score`` has it, leave-one-view-out on)
under

* the true poses;
* every camera moved ``d`` along its own optical axis (``axial``; a systematic error no rigid
  alignment removes), along its own x axis (``lateral x``) and its own y axis (``lateral y``),
  ``d`` in :data:`SHIFTS_MM`;
* every camera turned by ``a`` about its own optical axis, ``a`` in :data:`ROLLS_DEG`;
* the true poses perturbed as ``panicle noise`` does at :data:`NOISE_SCALES`
  (:func:`bench.experiments.perturb_poses`: translation sigma = scale x 0.4 mm, rotation sigma =
  scale x 0.5 mrad; seed 0, trial 0).

A score that measures geometric error is best at the true poses.  Per panicle, renderer and
score the table says which poses scored best and by how much (relative) they beat the truth.
Depth comes from the ground truth, so stereo error plays no part: what is left is the
score's response to pose error, and to how a surface looks from different views.

Beside the scores, each row gives how the renderer's leave-one-view-out renders (every
``--every``-th camera, the cloud coloured by seed id; the surfel renderer without blending,
so that a pixel keeps its visible disc's id) draw the photo's seed pixels (``masks/``, GT
depth): ``nearer_seed`` is the share drawn as another seed more than 0.5 mm in front of the
photo's (a seed's outline fattened over its neighbour), ``seed_behind`` the share drawn as
another seed more than 0.5 mm behind (showing through a gap).  With exact geometry both would
be 0 for a renderer that decides each pixel at its centre.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

from bench.experiments import perturb_poses, score_cloud
from bench.perf import RESULTS
from metrics.panicle_score import ScoreConfig
from metrics.render import RENDERERS, Renderer, get_renderer, prepare_cloud
from metrics.render.surfel import SurfelConfig, SurfelRenderer
from metrics.score_fields import LOWER_IS_BETTER
from reconstruct import camera as cam
from reconstruct.evaluate import pose_errors
from reconstruct.frames import FrameCloud
from reconstruct.fuse import FusedCloud, fuse
from reconstruct.io import Panicle, load_panicle, write_json

log = logging.getLogger(__name__)

SCORES = ("lovo_ab_ssim", "lovo_ab_mse", "lovo_rel_ab_mse", "ab_ssim", "ab_mse")
"""The scores compared, in the order of the table's columns (directions from
:data:`metrics.score_fields.LOWER_IS_BETTER`)."""
SHIFTS_MM = (-0.3, -0.1, -0.05, 0.05, 0.1, 0.3)
"""Shifts of every camera along its own axes, mm."""
ROLLS_DEG = (-0.1, -0.05, 0.05, 0.1)
"""Turns of every camera about its own optical axis, degrees."""
NOISE_SCALES = (0.25, 0.5, 1.0, 2.0)
"""``panicle noise`` scales applied to the true poses."""


def gt_frame_clouds(panicle: Panicle) -> list[FrameCloud]:
    """Per-frame clouds from the GT depth (left camera frame), coloured from the left photos."""
    K = panicle.calib.K_left
    out = []
    for i, fid in enumerate(panicle.frame_ids):
        pts, pix = cam.backproject_depth(panicle.load_gt_depth(fid), K)
        rgb = panicle.load_left(fid)
        inst = panicle.load_mask(fid)[pix[:, 0], pix[:, 1]].astype(np.int32)
        out.append(
            FrameCloud(
                pts.astype(np.float32), rgb[pix[:, 0], pix[:, 1]], pix, i, inst, (inst > 0).astype(np.float32)
            )
        )
    return out


def perturbations(true: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """``(label, poses)``: the truth, per-camera shifts and turns of it, and noise-harness perturbations.

    true : (n, 4, 4) the true camera-to-world poses.  A shift or turn is applied in each camera's own
    frame (``T @ dT``).
    """
    out = [("true poses", true)]

    def moved(dT: np.ndarray) -> np.ndarray:
        return np.einsum("nab,bc->nac", true, dT)

    for axis, name in ((2, "axial"), (0, "lateral x"), (1, "lateral y")):
        for d in SHIFTS_MM:
            t = np.zeros(3)
            t[axis] = d / 1000.0
            out.append((f"{name} {d:+.2f} mm", moved(cam.rigid(None, t))))
    for a in ROLLS_DEG:
        R = cam.rotation_from_rotvec(np.array([0.0, 0.0, np.radians(a)]))
        out.append((f"roll {a:+.2f} deg", moved(cam.rigid(R, None))))
    for s in NOISE_SCALES:
        out.append((f"noise scale {s:g}", perturb_poses(true, s, 0, 0, 0)))
    return out


def outline_renderer(name: str) -> Renderer:
    """The renderer whose pixels keep their visible point's colour (seed ids): the surfel renderer
    without blending, any other back end as it is."""
    if name == "surfel":
        return SurfelRenderer(config=SurfelConfig(depth_tolerance=0.0))
    return get_renderer(name)


def outline_errors(
    panicle: Panicle, cloud: FusedCloud, poses: np.ndarray, every: int, renderer: str, tol_m: float = 5e-4
) -> dict[str, float]:
    """Shares of the photos' seed pixels that leave-one-view-out renders draw as a nearer / farther seed.

    Every ``every``-th camera is rendered (``renderer``, the cloud coloured by seed id, each point's
    viewpoint its frame's camera); ``tol_m`` (metres) is how far in front of or behind the photo's
    depth another seed must be drawn to count.
    """
    ids = cloud.instance.astype(np.int64)
    code = np.stack([ids & 255, (ids >> 8) & 255, (ids >> 16) & 255], axis=1).astype(np.uint8)
    prepared = prepare_cloud(cloud.points, code, cloud.frame, poses[:, :3, 3][cloud.frame])
    r = outline_renderer(renderer)
    K, w, h = panicle.calib.K_left, int(panicle.calib.width), int(panicle.calib.height)
    nearer = behind = total = 0
    for i in range(0, len(poses), every):
        fid = panicle.frame_ids[i]
        mask, gt = panicle.load_mask(fid), panicle.load_gt_depth(fid)
        im = r.render(prepared, None, K, poses[i], w, h, exclude_label=i)
        rid = (
            im.rgb[..., 0].astype(np.int64)
            | (im.rgb[..., 1].astype(np.int64) << 8)
            | (im.rgb[..., 2].astype(np.int64) << 16)
        )
        other = (mask > 0) & (im.depth > 0) & (rid > 0) & (rid != mask)
        nearer += int((other & (im.depth < gt - tol_m)).sum())
        behind += int((other & (im.depth > gt + tol_m)).sum())
        total += int((mask > 0).sum())
    return {"nearer_seed": nearer / max(total, 1), "seed_behind": behind / max(total, 1)}


def lighting(dataset: Path) -> str:
    """The lighting a synthetic dataset was made with (``synth.json``), ``?`` where it has none."""
    synth_json = dataset / "synth.json"
    if not synth_json.is_file():
        return "?"
    return json.loads(synth_json.read_text())["config"].get("lighting", "flash")


def best_poses(rows: list[dict]) -> dict[str, dict]:
    """Per score: which poses scored best, its value, the true poses' value (row 0), whether they are
    best, and ``margin``: by how much (relative to the truth's value) the best poses beat the truth
    (0 when the truth is best)."""
    best = {}
    for k in SCORES:
        vals = np.array([r[k] for r in rows])
        i = int(np.argmin(vals) if LOWER_IS_BETTER[k] else np.argmax(vals))
        gain = (vals[0] - vals[i]) if LOWER_IS_BETTER[k] else (vals[i] - vals[0])
        best[k] = {
            "poses": rows[i]["poses"],
            "value": float(vals[i]),
            "true": float(vals[0]),
            "true_is_best": i == 0,
            "margin": float(gain / abs(vals[0])) if vals[0] != 0 else float("inf") * (gain > 0),
        }
    return best


def measure(dataset: Path, pid: str, renderers: list[str], every: int = 4) -> list[dict]:
    """Scores and outline errors of one panicle's GT-depth cloud under each :func:`perturbations` pose
    set, one result per renderer (the cloud is fused once per pose set and scored by each)."""
    p = load_panicle(dataset / pid, require_right=False)
    frames = gt_frame_clouds(p)
    true = p.load_gt_poses()
    rows: dict[str, list[dict]] = {name: [] for name in renderers}
    for label, poses in perturbations(true):
        cloud = fuse(frames, poses)
        err = pose_errors(poses, true)["trans_mm_median"] if label != "true poses" else 0.0
        for name in renderers:
            t0 = time.perf_counter()
            config = ScoreConfig(leave_one_view_out=True, renderer=name)
            s = score_cloud(p, cloud.points, cloud.colors, cloud.frame, poses, config)
            seconds = time.perf_counter() - t0
            rows[name].append(
                {
                    "poses": label,
                    "trans_mm_median": err,
                    "points": len(cloud.points),
                    **{k: getattr(s, k) for k in SCORES},
                    **outline_errors(p, cloud, poses, every, name),
                    "score_seconds": seconds,
                }
            )
        log.info("%s %s %s done", dataset.name, pid, label)
    return [
        {
            "dataset": str(dataset),
            "panicle": pid,
            "lighting": lighting(dataset),
            "renderer": name,
            "rows": rows[name],
            "best": best_poses(rows[name]),
        }
        for name in renderers
    ]


def print_result(r: dict) -> None:
    """The table of one panicle and renderer, and each score's best poses."""
    print(f"\n{r['dataset']} {r['panicle']} (lighting: {r['lighting']}, renderer: {r['renderer']})")
    print(
        f"{'poses':>20s} {'pose err mm':>11s} {'points':>8s} "
        + " ".join(f"{k:>15s}" for k in SCORES)
        + f" {'nearer_seed':>11s} {'seed_behind':>11s}"
    )
    for row in r["rows"]:
        print(
            f"{row['poses']:>20s} {row['trans_mm_median']:11.3f} {row['points']:8d} "
            + " ".join(f"{row[k]:15.4f}" for k in SCORES)
            + f" {row['nearer_seed']:11.4f} {row['seed_behind']:11.4f}"
        )
    for k, b in r["best"].items():
        print(
            f"  {k}: best at {b['poses']} ({b['value']:.4f}; true poses {b['true']:.4f}; "
            f"beats the truth by {100 * b['margin']:.1f} %)"
        )


def main(argv: list[str] | None = None) -> int:
    """Measure each dataset's panicles; prints the tables and writes ``--out`` (exit 2 without GT depth)."""
    ap = argparse.ArgumentParser(prog=f"python -m {__spec__.name}", description=__doc__.split("\n\n")[0])
    ap.add_argument("datasets", nargs="+", type=Path, metavar="DATASET")
    ap.add_argument("--panicles", default="p000", help="comma-separated panicle ids (default p000)")
    ap.add_argument(
        "--renderers", default="splat,surfel", help="comma-separated renderers (default splat,surfel)"
    )
    ap.add_argument(
        "--every",
        type=int,
        default=4,
        metavar="K",
        help="outline statistics from every K-th camera (default 4)",
    )
    ap.add_argument("--out", type=Path, default=RESULTS / "metric_bias.json")
    args = ap.parse_args(argv)
    renderers = [n for n in args.renderers.split(",") if n]
    unknown = [n for n in renderers if n not in RENDERERS]
    if unknown:
        print(f"unknown renderer {unknown[0]!r}; valid names: {', '.join(RENDERERS)}", file=sys.stderr)
        return 2
    pids = [q for q in args.panicles.split(",") if q]
    for ds in args.datasets:
        for pid in pids:
            if not (ds / pid / "gt" / "depth").is_dir():
                print(f"{ds / pid}: no gt/depth (a synthetic panicle is needed)", file=sys.stderr)
                return 2
    results = []
    t0 = time.perf_counter()
    for ds in args.datasets:
        for pid in pids:
            for r in measure(ds, pid, renderers, args.every):
                results.append(r)
                print_result(r)
    write_json(
        args.out,
        {
            "panicles": pids,
            "renderers": renderers,
            "shifts_mm": SHIFTS_MM,
            "rolls_deg": ROLLS_DEG,
            "noise_scales": NOISE_SCALES,
            "seconds": time.perf_counter() - t0,
            "results": results,
        },
    )
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
