"""``panicle demo``: the whole suite on built-in synthetic data, ending in an HTML report."""

from __future__ import annotations

import argparse
from pathlib import Path

from bench.cli import main
from bench.cli.common import EXIT_OK


def steps(args: argparse.Namespace) -> list[list[str]]:
    """The ``panicle`` command lines the demo runs, in order, writing into ``--out``."""
    out = Path(args.out)
    data, run_dir, report = out / "data", out / "run", out / "report"
    jobs = ["--jobs", str(args.jobs)]
    return [
        ["synth", str(data), "--tier", args.tier, "--seed", str(args.seed)],
        ["ablate", str(data), "--out", str(run_dir), *jobs],
        ["noise", str(data), "--out", str(run_dir), "--scales", "0,2,8,16", "--trials", "1", *jobs],
        [
            "sweep",
            str(data),
            "--out",
            str(run_dir),
            "--scales",
            "0,2,8",
            "--trials",
            "2",
            "--smooths",
            "1",
            *jobs,
        ],
        ["validate", str(run_dir)],
        ["report", str(run_dir), "--out", str(report)],
    ]


def run(args: argparse.Namespace) -> int:
    """Synthesise a tier, reconstruct all variants, count, score, a short noise sweep and metric sweep,
    validation, report."""
    for step in steps(args):
        print(f"== panicle {' '.join(step)}", flush=True)
        code = main(step)
        if code != EXIT_OK:
            return code
    print(f"demo finished: open {Path(args.out) / 'report' / 'index.html'}")
    return EXIT_OK
