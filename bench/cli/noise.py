"""``panicle noise``: the metric's response to pose noise injected into every camera."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from bench.cli.common import EXIT_OK
from bench.cli.options import pipeline_base, score_config, select_panicles
from bench.experiments import noise_run
from reconstruct.check import InputError


def scales(text: str) -> list[float]:
    """The ``--scales`` list: comma-separated non-negative numbers."""
    try:
        vals = [float(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise InputError(f"--scales must be comma-separated numbers; got {text!r}") from None
    if not vals or any(not (math.isfinite(v) and v >= 0) for v in vals):
        raise InputError(f"--scales must be non-negative numbers; got {text!r}")
    return vals


def run(args: argparse.Namespace) -> int:
    """Perturb, re-fuse and score every panicle x scale x trial; writes ``RUN/noise.csv``."""
    noise_scales = scales(args.scales)
    if args.trials < 1:
        raise InputError(f"--trials must be >= 1; got {args.trials}")
    base = pipeline_base(args)
    _, ids = select_panicles(Path(args.dataset), args.panicle)
    path = noise_run(
        Path(args.dataset),
        Path(args.out),
        ids,
        noise_scales,
        args.trials,
        args.seed,
        base,
        score_config(args),
        jobs=args.jobs,
        scheduler=args.scheduler,
    )
    print(f"wrote {path}")
    return EXIT_OK
