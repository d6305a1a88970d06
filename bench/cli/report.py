"""``panicle report``: the HTML report of a run folder."""

from __future__ import annotations

import argparse
from pathlib import Path

from bench.cli.common import EXIT_OK
from reports.report import build_report


def run(args: argparse.Namespace) -> int:
    """The HTML report of a run folder: figures (PNG + SVG), CSV tables and index.html in --out."""
    page = build_report(Path(args.run), Path(args.out), dataset=Path(args.dataset) if args.dataset else None)
    print(f"wrote {page}")
    return EXIT_OK
