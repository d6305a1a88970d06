"""Gate a user's own reconstruction on its ``panicle score`` output.

    python -m bench.score_gate NEW_SCORE.json BASELINE_SCORE.json [--tolerance 0.05] [--update]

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

FIGURES = {
    "ab_mse": True,
    "lovo_ab_mse": True,
    "ab_ssim": False,
    "lovo_ab_ssim": False,
    "rel_ab_mse": True,
    "lovo_rel_ab_mse": True,
}
"""figure -> lower is better (a figure missing from either file, as in scores made before it existed, is skipped)."""


def compare(new: dict, base: dict, tolerance: float) -> list[tuple[str, float, float, bool]]:
    out = []
    for key, lower in FIGURES.items():
        if base.get(key) is None or new.get(key) is None:
            continue
        b, v = float(base[key]), float(new[key])
        bad = (v - b) if lower else (b - v)
        out.append((key, b, v, bad > tolerance * abs(b)))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.score_gate", description=__doc__.splitlines()[0])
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
    for key, b, v, worse in rows:
        print(f"{key:14s} baseline {b:.5g}  now {v:.5g}  {'WORSE' if worse else 'ok'}")
    return 1 if any(w for *_, w in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
