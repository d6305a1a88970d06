"""False alarms and power of the paired per-seed gate (:mod:`bench.experiments.paired`) on the tiny tier.

    python -m bench.perf.paired_gate [--comparisons 100] [--jitter 0.02] [--work DIR]
        [--variants full-cloud-icp,no-shift] [--out bench/results/paired_gate.json]

The pipeline has no random seed of its own (a re-run is byte-identical), so a no-change
comparison is made by a stand-in: the tiny tier's ``ours`` fused with the default voxel against
the same poses fused with a voxel edge jittered by up to ``--jitter`` (relative), the same
quality with other points; each comparison scores both with its own sampler seed (1000 + k).
The share of comparisons the gate fails (:func:`bench.experiments.paired.compare_seeds` with its
defaults) is the false-alarm rate; beside it, the pooled decisions alone at several margins.
Power: each of ``--variants`` against ``ours`` on the same seeds (sampler seed 0).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from bench import synthetic as synth
from bench.experiments import panicle_frames, score_cloud
from bench.experiments.paired import PairedConfig, compare_seeds, seed_table
from bench.perf import RESULTS
from metrics.panicle_score import ScoreConfig
from metrics.sampler import SamplerConfig
from reconstruct.config import PipelineConfig, variant_config
from reconstruct.fuse import fuse
from reconstruct.io import load_dataset, write_json
from reconstruct.pipeline import reconstruct_panicle

MARGINS = (0.02, 0.05, 0.08)
"""Margins at which the pooled decisions alone are counted."""


def main(argv: list[str] | None = None) -> int:
    """Run the measurement (module docstring); prints a summary, writes JSON."""
    ap = argparse.ArgumentParser(prog="python -m bench.perf.paired_gate", description=__doc__.split("\n")[0])
    ap.add_argument("--comparisons", type=int, default=100, help="stand-in no-change comparisons")
    ap.add_argument("--jitter", type=float, default=0.02, help="largest relative voxel change")
    ap.add_argument("--variants", default="full-cloud-icp,no-shift", help="variants compared with ours")
    ap.add_argument("--work", type=Path, default=RESULTS / "paired_gate_work", help="data and run folder")
    ap.add_argument("--out", type=Path, default=RESULTS / "paired_gate.json", help="JSON written")
    args = ap.parse_args(argv)
    data = args.work / "data"
    if not (data / "synth.json").is_file():
        synth.synth_dataset(data, synth.make_config("tiny", seed=0))
    base = PipelineConfig()
    panicles = []
    for pid in load_dataset(data).panicle_ids:
        p, frames = panicle_frames(data, args.work / "run", pid, base)
        recs = {
            v: reconstruct_panicle(p, frames, variant_config(v, base))
            for v in ["ours", *args.variants.split(",")]
        }
        panicles.append((p, frames, recs))
    rng = np.random.default_rng(2026)
    rows = []
    t0 = time.perf_counter()
    for k in range(args.comparisons):
        cfg = ScoreConfig(sampler=replace(SamplerConfig(), seed=1000 + k), leave_one_view_out=True)
        jitter = 1 + rng.uniform(-args.jitter, args.jitter)
        units = []
        for p, frames, recs in panicles:
            poses = recs["ours"].poses
            c0 = fuse(frames, poses, base.fuse)
            c1 = fuse(frames, poses, replace(base.fuse, voxel_m=base.fuse.voxel_m * jitter))
            s0 = score_cloud(p, c0.points, c0.colors, c0.frame, poses, cfg)
            s1 = score_cloud(p, c1.points, c1.colors, c1.frame, poses, cfg)
            units.append((p.id, seed_table(s0.seed_rows()), seed_table(s1.seed_rows())))
        res = compare_seeds(units, PairedConfig())
        pooled = {r.score: r for r in res if r.name == "pooled"}
        rows.append(
            {
                "k": k,
                "jitter": jitter,
                "failed": any(r.failed for r in res),
                **{f"p_{s}": pooled[s].p_value for s in ("lovo_mse", "lovo_ssim")},
                **{f"rel_{s}": pooled[s].relative for s in ("lovo_mse", "lovo_ssim")},
            }
        )
    seconds = time.perf_counter() - t0
    pooled_only = {
        str(m): sum(
            any(r[f"p_{s}"] < 0.01 and r[f"rel_{s}"] > m for s in ("lovo_mse", "lovo_ssim")) for r in rows
        )
        for m in MARGINS
    }
    power = {}
    cfg0 = ScoreConfig(sampler=SamplerConfig(), leave_one_view_out=True)
    for v in args.variants.split(","):
        units = []
        for p, _, recs in panicles:
            a, b = recs["ours"], recs[v]
            sa = score_cloud(p, a.cloud.points, a.cloud.colors, a.cloud.frame, a.poses, cfg0)
            sb = score_cloud(p, b.cloud.points, b.cloud.colors, b.cloud.frame, b.poses, cfg0)
            units.append((p.id, seed_table(sa.seed_rows()), seed_table(sb.seed_rows())))
        res = compare_seeds(units, PairedConfig())
        power[v] = {
            "failed": any(r.failed for r in res),
            "pooled": [r.to_json() for r in res if r.name == "pooled"],
        }
    result = {
        "comparisons": rows,
        "false_alarms": sum(r["failed"] for r in rows),
        "pooled_p_below_0.01": sum(min(r["p_lovo_mse"], r["p_lovo_ssim"]) < 0.01 for r in rows),
        "pooled_only_false_alarms_by_margin": pooled_only,
        "power": power,
        "seconds": seconds,
    }
    print(
        f"{args.comparisons} stand-in no-change comparisons ({seconds:.0f} s): "
        f"{result['false_alarms']} fail the gate;"
    )
    print(
        f"  pooled p < 0.01 in {result['pooled_p_below_0.01']}; "
        f"pooled-only false alarms by margin: {pooled_only}"
    )
    for v, r in power.items():
        rel = {x["score"]: x["relative"] for x in r["pooled"] if x["score"] in ("lovo_mse", "lovo_ssim")}
        print(f"  {v} vs ours: {'fails' if r['failed'] else 'passes'}; pooled relative change {rel}")
    write_json(args.out, result)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
