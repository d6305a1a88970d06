"""The ``panicle`` command line: one argparse sub-parser per command, and the module that runs each.

The parser only describes the command line; it imports none of the commands' modules, so that
``panicle --help`` and a usage error answer without loading the pipeline.
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path
from typing import NoReturn

COMMANDS = {
    "synth": "bench.cli.synth",
    "reconstruct": "bench.cli.reconstruct",
    "count": "bench.cli.count",
    "score": "bench.cli.score",
    "noise": "bench.cli.noise",
    "sweep": "bench.cli.sweep",
    "ablate": "bench.cli.ablate",
    "validate": "bench.cli.validate",
    "report": "bench.cli.report",
    "check": "bench.cli.check",
    "compare": "bench.cli.compare",
    "import": "bench.cli.import_data",
    "train-segmenter": "bench.cli.train_segmenter",
    "demo": "bench.cli.demo",
}
"""Command name -> the module whose ``run(args) -> int`` carries it out (imported by name when it runs).
:func:`build_parser` adds the sub-parsers in this order (a test keeps the two in step)."""

DEFAULT_BASELINE = Path(__file__).resolve().parents[1] / "baselines" / "tiny.json"
"""``panicle check``'s baseline: the tiny tier's, shipped with the package."""


class Parser(argparse.ArgumentParser):
    """An argparse parser whose usage errors are one line on stderr (exit 2), like every other
    refusal of the command; ``--help`` still prints the usage."""

    def error(self, message: str) -> NoReturn:
        """Print ``PROG: error: MESSAGE (see PROG --help)`` and exit 2."""
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def number(kind: type, low: float | None = None, high: float | None = None, *, above: bool = False):
    """An argparse ``type`` that reads an int or a finite float in ``[low, high]`` (``(low, high]`` with
    ``above``), so that ``--smooth nan``, ``--jobs 0`` or ``--k -3`` are refused before anything runs."""

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected {'an integer' if kind is int else 'a number'}, got {text!r}"
            ) from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
        if low is not None and (value < low or (above and value == low)):
            raise argparse.ArgumentTypeError(f"must be {'>' if above else '>='} {low:g}, got {text}")
        if high is not None and value > high:
            raise argparse.ArgumentTypeError(f"must be <= {high:g}, got {text}")
        return value

    return parse


SEED = number(int, 0, 2**32 - 1)
"""A random seed (numpy's range)."""
COUNT = number(int, 1)
"""A count of at least one (panicles, trials, jobs, patches)."""


def build_parser() -> argparse.ArgumentParser:
    """The ``panicle`` parser; ``args.command`` names the command (a key of :data:`COMMANDS`)."""
    p = Parser(
        prog="panicle",
        description="Reconstruct sorghum panicles in 3D, count their seeds, and score reconstructions "
        "without ground truth.",
    )
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for add in (
        add_synth,
        add_reconstruct,
        add_count,
        add_score,
        add_noise,
        add_sweep,
        add_ablate,
        add_validate,
        add_report,
        add_check,
        add_compare,
        add_import,
        add_train_segmenter,
        add_demo,
    ):
        add(sub)
    return p


def add_synth(sub) -> None:
    """Add ``panicle synth`` to ``sub`` (the parent parser's sub-parsers)."""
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
        "--panicles", type=COUNT, default=None, metavar="N", help="number of panicles (default: the tier's)"
    )
    s.add_argument("--seed", type=SEED, default=0, metavar="S", help="master random seed (default 0)")
    s.add_argument(
        "--lighting",
        choices=("flash", "ambient"),
        default="flash",
        help="flash: a point light on the rig, shading moves with the camera (default, as the paper's "
        "flash stereo camera); ambient: uniform light, every view sees a surface point alike",
    )


