"""``panicle sweep``: every patch comparison of the paper's metric selection against injected pose noise."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from bench.cli.common import EXIT_OK
from bench.cli.noise import scales
from bench.cli.options import pipeline_base, score_config, select_panicles
from bench.experiments.sweep import sweep_run
from reconstruct.check import InputError


def smooths(text: str) -> list[float]:
    """The ``--smooths`` list: comma-separated sigmas >= 0, pixels."""
    try:
        vals = [float(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise InputError(f"--smooths must be comma-separated numbers; got {text!r}") from None
    if not vals or any(not (math.isfinite(v) and 0 <= v <= 50) for v in vals):
        raise InputError(f"--smooths must be numbers in [0, 50] (pixels); got {text!r}")
    return vals


def run(args: argparse.Namespace) -> int:
    """Perturb, re-fuse, render once and compare in every way; writes ``RUN/sweep.csv`` and its summary."""
    sweep_scales, sigmas = scales(args.scales), smooths(args.smooths)
    base = pipeline_base(args)
    _, ids = select_panicles(Path(args.dataset), args.panicle)
    table, summary = sweep_run(
        Path(args.dataset),
        Path(args.out),
        ids,
        sweep_scales,
        args.trials,
        args.seed,
        base,
        score_config(args),
        sigmas,
        jobs=args.jobs,
        scheduler=args.scheduler,
    )
    print(f"wrote {table} and {summary}")
    no_gt = [pid for pid in ids if not (Path(args.dataset) / pid / "gt" / "poses_true.json").is_file()]
    if no_gt:
        print(
            f"note: {len(no_gt)} of {len(ids)} panicles have no ground truth (gt/poses_true.json): their "
            "true-error columns (trans_mm_median, rot_deg_median, spearman_error) are absent; the noise "
            "response is measured all the same",
            file=sys.stderr,
        )
    return EXIT_OK
