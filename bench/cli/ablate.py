"""``panicle ablate``: the paper's ablation, every pipeline variant on every panicle, scored."""

from __future__ import annotations

import argparse
from pathlib import Path

from bench.cli.common import EXIT_OK
from bench.cli.options import pipeline_base, score_config, select_panicles, variants
from bench.experiments import ablation_tables, reconstruct_run
from reconstruct.config import VARIANT_NAMES
from reconstruct.io import Dataset, write_text


def gt_counts(ds: Dataset) -> dict[str, int]:
    """``panicles.csv``'s ground-truth seed count per panicle, where the table has one."""
    out = {}
    for pid, row in ds.table.items():
        if row.get("gt_seed_count") not in (None, ""):
            out[pid] = int(row["gt_seed_count"])
    return out


def run(args: argparse.Namespace) -> int:
    """Reconstruct and score the variants; writes ``ablation.csv`` and ``ablation_summary.csv``."""
    names = variants(args.variants.split(",") if args.variants else list(VARIANT_NAMES))
    base = pipeline_base(args)
    run_dir = Path(args.out)
    ds, ids = select_panicles(Path(args.dataset), args.panicle)
    rows = reconstruct_run(
        Path(args.dataset),
        run_dir,
        ids,
        names,
        base,
        score=score_config(args),
        jobs=args.jobs,
        scheduler=args.scheduler,
    )
    table, summary = ablation_tables(rows, names, gt_counts(ds))
    write_text(run_dir / "ablation.csv", table)
    write_text(run_dir / "ablation_summary.csv", summary)
    print(summary, end="")
    print(f"wrote {run_dir / 'ablation.csv'} and {run_dir / 'ablation_summary.csv'}")
    return EXIT_OK