def add_reconstruct(sub) -> None:
    """Add ``panicle reconstruct`` to ``sub`` (the parent parser's sub-parsers)."""
    r = sub.add_parser(
        "reconstruct",
        help="stereo -> registration -> fused cloud -> seed count, per variant",
        description="Reconstruct panicles of a dataset into RUN/<panicle>/<variant>/ "
        "(resumes finished units).",
    )
    add_dataset_args(r)
    r.add_argument(
        "--variant",
        action="append",
        metavar="NAME",
        help="ours, no-shift, no-final-opt, full-cloud-icp, arm-kinematics "
        "(repeatable or comma-separated; default ours)",
    )
    r.add_argument(
        "--disparity-dir",
        metavar="DIR",
        help="precomputed disparities <DIR>/<frame_id>.npy|.pfm instead of SGBM",
    )
    r.add_argument(
        "--depth-dir",
        metavar="DIR",
        help="per-frame depth maps <DIR>/<frame_id>.npy (metres, left camera) instead of stereo",
    )
    r.add_argument(
        "--set",
        action="append",
        metavar="FIELD=VALUE",
        help="override a pipeline config field (repeatable), e.g. monocular.neighbours=3 or "
        "fuse.voxel_m=0.0005",
    )
    r.add_argument("--no-score", action="store_true", help="skip the ground-truth-free score")
    add_score_args(r)
    add_parallel_args(r)


def add_count(sub) -> None:
    """Add ``panicle count`` to ``sub`` (the parent parser's sub-parsers)."""
    c = sub.add_parser(
        "count",
        help="re-count the seeds of every reconstruction in a run",
        description="Count seeds (DBSCAN + 3D Gaussian density + Algorithm 1) from each "
        "RUN/<panicle>/<variant>/seeds.csv.",
    )
    c.add_argument("run", metavar="RUN")


def add_score(sub) -> None:
    """Add ``panicle score`` to ``sub`` (the parent parser's sub-parsers)."""
    sc = sub.add_parser(
        "score",
        help="score a point cloud against its photos, without ground truth",
        description="Render the cloud into every camera and compare seed patches with the photos "
        "(ab-MSE, ab-SSIM).",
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
    add_score_args(sc)


def add_noise(sub) -> None:
    """Add ``panicle noise`` to ``sub`` (the parent parser's sub-parsers)."""
    n = sub.add_parser(
        "noise",
        help="metric response to injected pose noise",
        description="Perturb every camera pose, re-fuse, re-render and score, per panicle x scale x trial.",
    )
    add_dataset_args(n)
    n.add_argument(
        "--scales", default="0,1,2,4,8,16", help="noise scales (x 0.4 mm, x 0.0005 rad); default 0,1,2,4,8,16"
    )
    n.add_argument(
        "--trials",
        type=COUNT,
        default=3,
        metavar="T",
        help="trials per scale (default 3: with 1, a trial's noise draw and seed sample move the per-panicle "
        "means enough to cost validate's noise correlations a few hundredths)",
    )
    n.add_argument("--seed", type=SEED, default=0, metavar="S", help="noise seed (default 0)")
    add_score_args(n)
    add_parallel_args(n)


def add_sweep(sub) -> None:
    """Add ``panicle sweep`` to ``sub`` (the parent parser's sub-parsers)."""
    w = sub.add_parser(
        "sweep",
        help="the paper's metric selection: every patch comparison against injected pose noise",
        description="As panicle noise, but each seed's photo and render patches are compared in every "
        "combination of colour (rgb, grey) x normalisation (minmax, none) x representation (intensity, "
        "gradient, Laplacian) x comparison (MSE, SSIM), plus PSNR, plain and leave-one-view-out, for "
        "each --smooths sigma; rendered once. Writes RUN/sweep.csv and RUN/sweep_summary.csv.",
    )
    add_dataset_args(w)
    w.add_argument("--scales", default="0,1,2,4,8", help="noise scales (default 0,1,2,4,8)")
    w.add_argument("--trials", type=COUNT, default=3, metavar="T", help="trials per scale (default 3)")
    w.add_argument("--seed", type=SEED, default=0, metavar="S", help="noise seed (default 0)")
    w.add_argument(
        "--smooths",
        default="0,1,2",
        metavar="PX,...",
        help="pre-smoothing sigmas of the gradient and Laplacian, pixels (default 0,1,2: a factor of "
        "the sweep)",
    )
    add_score_args(w)
    add_parallel_args(w)


def add_ablate(sub) -> None:
    """Add ``panicle ablate`` to ``sub`` (the parent parser's sub-parsers)."""
    a = sub.add_parser(
        "ablate",
        help="the paper's ablation: five pipeline variants, scored",
        description="Run the variants on every panicle; write ablation.csv and ablation_summary.csv "
        "(mean, 95 % CI).",
    )
    add_dataset_args(a)
    a.add_argument("--variants", metavar="NAME,...", help="default: all five")
    add_score_args(a)
    add_parallel_args(a)


def add_validate(sub) -> None:
    """Add ``panicle validate`` to ``sub`` (the parent parser's sub-parsers)."""
    v = sub.add_parser(
        "validate",
        help="how far to trust the metric: Spearman vs true error (synthetic data)",
        description="Rank correlation between each metric and the true pose error / Chamfer distance, "
        "from noise.csv and ablation.csv.",
    )
    v.add_argument("run", metavar="RUN")


def add_report(sub) -> None:
    """Add ``panicle report`` to ``sub`` (the parent parser's sub-parsers)."""
    rp = sub.add_parser(
        "report",
        help="HTML report of a run: ablation, noise response, count fits, 2D vs 3D",
        description="Read a run folder (never recomputing it) and write DIR/index.html with PNG/SVG "
        "figures and CSV tables.",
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


def add_check(sub) -> None:
    """Add ``panicle check`` to ``sub`` (the parent parser's sub-parsers)."""
    k = sub.add_parser(
        "check",
        help="CI regression gate: fail when reconstructions got worse than a baseline",
        description="Run the pipeline on a fixed seeded synthetic tier and compare every tracked figure "
        "with the baseline; exit 1 with a table of what got worse.",
    )
    k.add_argument("--baseline", default=str(DEFAULT_BASELINE), metavar="FILE")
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
        "--panicles", type=COUNT, default=None, metavar="N", help="with --update: panicles of the tier"
    )
    k.add_argument(
        "--data-seed", type=SEED, default=0, metavar="S", help="with --update: synthetic data seed"
    )
    k.add_argument(
        "--variants",
        metavar="NAME,...",
        help="variants to gate (default: the baseline's; with --update: ours)",
    )
    k.add_argument(
        "--run-seeds",
        type=COUNT,
        default=5,
        metavar="N",
        help="with --update: run seeds measured for the spread (default 5)",
    )
    k.add_argument(
        "--run-seed", type=SEED, default=0, metavar="S", help="this run's sampler seed (default 0)"
    )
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
        type=number(float, 0, 1000),
        default=0.0,
        metavar="SCALE",
        help="degrade refined poses by the noise model (gate self-test)",
    )


