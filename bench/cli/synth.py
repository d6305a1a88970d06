"""``panicle synth``: write a synthetic dataset with full ground truth."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from bench import synthetic as synth
from bench.cli.common import EXIT_OK
from bench.cli.progress import progress
from reconstruct.check import InputError


def run(args: argparse.Namespace) -> int:
    """Synthesise ``args.tier`` into ``args.out`` (resuming a partly written folder)."""
    config = synth.make_config(args.tier, args.panicles, seed=args.seed, lighting=args.lighting)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    t0 = time.perf_counter()
    rows = synth.synth_dataset(out, config, progress_factory=lambda n: progress(n, f"synth {args.tier}"))
    dt = time.perf_counter() - t0
    n_seeds = sum(int(r["gt_seed_count"]) for r in rows)
    print(f"wrote {len(rows)} panicles ({n_seeds} seeds) to {out} in {dt:.1f} s")
    return EXIT_OK
