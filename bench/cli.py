"""The ``panicle`` command.

Exit codes: 0 success, 1 a failed check, 2 bad input (one line naming the
file and the problem on stderr, nothing written).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

log = logging.getLogger("panicle")

EXIT_OK, EXIT_CHECK_FAILED, EXIT_BAD_INPUT = 0, 1, 2


class BadInput(Exception):
    """Raised by a sub-command for input problems: one line, exit code 2."""


def _progress(total: int, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="view", file=sys.stderr, disable=None, dynamic_ncols=True)


# ------------------------------------------------------------------ synth


def cmd_synth(args: argparse.Namespace) -> int:
    from bench import synthetic as synth

    try:
        config = synth.make_config(args.tier, args.panicles, seed=args.seed, lighting=args.lighting)
    except ValueError as exc:
        raise BadInput(str(exc)) from None
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise BadInput(f"{out}: exists and is not a folder")
    t0 = time.perf_counter()
    rows = synth.synth_dataset(out, config, progress_factory=lambda n: _progress(n, f"synth {args.tier}"))
    dt = time.perf_counter() - t0
    n_seeds = sum(int(r["gt_seed_count"]) for r in rows)
    print(f"wrote {len(rows)} panicles ({n_seeds} seeds) to {out} in {dt:.1f} s")
    return EXIT_OK


# ------------------------------------------------------------------ reconstruct


def _variants(names: list[str] | None) -> list[str]:
    from reconstruct.pipeline import VARIANT_NAMES

    names = names or ["ours"]
    flat = [n for item in names for n in item.split(",") if n]
    bad = [n for n in flat if n not in VARIANT_NAMES]
    if bad:
        raise BadInput(f"unknown variant {bad[0]!r}; choose from {', '.join(VARIANT_NAMES)}")
    return flat


def _pipeline_base(args: argparse.Namespace):
    from dataclasses import replace

    from reconstruct.pipeline import PipelineConfig
    from reconstruct.segment import SegmentConfig
    from reconstruct.stereo import StereoConfig

    base = PipelineConfig()
    if getattr(args, "own_segmentation", False):
        base = replace(base, segment=SegmentConfig(use_dataset_masks=False))
    if getattr(args, "depth_dir", None):
        d = Path(args.depth_dir)
        if not d.is_dir():
            raise BadInput(f"{d}: --depth-dir is not a folder")
        base = replace(base, depth_dir=d, fit_depth_range=False)
    if getattr(args, "disparity_dir", None):
        d = Path(args.disparity_dir)
        if not d.is_dir():
            raise BadInput(f"{d}: --disparity-dir is not a folder")
        base = replace(
            base, stereo=StereoConfig(backend="precomputed", disparity_dir=d), fit_depth_range=False
        )
    return base


def _select_panicles(dataset: Path, wanted: list[str] | None):
    from reconstruct.io import load_dataset

    ds = load_dataset(dataset)
    ids = list(ds.panicle_ids)
    if wanted:
        missing = [p for p in wanted if p not in ids]
        if missing:
            raise BadInput(f"{dataset}: no panicle {missing[0]!r} (have {', '.join(ids)})")
        ids = [p for p in ids if p in wanted]
    return ds, ids


def _score_config(args: argparse.Namespace):
    from dataclasses import replace

    from metrics.panicle_score import ScoreConfig
    from metrics.sampler import SamplerConfig

    try:
        return ScoreConfig(
            sampler=replace(SamplerConfig(), k=args.k, seed=args.score_seed),
            renderer=args.renderer,
            point_size=args.point_size,
            leave_one_view_out=not args.no_lovo,
            smooth_sigma_px=args.smooth,
        )
    except ValueError as exc:
        raise BadInput(str(exc)) from None


def cmd_reconstruct(args: argparse.Namespace) -> int:
    from bench.experiments import reconstruct_run

    variants = _variants(args.variant)
    base = _pipeline_base(args)
    run = Path(args.out)
    _, ids = _select_panicles(Path(args.dataset), args.panicle)
    score = None if args.no_score else _score_config(args)
    rows = reconstruct_run(
        Path(args.dataset), run, ids, variants, base, score=score, jobs=args.jobs, scheduler=args.scheduler
    )
    for r in rows:
        err = (
            f"  median pose error {r['trans_mm_median']:.2f} mm"
            if r.get("trans_mm_median") is not None
            else ""
        )
        sc = f"  ab-MSE {r['ab_mse']:.4g}  ab-SSIM {r['ab_ssim']:.4f}" if r.get("ab_mse") is not None else ""
        print(f"{r['panicle']} {r['variant']:15s} count {r['count']}{sc}{err}")
    print(f"results in {run}")
    return EXIT_OK


def cmd_count(args: argparse.Namespace) -> int:
    """Re-count every panicle x variant of a run from its seeds.csv and seed_cloud.ply."""
    from reconstruct.pipeline import recount_folder

    run = Path(args.run)
    folders = sorted(p.parent for p in run.glob("*/*/seeds.csv"))
    if not folders:
        raise BadInput(f"{run}: no <panicle>/<variant>/seeds.csv (run `panicle reconstruct` first)")
    for f in folders:
        res, total = recount_folder(f)
        print(
            f"{f.parent.name} {f.name}: {res.count} seeds in {res.n_clusters} clusters"
            + (f", {total.total:.0f} with the hidden ones" if total is not None else "")
        )
    return EXIT_OK


def cmd_score(args: argparse.Namespace) -> int:
    from reconstruct.io import load_panicle

    cfg = _score_config(args)
    if args.dataset:
        run = Path(args.dataset)
        clouds = sorted(run.glob("*/*/cloud.ply"))
        if not clouds:
            raise BadInput(f"{run}: no <panicle>/<variant>/cloud.ply to score")
        for c in clouds:
            meta = json.loads((c.parent / "run.json").read_text())
            p = load_panicle(Path(meta["dataset"]) / meta["panicle"], require_right=False)
            _score_one(p, c, c.parent / "poses.json", c.parent / "score.json", cfg)
        return EXIT_OK
    if not args.cloud or not args.panicle:
        raise BadInput("give --cloud FILE --panicle DATASET/ID (or --dataset RUN)")
    p = load_panicle(Path(args.panicle), require_right=False)
    out = Path(args.out) if args.out else Path(args.cloud).with_name("score.json")
    _score_one(p, Path(args.cloud), Path(args.poses) if args.poses else None, out, cfg)
    return EXIT_OK


def _score_one(panicle, cloud_path: Path, poses_path: Path | None, out: Path, cfg) -> None:
    import numpy as np

    from bench.experiments import score_cloud, score_json, seed_rows_csv
    from reconstruct.check import DatasetError
    from reconstruct.io import read_cloud, read_poses, write_json, write_text

    cloud = read_cloud(cloud_path)
    poses = None
    if poses_path is not None:
        frames = read_poses(poses_path)
        by_id = {f.id: f.T_world_cam for f in frames}
        missing = [fid for fid in panicle.frame_ids if fid not in by_id]
        extra = [f.id for f in frames if f.id not in set(panicle.frame_ids)]
        if missing or extra:
            raise DatasetError(
                f"{poses_path}: frame ids do not match {panicle.root / 'poses.json'} "
                f"({'missing ' + missing[0] if missing else 'unknown ' + extra[0]})"
            )
        poses = np.stack([by_id[fid] for fid in panicle.frame_ids])
    if cloud.frame is None and cfg.leave_one_view_out:
        from dataclasses import replace

        log.warning("%s has no per-point frame ids: leave-one-view-out score skipped", cloud_path)
        cfg = replace(cfg, leave_one_view_out=False)
    s = score_cloud(panicle, cloud.points, cloud.colors, cloud.frame, poses, cfg)
    write_text(out.with_name(out.stem + "_seeds.csv"), seed_rows_csv(s))
    write_json(out, score_json(s, {"cloud": str(cloud_path)}))
    lovo = (
        f"  (leave-one-view-out: ab-MSE {s.lovo_ab_mse:.4g}, ab-SSIM {s.lovo_ab_ssim:.4f}, relative ab-MSE "
        f"{s.lovo_rel_ab_mse:.4f})"
        if s.lovo_ab_mse is not None
        else ""
    )
    print(
        f"{panicle.id}: ab-MSE {s.ab_mse:.4g}  ab-SSIM {s.ab_ssim:.4f}  PSNR {s.psnr:.2f} dB  relative ab-MSE {s.rel_ab_mse:.4f}  "
        f"({s.n_seeds} seeds in {s.n_images} images){lovo} -> {out}"
    )


def _gt_counts(ds) -> dict[str, int]:
    out = {}
    for pid, row in ds.table.items():
        if row.get("gt_seed_count") not in (None, ""):
            out[pid] = int(row["gt_seed_count"])
    return out


def cmd_ablate(args: argparse.Namespace) -> int:
    from bench.experiments import ablation_tables, reconstruct_run
    from reconstruct.io import write_text
    from reconstruct.pipeline import VARIANT_NAMES

    variants = _variants(args.variants.split(",") if args.variants else list(VARIANT_NAMES))
    base = _pipeline_base(args)
    run = Path(args.out)
    ds, ids = _select_panicles(Path(args.dataset), args.panicle)
    rows = reconstruct_run(
        Path(args.dataset),
        run,
        ids,
        variants,
        base,
        score=_score_config(args),
        jobs=args.jobs,
        scheduler=args.scheduler,
    )
    table, summary = ablation_tables(rows, variants, _gt_counts(ds))
    write_text(run / "ablation.csv", table)
    write_text(run / "ablation_summary.csv", summary)
    print(summary, end="")
    print(f"wrote {run / 'ablation.csv'} and {run / 'ablation_summary.csv'}")
    return EXIT_OK


def _scales(text: str) -> list[float]:
    try:
        vals = [float(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise BadInput(f"--scales must be comma-separated numbers; got {text!r}") from None
    if not vals or any(v < 0 or v != v for v in vals):
        raise BadInput(f"--scales must be non-negative numbers; got {text!r}")
    return vals


def cmd_noise(args: argparse.Namespace) -> int:
    from bench.experiments import noise_run

    scales = _scales(args.scales)
    if args.trials < 1:
        raise BadInput(f"--trials must be >= 1; got {args.trials}")
    base = _pipeline_base(args)
    run = Path(args.out)
    _, ids = _select_panicles(Path(args.dataset), args.panicle)
    path = noise_run(
        Path(args.dataset),
        run,
        ids,
        scales,
        args.trials,
        args.seed,
        base,
        _score_config(args),
        jobs=args.jobs,
        scheduler=args.scheduler,
    )
    print(f"wrote {path}")
    return EXIT_OK


def cmd_validate(args: argparse.Namespace) -> int:
    from bench.experiments import read_csv_rows, table_csv, validation
    from reconstruct.io import write_text

    run = Path(args.run)
    noise = read_csv_rows(run / "noise.csv") if (run / "noise.csv").is_file() else None
    abl = read_csv_rows(run / "ablation.csv") if (run / "ablation.csv").is_file() else None
    if noise is None and abl is None:
        raise BadInput(f"{run}: no noise.csv or ablation.csv (run `panicle noise` or `panicle ablate` first)")
    rows = validation(noise, abl)
    write_text(run / "validation.csv", table_csv(rows, ("source", "metric", "against", "n", "spearman")))
    for r in rows:
        print(
            f"{r['source']:9s} {r['metric']:13s} vs {r['against']:16s} n={r['n']:3d}  Spearman {r['spearman']:+.3f}"
        )
    print(f"wrote {run / 'validation.csv'}")
    return EXIT_OK


def cmd_demo(args: argparse.Namespace) -> int:
    """Synthesise a tier, reconstruct all variants, count, score, a short noise sweep, validation and the report."""
    out = Path(args.out)
    data, run, report = out / "data", out / "run", out / "report"
    jobs = ["--jobs", str(args.jobs)]
    steps = [
        ["synth", str(data), "--tier", args.tier, "--seed", str(args.seed)],
        ["ablate", str(data), "--out", str(run), *jobs],
        ["noise", str(data), "--out", str(run), "--scales", "0,2,8,16", "--trials", "1", *jobs],
        ["validate", str(run)],
        ["report", str(run), "--out", str(report)],
    ]
    for step in steps:
        print(f"== panicle {' '.join(step)}", flush=True)
        code = main(step)
        if code != EXIT_OK:
            return code
    print(f"demo finished: open {report / 'index.html'}")
    return EXIT_OK


def cmd_report(args: argparse.Namespace) -> int:
    """The HTML report of a run folder: figures (PNG + SVG), CSV tables and index.html in --out."""
    from reports.report import build_report
    from reports.run import ReportError

    try:
        page = build_report(
            Path(args.run), Path(args.out), dataset=Path(args.dataset) if args.dataset else None
        )
    except ReportError as exc:
        raise BadInput(str(exc)) from None
    print(f"wrote {page}")
    return EXIT_OK


def cmd_check(args: argparse.Namespace) -> int:
    import tempfile

    from bench import gate

    baseline_path = Path(args.baseline)
    overrides = []
    for item in args.set or []:
        if "=" not in item:
            raise BadInput(f"--set takes FIELD=VALUE (e.g. register.enabled=false); got {item!r}")
        overrides.append(tuple(item.split("=", 1)))
    with tempfile.TemporaryDirectory(prefix="panicle-check-") as tmp:
        work = Path(args.work) if args.work else Path(tmp)
        if args.update:
            variants = tuple(_variants(args.variants.split(","))) if args.variants else ("ours",)
            cfg = gate.CheckConfig(
                tier=args.tier,
                data_seed=args.data_seed,
                n_panicles=args.panicles,
                variants=variants,
                overrides=tuple(overrides),
                pose_noise_scale=args.pose_noise,
            )
            samples, secs = gate.measure(work, cfg, run_seeds=range(args.run_seeds))
            baseline = gate.build_baseline(samples, cfg, secs)
            gate.write_baseline(baseline_path, baseline)
            print(
                f"wrote baseline {baseline_path} ({len(baseline['figures'])} figure groups, {args.run_seeds} run seeds, {secs:.0f} s)"
            )
            return EXIT_OK
        baseline = gate.load_baseline(baseline_path)
        chk = baseline["check"]
        variants = tuple(_variants(args.variants.split(","))) if args.variants else tuple(chk["variants"])
        cfg = gate.CheckConfig(
            tier=chk["tier"],
            data_seed=chk["data_seed"],
            n_panicles=chk["n_panicles"],
            variants=variants,
            run_seed=args.run_seed,
            overrides=tuple(overrides),
            pose_noise_scale=args.pose_noise,
        )
        try:
            (figs,), secs = gate.measure(work, cfg, run_seeds=[args.run_seed])
        except ValueError as exc:
            raise BadInput(str(exc)) from None
        rows = gate.compare(figs, baseline)
        if args.junit:
            gate.write_junit(Path(args.junit), rows, secs)
    worse = [r for r in rows if r["worse"]]
    if worse:
        print(f"panicle check: {len(worse)} of {len(rows)} figures got worse than {baseline_path}:")
        print(gate.table(rows, only_worse=True))
        return EXIT_CHECK_FAILED
    print(f"panicle check: all {len(rows)} figures within tolerance of {baseline_path} ({secs:.0f} s)")
    if args.verbose:
        print(gate.table(rows, only_worse=False))
    return EXIT_OK


def cmd_import(args: argparse.Namespace) -> int:
    """Bring your own capture: a COLMAP sparse model -> a panicle folder; COCO instance masks -> its masks/ + scores/."""
    from reconstruct.io import import_coco, import_colmap

    if args.source == "colmap":
        res = import_colmap(
            args.model,
            args.images,
            args.out,
            scale=args.scale,
            rig=args.rig,
            right_dir=args.right_images,
            progress_factory=lambda n: _progress(n, "import colmap"),
        )
        kind = "monocular" if res.calib.monocular else f"stereo, baseline {res.calib.baseline * 1000:.1f} mm"
        skipped = (
            f"; {res.skipped_images} unregistered images in {args.images} skipped"
            if res.skipped_images
            else ""
        )
        table = f"; added to {Path(args.out).parent / 'panicles.csv'}" if res.added_to_table else ""
        print(
            f"wrote {res.folder}: {len(res.frame_ids)} frames ({kind}, {res.calib.width}x{res.calib.height}){skipped}{table}"
        )
        if res.calib.monocular:
            print(
                f"next: panicle import coco ANNOTATIONS.json --dataset {res.folder}, then "
                f"panicle score --cloud CLOUD.ply --panicle {res.folder}"
            )
        return EXIT_OK
    res = import_coco(
        args.annotations,
        args.dataset,
        category=args.category,
        replace=args.replace,
        progress_factory=lambda n: _progress(n, "import coco"),
    )
    empty = (
        f", {len(res.frames_without_annotations)} frames without any (all-zero masks)"
        if res.frames_without_annotations
        else ""
    )
    crowd = f", {res.skipped_crowd} iscrowd annotations skipped" if res.skipped_crowd else ""
    print(
        f"wrote {Path(args.dataset) / 'masks'} and {Path(args.dataset) / 'scores'}: {res.n_instances} "
        f"'{res.category}' instances{empty}{crowd}"
    )
    return EXIT_OK


# ------------------------------------------------------------------ parser


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="panicle",
        description="Reconstruct sorghum panicles in 3D, count their seeds, and score reconstructions without ground truth.",
    )
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    s = sub.add_parser(
        "synth",
        help="generate a synthetic dataset with full ground truth",
        description="Write a synthetic dataset (format v1 plus gt/) of procedurally grown panicles.",
    )
    s.add_argument("out", metavar="OUT", help="dataset folder to write (resumes when partly written)")
    s.add_argument(
        "--tier", choices=("tiny", "small", "paper"), default="tiny", help="benchmark tier (default tiny)"
    )
    s.add_argument(
        "--panicles", type=int, default=None, metavar="N", help="number of panicles (default: the tier's)"
    )
    s.add_argument("--seed", type=int, default=0, metavar="S", help="master random seed (default 0)")
    s.add_argument(
        "--lighting",
        choices=("flash", "ambient"),
        default="flash",
        help="flash: a point light on the rig, shading moves with the camera (default, as the paper's "
        "flash stereo camera); ambient: uniform light, every view sees a surface point alike",
    )
    s.set_defaults(func=cmd_synth)

    r = sub.add_parser(
        "reconstruct",
        help="stereo -> registration -> fused cloud -> seed count, per variant",
        description="Reconstruct panicles of a dataset into RUN/<panicle>/<variant>/ (resumes finished units).",
    )
    _dataset_args(r)
    r.add_argument(
        "--variant",
        action="append",
        metavar="NAME",
        help="ours, no-shift, no-final-opt, full-cloud-icp, arm-kinematics (repeatable or comma-separated; default ours)",
    )
    r.add_argument(
        "--disparity-dir",
        metavar="DIR",
        help="precomputed disparities <DIR>/<frame_id>.npy|.pfm instead of SGBM",
    )
    r.add_argument(
        "--depth-dir",
        metavar="DIR",
        help="per-frame depth maps <DIR>/<frame_id>.npy (metres, left camera) instead of stereo; works for monocular captures",
    )
    r.add_argument("--no-score", action="store_true", help="skip the ground-truth-free score")
    _score_args(r)
    _parallel_args(r)
    r.set_defaults(func=cmd_reconstruct)

    c = sub.add_parser(
        "count",
        help="re-count the seeds of every reconstruction in a run",
        description="Count seeds (DBSCAN + 3D Gaussian density + Algorithm 1) from each RUN/<panicle>/<variant>/seeds.csv.",
    )
    c.add_argument("run", metavar="RUN")
    c.set_defaults(func=cmd_count)

    sc = sub.add_parser(
        "score",
        help="score a point cloud against its photos, without ground truth",
        description="Render the cloud into every camera and compare seed patches with the photos (ab-MSE, ab-SSIM).",
    )
    sc.add_argument(
        "--cloud",
        metavar="FILE",
        help="cloud to score: PLY (x, y, z, red, green, blue, optional int frame), PCD or NPZ",
    )
    sc.add_argument(
        "--panicle", metavar="DATASET/ID", help="the panicle folder with the photos, poses, masks"
    )
    sc.add_argument(
        "--poses", metavar="FILE", help="poses to render with (default: the panicle's poses.json)"
    )
    sc.add_argument("--out", metavar="FILE", help="score.json to write (default: beside the cloud)")
    sc.add_argument(
        "--dataset", metavar="RUN", help="score every <panicle>/<variant>/cloud.ply of a run folder"
    )
    _score_args(sc)
    sc.set_defaults(func=cmd_score)

    n = sub.add_parser(
        "noise",
        help="metric response to injected pose noise",
        description="Perturb every camera pose, re-fuse, re-render and score, per panicle x scale x trial.",
    )
    _dataset_args(n)
    n.add_argument(
        "--scales", default="0,1,2,4,8,16", help="noise scales (x 0.4 mm, x 0.0005 rad); default 0,1,2,4,8,16"
    )
    n.add_argument(
        "--trials",
        type=int,
        default=3,
        metavar="T",
        help="trials per scale (default 3: with 1, a trial's noise draw and seed sample move the per-panicle "
        "means enough to cost validate's noise correlations a few hundredths)",
    )
    n.add_argument("--seed", type=int, default=0, metavar="S", help="noise seed (default 0)")
    _score_args(n)
    _parallel_args(n)
    n.set_defaults(func=cmd_noise)

    a = sub.add_parser(
        "ablate",
        help="the paper's ablation: five pipeline variants, scored",
        description="Run the variants on every panicle; write ablation.csv and ablation_summary.csv (mean, 95 % CI).",
    )
    _dataset_args(a)
    a.add_argument("--variants", metavar="NAME,...", help="default: all five")
    _score_args(a)
    _parallel_args(a)
    a.set_defaults(func=cmd_ablate)

    v = sub.add_parser(
        "validate",
        help="how far to trust the metric: Spearman vs true error (synthetic data)",
        description="Rank correlation between each metric and the true pose error / Chamfer distance, from noise.csv and ablation.csv.",
    )
    v.add_argument("run", metavar="RUN")
    v.set_defaults(func=cmd_validate)

    rp = sub.add_parser(
        "report",
        help="HTML report of a run: ablation, noise response, count fits, 2D vs 3D",
        description="Read a run folder (never recomputing it) and write DIR/index.html with PNG/SVG figures and CSV tables.",
    )
    rp.add_argument(
        "run", metavar="RUN", help="run folder written by reconstruct / noise / ablate / validate"
    )
    rp.add_argument("--out", required=True, metavar="DIR", help="folder for index.html, figures and tables")
    rp.add_argument(
        "--dataset",
        metavar="DATASET",
        help="dataset folder (default: the one recorded in the run's run.json)",
    )
    rp.set_defaults(func=cmd_report)

    k = sub.add_parser(
        "check",
        help="CI regression gate: fail when reconstructions got worse than a baseline",
        description="Run the pipeline on a fixed seeded synthetic tier and compare every tracked figure with the baseline; "
        "exit 1 with a table of what got worse.",
    )
    k.add_argument(
        "--baseline", default=str(Path(__file__).resolve().parent / "baselines" / "tiny.json"), metavar="FILE"
    )
    k.add_argument(
        "--update",
        action="store_true",
        help="measure and rewrite the baseline (tolerances from run-seed spread)",
    )
    k.add_argument("--junit", metavar="FILE", help="write a JUnit XML report")
    k.add_argument(
        "--tier",
        choices=("tiny", "small"),
        default="tiny",
        help="with --update: tier to gate on (default tiny)",
    )
    k.add_argument(
        "--panicles", type=int, default=None, metavar="N", help="with --update: panicles of the tier"
    )
    k.add_argument("--data-seed", type=int, default=0, metavar="S", help="with --update: synthetic data seed")
    k.add_argument(
        "--variants",
        metavar="NAME,...",
        help="variants to gate (default: the baseline's; with --update: ours)",
    )
    k.add_argument(
        "--run-seeds",
        type=int,
        default=5,
        metavar="N",
        help="with --update: run seeds measured for the spread (default 5)",
    )
    k.add_argument("--run-seed", type=int, default=0, metavar="S", help="this run's sampler seed (default 0)")
    k.add_argument(
        "--work", metavar="DIR", help="keep the synthetic data and runs here (default: a temporary folder)"
    )
    k.add_argument(
        "--set",
        action="append",
        metavar="FIELD=VALUE",
        help="override a pipeline config field, e.g. register.enabled=false",
    )
    k.add_argument(
        "--pose-noise",
        type=float,
        default=0.0,
        metavar="SCALE",
        help="degrade refined poses by the noise model (gate self-test)",
    )
    k.set_defaults(func=cmd_check)

    im = sub.add_parser(
        "import",
        help="bring your own capture: COLMAP poses + images, COCO seed masks",
        description="Write dataset format v1 from a COLMAP sparse model (import colmap), then add a segmenter's "
        "COCO instance masks to it (import coco). See docs/bring-your-own-data.md.",
    )
    im_sub = im.add_subparsers(dest="source", metavar="FORMAT")
    im_sub.required = True
    ic = im_sub.add_parser(
        "colmap",
        help="a COLMAP sparse model (.bin or .txt) + its images -> DATASET/ID",
        description="Poses (camera-to-world), calib.json and left/<id>.png from an undistorted "
        "(PINHOLE / SIMPLE_PINHOLE) COLMAP model; frame ids are the image names' stems.",
    )
    ic.add_argument(
        "model",
        metavar="MODEL_DIR",
        help="folder with cameras.bin + images.bin (or cameras.txt + images.txt)",
    )
    ic.add_argument(
        "images", metavar="IMAGES_DIR", help="the images the model was made from (COLMAP's --image_path)"
    )
    ic.add_argument(
        "--out", required=True, metavar="DATASET/ID", help="panicle folder to create (must not exist)"
    )
    ic.add_argument(
        "--scale",
        type=float,
        default=1.0,
        metavar="M",
        help="metres per model unit (default 1: the model is metric)",
    )
    ic.add_argument(
        "--rig",
        metavar="CALIB.json",
        help="stereo rig calib.json (metres); with --right-images (default: monocular)",
    )
    ic.add_argument(
        "--right-images", metavar="DIR", help="right images, named like the left ones (with --rig)"
    )
    io_ = im_sub.add_parser(
        "coco",
        help="COCO instance annotations -> masks/ + scores/ of DATASET/ID",
        description="Polygons and RLE (compressed or not) of one category -> uint16 instance masks "
        "(1..n per image) and confidences (the 'score' field, 1.0 when absent); images "
        "are matched to frames by file-name stem.",
    )
    io_.add_argument(
        "annotations",
        metavar="ANNOTATIONS.json",
        help="COCO instances file (images, annotations, categories)",
    )
    io_.add_argument(
        "--dataset", required=True, metavar="DATASET/ID", help="the panicle folder to add masks to"
    )
    io_.add_argument(
        "--category", metavar="NAME_OR_ID", help="the seed category (needed when the file has several)"
    )
    io_.add_argument(
        "--replace", action="store_true", help="replace the panicle's existing masks/ and scores/"
    )
    im.set_defaults(func=cmd_import)

    d = sub.add_parser(
        "demo",
        help="the whole suite on built-in synthetic data, ending in an HTML report",
        description="synth -> reconstruct all variants -> count -> score -> noise sweep -> validate -> report.",
    )
    d.add_argument(
        "--out", default="demo-out", metavar="DIR", help="output folder (default demo-out; resumes)"
    )
    d.add_argument("--tier", choices=("tiny", "small"), default="tiny")
    d.add_argument("--seed", type=int, default=0, metavar="S")
    d.add_argument(
        "--jobs",
        type=int,
        default=min(2, os.cpu_count() or 1),
        metavar="N",
        help="worker processes (default 2)",
    )
    d.set_defaults(func=cmd_demo)
    return p


def _dataset_args(p: argparse.ArgumentParser) -> None:
    """DATASET, --out, --panicle and --own-segmentation: the same for reconstruct, noise and ablate."""
    p.add_argument("dataset", metavar="DATASET", help="dataset folder (format v1)")
    p.add_argument(
        "--out",
        required=True,
        metavar="RUN",
        help="run folder to write (finished units are kept and skipped)",
    )
    p.add_argument("--panicle", action="append", metavar="ID", help="only this panicle (repeatable)")
    p.add_argument(
        "--own-segmentation",
        action="store_true",
        help="ignore the dataset's masks/ and use the built-in segmenter",
    )


def _score_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("scoring")
    g.add_argument(
        "--renderer",
        choices=("splat", "osmesa", "numpy"),
        default="splat",
        help="renderer for the score (default splat)",
    )
    g.add_argument("--k", type=int, default=10, metavar="K", help="seeds sampled per image (default 10)")
    g.add_argument(
        "--point-size", type=int, default=1, metavar="PX", help="rendered point size in pixels (default 1)"
    )
    g.add_argument(
        "--no-lovo",
        action="store_true",
        help="skip the leave-one-view-out score (camera i rendered without frame i's points; needs a per-point frame id)",
    )
    g.add_argument(
        "--smooth",
        type=float,
        default=1.0,
        metavar="PX",
        help="Gaussian smoothing of both patches before gradient/Laplacian, pixels (default 1; 0 = the paper's plain operators)",
    )
    g.add_argument(
        "--score-seed", type=int, default=0, metavar="S", help="seed of the seed sampler (default 0)"
    )


def _parallel_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("parallel")
    g.add_argument("--jobs", type=int, default=1, metavar="N", help="local worker processes (default 1)")
    g.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run units on a Dask cluster (dask.distributed scheduler address)",
    )


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s"
    )
    from reconstruct.check import DatasetError

    try:
        return int(args.func(args) or 0)
    except (BadInput, DatasetError, ValueError) as exc:
        print(f"panicle {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