def add_compare(sub) -> None:
    """Add ``panicle compare`` to ``sub`` (the parent parser's sub-parsers)."""
    c = sub.add_parser(
        "compare",
        help="paired per-seed test: is the candidate run worse than the baseline run?",
        description="Match the sampled seeds of BASE_RUN/<panicle>/<variant>/score_seeds.csv and the "
        "candidate's, and test per score whether the candidate is worse (one-sided Wilcoxon signed-rank, "
        "bootstrap interval of the mean difference); exit 1 when a gated score is worse at --alpha by "
        "more than --margin.",
    )
    c.add_argument("base", metavar="BASE_RUN", help="the baseline run folder")
    c.add_argument("candidate", metavar="CANDIDATE_RUN", help="the candidate run folder (same dataset)")
    c.add_argument(
        "--alpha",
        type=number(float, 0, 1, above=True),
        default=0.01,
        help="significance level (default 0.01)",
    )
    c.add_argument(
        "--margin",
        action="append",
        default=[],
        metavar="[SCORE=]FRACTION",
        help="smallest relative worsening of the mean that fails: FRACTION for every score, or "
        "SCORE=FRACTION for one (repeatable; default 0.03, lovo_ssim 0.12)",
    )
    c.add_argument(
        "--pooled-only",
        action="store_true",
        help="fail on the pooled comparison only (each panicle is still reported)",
    )
    c.add_argument(
        "--scores",
        default="lovo_mse,lovo_ssim",
        help="per-seed scores that can fail the comparison (default lovo_mse,lovo_ssim)",
    )
    c.add_argument(
        "--base-variant", metavar="NAME", help="compare this variant of each panicle (default: every variant)"
    )
    c.add_argument(
        "--candidate-variant",
        metavar="NAME",
        help="... with this variant of the candidate run (e.g. two variants of one ablation run)",
    )
    c.add_argument("--seed", type=SEED, default=0, help="bootstrap seed")
    c.add_argument("--json", metavar="FILE", help="write the results as JSON")
    c.add_argument("--junit", metavar="FILE", help="write a JUnit XML report of the gated scores")


