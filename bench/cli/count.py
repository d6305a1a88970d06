"""``panicle count``: count the seeds of every reconstruction of a run again."""

from __future__ import annotations

import argparse
from pathlib import Path

from bench.cli.common import EXIT_OK
from reconstruct.check import InputError
from reconstruct.pipeline import recount_folder


def run(args: argparse.Namespace) -> int:
    """Re-count every panicle x variant of a run from its seeds.csv and seed_cloud.ply."""
    run_dir = Path(args.run)
    folders = sorted(p.parent for p in run_dir.glob("*/*/seeds.csv"))
    if not folders:
        raise InputError(f"{run_dir}: no <panicle>/<variant>/seeds.csv (run `panicle reconstruct` first)")
    for f in folders:
        res, total = recount_folder(f)
        print(
            f"{f.parent.name} {f.name}: {res.count} seeds in {res.n_clusters} clusters"
            + (f", {total.total:.0f} with the hidden ones" if total is not None else "")
        )
    return EXIT_OK
