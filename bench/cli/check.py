"""``panicle check``: the CI regression gate against a baseline file (or ``--update`` to measure one)."""

from __future__ import annotations

import argparse
import tempfile
from collections.abc import Sequence
from pathlib import Path

from bench import gate
from bench.cli.common import EXIT_CHECK_FAILED, EXIT_OK
from bench.cli.options import variants
from reconstruct.check import InputError
from reconstruct.config import PipelineConfig


def overrides(items: list[str] | None) -> tuple[tuple[str, str], ...]:
    """``--set FIELD=VALUE`` options as ``(field, value)`` pairs."""
    out = []
    for item in items or []:
        if "=" not in item:
            raise InputError(f"--set takes FIELD=VALUE (e.g. register.enabled=false); got {item!r}")
        out.append(tuple(item.split("=", 1)))
    return tuple(out)


def gated_variants(args: argparse.Namespace, default: Sequence[str]) -> tuple[str, ...]:
    """The variants ``--variants`` names (each checked), or ``default`` without the option."""
    return tuple(variants(args.variants.split(","))) if args.variants else tuple(default)


def update(args: argparse.Namespace, work: Path, baseline_path: Path, sets: tuple) -> int:
    """``--update``: measure the figures with ``--run-seeds`` sampler seeds and write the baseline."""
    cfg = gate.CheckConfig(
        tier=args.tier,
        data_seed=args.data_seed,
        n_panicles=args.panicles,
        variants=gated_variants(args, default=("ours",)),
        overrides=sets,
        pose_noise_scale=args.pose_noise,
    )
    samples, seeds, secs = gate.measure_with_seeds(work, cfg, run_seeds=range(args.run_seeds))
    baseline = gate.build_baseline(samples, cfg, secs, seeds=seeds)
    gate.write_baseline(baseline_path, baseline)
    print(
        f"wrote baseline {baseline_path} ({len(baseline['figures'])} figure groups, "
        f"{args.run_seeds} run seeds, {secs:.0f} s)"
    )
    return EXIT_OK


def measure_against(
    args: argparse.Namespace, work: Path, baseline: dict, sets: tuple
) -> tuple[list[dict], float]:
    """One run with ``--run-seed`` on the baseline's tier, compared with it: the rows and the seconds."""
    chk = baseline["check"]
    cfg = gate.CheckConfig(
        tier=chk["tier"],
        data_seed=chk["data_seed"],
        n_panicles=chk["n_panicles"],
        variants=gated_variants(args, default=chk["variants"]),
        run_seed=args.run_seed,
        overrides=sets,
        pose_noise_scale=args.pose_noise,
    )
    (figs,), seeds, secs = gate.measure_with_seeds(work, cfg, run_seeds=[args.run_seed])
    rows = gate.compare(figs, baseline)
    if args.run_seed == 0:  # the baseline keeps the per-seed scores of run seed 0
        rows += gate.paired_rows(seeds, baseline)
    return rows, secs


def run(args: argparse.Namespace) -> int:
    """Gate this tree's pipeline on the baseline: exit 1 with a table of the figures that got worse."""
    baseline_path = Path(args.baseline)
    sets = overrides(args.set)
    gate.apply_overrides(PipelineConfig(), sets)  # a bad --set fails now, not after the synthesis
    with tempfile.TemporaryDirectory(prefix="panicle-check-") as tmp:
        work = Path(args.work) if args.work else Path(tmp)
        if args.update:
            return update(args, work, baseline_path, sets)
        baseline = gate.load_baseline(baseline_path)
        rows, secs = measure_against(args, work, baseline, sets)
        if args.junit:
            gate.write_junit(Path(args.junit), rows, secs)
    worse = [r for r in rows if r["worse"]]
    if worse:
        print(f"panicle check: {len(worse)} of {len(rows)} figures got worse than {baseline_path}:")
        print(gate.table(rows, only_worse=True))
        return EXIT_CHECK_FAILED
    print(f"panicle check: all {len(rows)} figures within tolerance of {baseline_path} ({secs:.0f} s)")
    if args.verbose:
        print(gate.table(rows, only_worse=False))
    return EXIT_OK
