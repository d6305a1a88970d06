"""Gate a user's own reconstruction on its ``panicle score`` output.

    python -m bench.gate.score_gate NEW_SCORE.json BASELINE_SCORE.json [--tolerance 0.05] [--update]

Compares αβ-MSE, its leave-one-view-out and relative versions (lower is
better) and αβ-SSIM (higher is better) of a fresh ``score.json`` with a stored one; a
figure is worse when it moved the wrong way by more than ``tolerance`` times
its baseline value. Measure your own run-to-run spread (``panicle score
--score-seed S`` for a few S) and set the tolerance above it. Exit 0 when
nothing got worse, 1 otherwise (with the figures), 2 on bad input.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from bench.gate.comparison import Comparison, compare_figures
from metrics.score_fields import LOWER_IS_BETTER

FIGURES = ("ab_mse", "lovo_ab_mse", "ab_ssim", "lovo_ab_ssim", "rel_ab_mse", "lovo_rel_ab_mse")
"""The scores gated, in the order they are printed (their direction from
:data:`metrics.score_fields.LOWER_IS_BETTER`).  A figure missing from either file, as in scores made
before it existed, is skipped."""


def compare(new: dict, base: dict, tolerance: float) -> list[Comparison]:
    """The :data:`FIGURES` that both score.json contents have, each with ``tolerance * |baseline|``.

    A figure is worse only when it moved the wrong way by more than its tolerance: a NaN or infinite
    value is compared like any other (``nonfinite_is_worse=False``), as this gate always did.
    """
    shared = [k for k in FIGURES if base.get(k) is not None and new.get(k) is not None]
    b = {k: float(base[k]) for k in shared}
    v = {k: float(new[k]) for k in shared}
    tolerances = {k: tolerance * abs(b[k]) for k in shared}
    return compare_figures(v, b, LOWER_IS_BETTER, tolerances, nonfinite_is_worse=False)


def main(argv: list[str] | None = None) -> int:
    """Run the gate; returns the exit code (0 nothing worse, 1 a figure worse, 2 bad input)."""
    ap = argparse.ArgumentParser(prog="python -m bench.gate.score_gate", description=__doc__.splitlines()[0])
    ap.add_argument("new")
    ap.add_argument("baseline")
    ap.add_argument("--tolerance", type=float, default=0.05, help="relative tolerance (default 0.05)")
    ap.add_argument("--update", action="store_true", help="copy NEW over BASELINE and exit 0")
    args = ap.parse_args(argv)
    try:
        new = json.loads(Path(args.new).read_text())
        if args.update:
            Path(args.baseline).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(args.new, args.baseline)
            print(f"baseline {args.baseline} updated")
            return 0
        base = json.loads(Path(args.baseline).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        print(f"score_gate: error: {exc}", file=sys.stderr)
        return 2
    rows = compare(new, base, args.tolerance)
    if not rows:
        print(f"score_gate: error: {args.new} and {args.baseline} share no score figure", file=sys.stderr)
        return 2
    for r in rows:
        print(f"{r.name:14s} baseline {r.baseline:.5g}  now {r.value:.5g}  {'WORSE' if r.worse else 'ok'}")
    return 1 if any(r.worse for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
