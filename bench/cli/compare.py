"""``panicle compare BASE_RUN CANDIDATE_RUN``: is the candidate reconstruction worse, seed by seed?"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace
from pathlib import Path

from bench.cli.common import EXIT_CHECK_FAILED, EXIT_OK
from bench.experiments.paired import (
    PAIRED_SCORES,
    PairedConfig,
    compare_seeds,
    failed,
    read_seed_rows,
    run_units,
)
from bench.gate.check import write_junit
from reconstruct.check import InputError
from reconstruct.io import write_json


def run(args: argparse.Namespace) -> int:
    """Compare every panicle x variant scored in both runs; exit 1 when a gated score is worse."""
    t0 = time.perf_counter()
    gated = tuple(s.strip() for s in args.scores.split(",") if s.strip())
    unknown = [s for s in gated if s not in PAIRED_SCORES]
    if unknown:
        raise InputError(
            f"--scores: unknown per-seed score {unknown[0]!r}; choose from {', '.join(PAIRED_SCORES)}"
        )
    if not 0 < args.alpha < 1:
        raise InputError(f"--alpha must lie in (0, 1); got {args.alpha}")
    cfg = PairedConfig(alpha=args.alpha, gated=gated, seed=args.seed, per_unit=not args.pooled_only)
    cfg = with_margins(cfg, args.margin)
    variants = None
    if args.base_variant or args.candidate_variant:
        variants = (args.base_variant or "ours", args.candidate_variant or "ours")
    found = run_units(Path(args.base), Path(args.candidate), variants)
    units = [(name, read_seed_rows(b), read_seed_rows(c)) for name, b, c in found]
    results = compare_seeds(units, cfg)
    print(table(results))
    bad = failed(results)
    if args.json:
        write_json(
            Path(args.json),
            {"config": cfg.__dict__, "results": [r.to_json() for r in results], "failed": len(bad)},
        )
    if args.junit:
        rows = [
            {
                "figure": r.name,
                "metric": r.score,
                "baseline": r.base_mean,
                "value": r.cand_mean,
                "tolerance": cfg.margin_of(r.score),
                "worse": r.failed,
                "note": f"{r.score} worse by {100 * r.relative:+.1f}% (p = {r.p_value:.2g}, {r.n} seeds)"
                if r.failed
                else "",
            }
            for r in results
            if r.gated
        ]
        write_junit(Path(args.junit), rows, time.perf_counter() - t0)
    if bad:
        print(
            f"WORSE: {len(bad)} of {sum(r.gated for r in results)} gated comparisons "
            f"(p < {args.alpha}, beyond "
            + ", ".join(f"{s} {100 * cfg.margin_of(s):.1f}%" for s in cfg.gated)
            + ")"
        )
        return EXIT_CHECK_FAILED
    print("no gated score is worse")
    return EXIT_OK


def with_margins(cfg: PairedConfig, options: list[str]) -> PairedConfig:
    """``cfg`` with the ``--margin`` options applied in order: ``FRACTION`` sets every score's margin
    (dropping earlier per-score ones), ``SCORE=FRACTION`` one score's."""
    margin, margins = cfg.margin, dict(cfg.margins)
    for text in options:
        score, _, value = text.rpartition("=")
        try:
            m = float(value)
        except ValueError:
            m = math.nan
        if not (math.isfinite(m) and m >= 0):
            raise InputError(f"--margin {text}: expected FRACTION or SCORE=FRACTION with a fraction >= 0")
        if not score:
            margin, margins = m, {}
        elif score not in PAIRED_SCORES:
            known = ", ".join(PAIRED_SCORES)
            raise InputError(f"--margin {text}: unknown score {score!r}; choose from {known}")
        else:
            margins[score] = m
    return replace(cfg, margin=margin, margins=tuple(sorted(margins.items())))


def table(results) -> str:
    """One line per unit x score: seeds, means, mean difference and its 95 % interval, share worse, p."""
    head = (
        f"{'unit':28s} {'score':13s} {'seeds':>6s} {'base':>9s} {'cand':>9s} {'diff (+ worse)':>14s} "
        f"{'95% CI':>21s} {'worse':>6s} {'p':>9s}"
    )
    lines = [head]
    for r in results:
        if r.n == 0:
            lines.append(f"{r.name:28s} {r.score:13s} {0:6d}  (no seed with a value on both sides)")
            continue
        flag = "  FAIL" if r.failed else ("" if r.gated else "  (not gated)")
        lines.append(
            f"{r.name:28s} {r.score:13s} {r.n:6d} {r.base_mean:9.4g} {r.cand_mean:9.4g} {r.mean_diff:+14.3g} "
            f"[{r.ci_low:+9.3g}, {r.ci_high:+9.3g}] {100 * r.worse_share:5.1f}% {r.p_value:9.2g}{flag}"
        )
    return "\n".join(lines)
