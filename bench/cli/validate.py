"""``panicle validate``: how far to trust the metric, its rank correlation with the true error."""

from __future__ import annotations

import argparse
from pathlib import Path

from bench.cli.common import EXIT_OK
from bench.experiments import VALIDATION_COLUMNS, read_csv_rows, table_csv, validation
from reconstruct.check import InputError
from reconstruct.io import write_text


def run(args: argparse.Namespace) -> int:
    """Spearman correlations from a run's ``noise.csv`` and/or ``ablation.csv``; writes ``validation.csv``."""
    run_dir = Path(args.run)
    noise = read_csv_rows(run_dir / "noise.csv") if (run_dir / "noise.csv").is_file() else None
    abl = read_csv_rows(run_dir / "ablation.csv") if (run_dir / "ablation.csv").is_file() else None
    if noise is None and abl is None:
        raise InputError(
            f"{run_dir}: no noise.csv or ablation.csv (run `panicle noise` or `panicle ablate` first)"
        )
    rows = validation(noise, abl)
    write_text(run_dir / "validation.csv", table_csv(rows, VALIDATION_COLUMNS))
    for r in rows:
        print(
            f"{r['source']:9s} {r['metric']:13s} vs {r['against']:16s} n={r['n']:3d}  "
            f"Spearman {r['spearman']:+.3f}"
        )
    print(f"wrote {run_dir / 'validation.csv'}")
    return EXIT_OK