def add_import(sub) -> None:
    """Add ``panicle import`` to ``sub`` (the parent parser's sub-parsers)."""
    im = sub.add_parser(
        "import",
        help="bring your own capture: COLMAP poses + images, COCO seed masks",
        description="Write dataset format v1 from a COLMAP sparse model (import colmap), then add a "
        "segmenter's COCO instance masks to it (import coco). See docs/bring-your-own-data.md.",
    )
    im_sub = im.add_subparsers(dest="source", metavar="FORMAT")
    im_sub.required = True
    add_import_colmap(im_sub)
    add_import_coco(im_sub)


def add_import_colmap(im_sub) -> None:
    """Add ``panicle import colmap`` to ``im_sub`` (the parent parser's sub-parsers)."""
    ic = im_sub.add_parser(
        "colmap",
        help="a COLMAP sparse model (.bin or .txt) + its images -> DATASET/ID",
        description="Poses (camera-to-world), calib.json and left/<id>.png from a COLMAP model (read with "
        "pycolmap); a distorted camera (SIMPLE_RADIAL, RADIAL, OPENCV, FULL_OPENCV) is undistorted to a "
        "pinhole one with OpenCV. Frame ids are the image names' stems.",
    )
    ic.add_argument(
        "model",
        metavar="MODEL_DIR",
        help="folder with cameras, images and points3D (.bin or .txt; rigs and frames of COLMAP >= 3.12 too)",
    )
    ic.add_argument(
        "images", metavar="IMAGES_DIR", help="the images the model was made from (COLMAP's --image_path)"
    )
    ic.add_argument(
        "--out", required=True, metavar="DATASET/ID", help="panicle folder to create (must not exist)"
    )
    ic.add_argument(
        "--scale",
        type=number(float, 0, above=True),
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
    ic.add_argument(
        "--masks",
        metavar="DIR",
        help="object masks (nonzero = object) named <stem>.png, NAME.png or NAME; undistorted like the "
        "images into object/<id>.png",
    )
    ic.add_argument(
        "--points",
        action="store_true",
        help="also write the model's 3D points with their tracks (the frames that saw each) as "
        "DATASET/ID/colmap_points.ply, a cloud panicle score can score with leave-one-view-out",
    )
    ic.add_argument(
        "--field-of-view",
        choices=("full", "crop"),
        default="full",
        help="for a distorted camera: keep every photo pixel (full, default; black borders) or only "
        "pixels with photo content (crop)",
    )


def add_import_coco(im_sub) -> None:
    """Add ``panicle import coco`` to ``im_sub`` (the parent parser's sub-parsers)."""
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
    io_.add_argument(
        "--boxes-as-ellipses",
        action="store_true",
        help="import an annotation with a bbox but an empty or missing segmentation (box-only exports) "
        "as the ellipse inscribed in its box: the pixels whose centres lie inside it (default: refuse "
        "such annotations)",
    )


def add_train_segmenter(sub) -> None:
    """Add ``panicle train-segmenter`` to ``sub`` (the parent parser's sub-parsers)."""
    t = sub.add_parser(
        "train-segmenter",
        help="train the learned seed segmenter on synthetic frames and their masks",
        description="Train the learned seed segmenter (reconstruct.segment.learned) on every frame with "
        "a masks/ file of the datasets (panicle synth, flash and ambient light), with augmented crops. "
        "Writes MODEL and MODEL.json; MODEL.ckpt holds a checkpoint meanwhile, and a run started again "
        "with the same settings and data continues from it.",
    )
    t.add_argument("datasets", nargs="+", metavar="DATASET", help="dataset folders with masks/")
    t.add_argument("--out", required=True, metavar="MODEL", help="weights file to write (e.g. seednet.pt)")
    t.add_argument("--steps", type=COUNT, default=None, metavar="N", help="optimiser steps (default 3000)")
    t.add_argument("--batch", type=COUNT, default=None, metavar="N", help="crops per step (default 12)")
    t.add_argument("--crop", type=COUNT, default=None, metavar="PX", help="crop side, pixels (default 96)")
    t.add_argument("--width", type=COUNT, default=None, metavar="C", help="network width (default 8)")
    t.add_argument("--seed", type=SEED, default=None, metavar="S", help="seed (default 0)")
    t.add_argument("--threads", type=COUNT, default=None, metavar="N", help="torch threads (default 2)")
    t.add_argument(
        "--frame-every", type=COUNT, default=None, metavar="N", help="every n-th frame (default 1)"
    )


def add_demo(sub) -> None:
    """Add ``panicle demo`` to ``sub`` (the parent parser's sub-parsers)."""
    d = sub.add_parser(
        "demo",
        help="the whole suite on built-in synthetic data, ending in an HTML report",
        description="synth -> reconstruct all variants -> count -> score -> noise sweep -> validate "
        "-> report.",
    )
    d.add_argument(
        "--out", default="demo-out", metavar="DIR", help="output folder (default demo-out; resumes)"
    )
    d.add_argument("--tier", choices=("tiny", "small"), default="tiny")
    d.add_argument("--seed", type=SEED, default=0, metavar="S")
    d.add_argument(
        "--jobs",
        type=COUNT,
        default=min(2, os.cpu_count() or 1),
        metavar="N",
        help="worker processes (default 2)",
    )


def add_dataset_args(p: argparse.ArgumentParser) -> None:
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
    p.add_argument(
        "--segmenter",
        choices=("classical", "learned"),
        default="classical",
        help="the built-in segmenter (with --own-segmentation, or where a dataset has no masks/): "
        "classical (default) or learned (the shipped network)",
    )
    p.add_argument(
        "--segmenter-model", metavar="FILE", help="weights of the learned segmenter (default: shipped)"
    )


def add_score_args(p: argparse.ArgumentParser) -> None:
    """The ``scoring`` options (renderer, sampler, patches per image, point size, LOVO, smoothing, seed)."""
    g = p.add_argument_group("scoring")
    g.add_argument(
        "--renderer",
        choices=("splat", "surfel", "osmesa", "numpy"),
        default="splat",
        help="renderer for the score (default splat; surfel: oriented discs decided at pixel centres)",
    )
    g.add_argument(
        "--sampler",
        choices=("seeds", "features"),
        default="seeds",
        help="where the patches are centred: seeds of the masks/ seed masks (default; the paper's sampler), "
        "or features: strong, well-spread texture corners (Shi-Tomasi), for captures without seed masks; "
        "both stay on the object where the panicle has object/ masks",
    )
    g.add_argument(
        "--k",
        type=COUNT,
        default=10,
        metavar="K",
        help="patches (seeds or features) sampled per image (default 10)",
    )
    g.add_argument(
        "--patch-radius",
        type=number(float, 0, 1000, above=True),
        default=None,
        metavar="PX",
        help="circle radius of every feature patch, pixels (--sampler features only; default 10)",
    )
    g.add_argument(
        "--min-distance",
        type=number(float, 0, 10000),
        default=None,
        metavar="PX",
        help="smallest distance between two feature centres of an image, pixels "
        "(--sampler features only; default 20)",
    )
    g.add_argument(
        "--point-size",
        type=number(int, 1, 64),
        default=1,
        metavar="PX",
        help="rendered point size in pixels (default 1)",
    )
    g.add_argument(
        "--no-lovo",
        action="store_true",
        help="skip the leave-one-view-out score (camera i rendered without frame i's points; "
        "needs a per-point frame id)",
    )
    g.add_argument(
        "--smooth",
        type=number(float, 0, 50),
        default=1.0,
        metavar="PX",
        help="Gaussian smoothing of both patches before gradient/Laplacian, pixels "
        "(default 1; 0 = the paper's plain operators)",
    )
    g.add_argument(
        "--score-seed", type=SEED, default=0, metavar="S", help="seed of the patch sampler's draw (default 0)"
    )


def add_parallel_args(p: argparse.ArgumentParser) -> None:
    """``--jobs`` and ``--scheduler``: where the units of reconstruct, noise and ablate run."""
    g = p.add_argument_group("parallel")
    g.add_argument("--jobs", type=COUNT, default=1, metavar="N", help="local worker processes (default 1)")
    g.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run units on a Dask cluster (dask.distributed scheduler address)",
    )
