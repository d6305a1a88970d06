"""``panicle reconstruct``: stereo, registration, fusion and seed count of each panicle x variant."""

from __future__ import annotations

import argparse
from pathlib import Path

from bench.cli.check import overrides
from bench.cli.common import EXIT_OK
from bench.cli.options import pipeline_base, score_config, select_panicles, variants
from bench.experiments import reconstruct_run
from bench.gate.check import apply_overrides


def run(args: argparse.Namespace) -> int:
    """Reconstruct (and score, unless ``--no-score``) into ``RUN/<panicle>/<variant>/``; one line per unit."""
    names = variants(args.variant)
    base = apply_overrides(pipeline_base(args), overrides(args.set))
    run_dir = Path(args.out)
    _, ids = select_panicles(Path(args.dataset), args.panicle)
    score = None if args.no_score else score_config(args)
    rows = reconstruct_run(
        Path(args.dataset), run_dir, ids, names, base, score=score, jobs=args.jobs, scheduler=args.scheduler
    )
    for r in rows:
        err = (
            f"  median pose error {r['trans_mm_median']:.2f} mm"
            if r.get("trans_mm_median") is not None
            else ""
        )
        sc = f"  ab-MSE {r['ab_mse']:.4g}  ab-SSIM {r['ab_ssim']:.4f}" if r.get("ab_mse") is not None else ""
        print(f"{r['panicle']} {r['variant']:15s} count {r['count']}{sc}{err}")
    print(f"results in {run_dir}")
    return EXIT_OK
