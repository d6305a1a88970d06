"""False alarms and power of the paired per-seed gate (:mod:`bench.experiments.paired`) on the tiny tier.

    python -m bench.perf.paired_gate [--reruns 15] [--thin 0.05] [--no-shift-seeds 20]
        [--power-seeds 5] [--work DIR] [--out bench/results/paired_gate.json]

The data are ``panicle check``'s: the tiny tier of data seed 0 (3 panicles), stereo once.

**No-change comparisons.**  The pipeline has no random seed of its own (a re-run is
byte-identical, and its paired differences are all zero), so a re-run "with another seed" is
made by dropping a seeded random ``--thin`` share of every frame's stereo points before
registration and fusion: what a stereo back end with a random element, or a harmless change to
its matching, does.  ``--reruns`` such reconstructions are compared in every pair (105 pairs of
15), each pair scored with a sampler seed of its own; beside them ``no-shift`` against ``ours``
(the shift search leaves the true pose error unchanged on this tier) with ``--no-shift-seeds``
sampler seeds.

**Known regressions.**  Each against ``ours`` with ``--power-seeds`` sampler seeds:
``no-final-opt``, ``full-cloud-icp``, ``arm-kinematics``, ``register.use_pose_graph=false``, and
``ours`` with its poses perturbed by the noise model (``panicle check --pose-noise``) at 0.25, 0.5,
1 and 2.

Every comparison's per-unit and pooled p-value and relative change of each gated score is kept, so
that the decision rules of :data:`POLICIES` (margins, per-panicle tests or pooled only) are all
evaluated on the same comparisons; the JSON holds the comparisons, each policy's false-alarm count
and detection rates, and each reconstruction's true pose error.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from bench import synthetic as synth
from bench.experiments import fuse_and_score, panicle_frames, perturb_poses, score_cloud
from bench.experiments.paired import GATED_SCORES, PairedConfig, compare_seeds, seed_table
from bench.perf import RESULTS
from metrics.panicle_score import ScoreConfig
from metrics.sampler import SamplerConfig
from reconstruct.config import PipelineConfig, variant_config
from reconstruct.frames import FrameCloud
from reconstruct.io import load_dataset, write_json
from reconstruct.pipeline import reconstruct_panicle

NOISE_SEED = 99
"""Seed of the pose noise (that of ``panicle check --pose-noise``)."""
NOISE_SCALES = (0.25, 0.5, 1.0, 2.0)
"""Pose-noise scales compared with ``ours``."""
VARIANTS = ("no-final-opt", "full-cloud-icp", "arm-kinematics")
"""Ablation variants compared with ``ours``."""
POLICIES = {
    "shipped: 3%/12%, panicles+pooled": ({"lovo_mse": 0.03, "lovo_ssim": 0.12}, True),
    "2%, panicles+pooled": ({"lovo_mse": 0.02, "lovo_ssim": 0.02}, True),
    "2%, pooled": ({"lovo_mse": 0.02, "lovo_ssim": 0.02}, False),
    "2%/5%, panicles+pooled": ({"lovo_mse": 0.02, "lovo_ssim": 0.05}, True),
    "2%/5%, pooled": ({"lovo_mse": 0.02, "lovo_ssim": 0.05}, False),
    "2%/8%, panicles+pooled": ({"lovo_mse": 0.02, "lovo_ssim": 0.08}, True),
    "2%/8%, pooled": ({"lovo_mse": 0.02, "lovo_ssim": 0.08}, False),
    "3%/8%, panicles+pooled": ({"lovo_mse": 0.03, "lovo_ssim": 0.08}, True),
    "3%/8%, pooled": ({"lovo_mse": 0.03, "lovo_ssim": 0.08}, False),
    "3%/10%, pooled": ({"lovo_mse": 0.03, "lovo_ssim": 0.10}, False),
}
"""Decision rules evaluated: name -> (margin per gated score, whether each panicle is also tested at
alpha / n_panicles besides the pooled test at alpha).  alpha is 0.01 throughout."""
ALPHA = 0.01


def thinned(frames: list[FrameCloud], seed: int, share: float) -> list[FrameCloud]:
    """``frames`` with a random ``share`` of each frame's points dropped (generator ``[seed, frame]``)."""
    out = []
    for f in frames:
        keep = np.random.default_rng([seed, f.frame]).random(len(f)) >= share
        out.append(
            FrameCloud(
                f.points[keep], f.colors[keep], f.pixels[keep], f.frame, f.instance[keep], f.score[keep]
            )
        )
    return out


def decide(comparison: dict, margins: dict[str, float], per_panicle: bool) -> bool:
    """Whether a comparison (an entry of the JSON's ``comparisons``) fails under a decision rule."""
    n = len(comparison["units"])
    tests = [(comparison["pooled"], ALPHA)]
    if per_panicle:
        tests += [(u, ALPHA / n) for u in comparison["units"].values()]
    return any(t[s][0] < level and t[s][1] > margins[s] for t, level in tests for s in margins)


def main(argv: list[str] | None = None) -> int:
    """Run the measurement (module docstring); prints the policy table, writes JSON."""
    ap = argparse.ArgumentParser(prog="python -m bench.perf.paired_gate", description=__doc__.split("\n")[0])
    ap.add_argument("--reruns", type=int, default=15, help="thinned re-runs (every pair is compared)")
    ap.add_argument("--thin", type=float, default=0.05, help="share of stereo points a re-run drops")
    ap.add_argument("--no-shift-seeds", type=int, default=20, help="sampler seeds of no-shift vs ours")
    ap.add_argument("--power-seeds", type=int, default=5, help="sampler seeds of each regression")
    ap.add_argument(
        "--seed", type=int, default=0, help="offsets the thinning and sampler seeds (a fresh sample)"
    )
    ap.add_argument("--work", type=Path, default=RESULTS / "paired_gate_work", help="data and run folder")
    ap.add_argument("--out", type=Path, default=RESULTS / "paired_gate.json", help="JSON written")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    data = args.work / "data"
    if not (data / "panicles.csv").is_file():  # written last
        synth.synth_dataset(data, synth.make_config("tiny", seed=0))
    base = PipelineConfig()
    nopg = replace(base, register=replace(base.register, use_pose_graph=False))
    configs = {"ours": base, **{v: variant_config(v, base) for v in ("no-shift", *VARIANTS)}}
    configs["use_pose_graph=false"] = nopg
    recs: dict[str, list] = {}  # name -> per panicle (poses, cloud, true pose error)
    panicles = []
    for k, pid in enumerate(load_dataset(data).panicle_ids):
        p, frames = panicle_frames(data, args.work / "run", pid, base)
        panicles.append(p)
        for name, cfg in configs.items():
            r = reconstruct_panicle(p, frames, cfg)
            recs.setdefault(name, []).append((r.poses, r.cloud, r.pose_error))
        ours_poses = recs["ours"][k][0]
        for s in NOISE_SCALES:
            poses = perturb_poses(ours_poses, s, NOISE_SEED, k, 0)
            f = fuse_and_score(p, frames, poses, base.fuse, gt_seed=0)
            recs.setdefault(f"pose-noise {s:g}", []).append((poses, f.cloud, f.gt_errors))
        for r_ in range(args.reruns):
            r = reconstruct_panicle(p, thinned(frames, 1000 * args.seed + r_, args.thin), base)
            recs.setdefault(f"rerun {r_}", []).append((r.poses, r.cloud, r.pose_error))
    t_rec = time.perf_counter() - t0
    cache: dict[tuple[str, int], list] = {}

    def seeds_of(name: str, sampler_seed: int) -> list:
        if (name, sampler_seed) not in cache:
            cfg = ScoreConfig(sampler=replace(SamplerConfig(), seed=sampler_seed), leave_one_view_out=True)
            cache[(name, sampler_seed)] = [
                seed_table(score_cloud(p, c.points, c.colors, c.frame, poses, cfg).seed_rows())
                for p, (poses, c, _) in zip(panicles, recs[name])
            ]
        return cache[(name, sampler_seed)]

    def compare(family: str, a: str, b: str, sampler_seed: int) -> dict:
        units = [
            (p.id, x, y) for p, x, y in zip(panicles, seeds_of(a, sampler_seed), seeds_of(b, sampler_seed))
        ]
        res = compare_seeds(units, PairedConfig(n_boot=1))
        cell = {}
        for r in res:
            if r.score in GATED_SCORES:
                cell.setdefault(r.name, {})[r.score] = [r.p_value, r.relative]
        return {
            "family": family,
            "base": a,
            "candidate": b,
            "sampler_seed": sampler_seed,
            "pooled": cell.pop("pooled"),
            "units": cell,
        }

    comparisons = []
    pairs = list(itertools.combinations(range(args.reruns), 2))
    for k, (i, j) in enumerate(pairs):
        comparisons.append(compare("rerun", f"rerun {i}", f"rerun {j}", 10_000 * args.seed + 1000 + k))
        cache.clear()
    for k in range(args.no_shift_seeds):
        comparisons.append(compare("no-shift", "ours", "no-shift", 10_000 * args.seed + 2000 + k))
    regressions = [*VARIANTS, "use_pose_graph=false", *(f"pose-noise {s:g}" for s in NOISE_SCALES)]
    for k in range(args.power_seeds):
        for v in regressions:
            comparisons.append(compare("regression", "ours", v, 10_000 * args.seed + 3000 + k))
        cache.clear()
    seconds = time.perf_counter() - t0

    no_change = [c for c in comparisons if c["family"] != "regression"]
    table = {}
    for name, (margins, per_panicle) in POLICIES.items():
        row = {
            "false_alarms": sum(decide(c, margins, per_panicle) for c in no_change),
            "rerun_false_alarms": sum(
                decide(c, margins, per_panicle) for c in no_change if c["family"] == "rerun"
            ),
            "no_shift_false_alarms": sum(
                decide(c, margins, per_panicle) for c in no_change if c["family"] == "no-shift"
            ),
        }
        for v in regressions:
            hits = [decide(c, margins, per_panicle) for c in comparisons if c["candidate"] == v]
            row[v] = float(np.mean(hits))
        table[name] = row
    truth = {name: float(np.mean([e["trans_mm_median"] for _, _, e in rows])) for name, rows in recs.items()}
    pooled = {
        v: {
            s: float(np.median([c["pooled"][s][1] for c in comparisons if c["candidate"] == v]))
            for s in GATED_SCORES
        }
        for v in regressions
    }
    result = {
        "settings": vars(args) | {"work": str(args.work), "out": str(args.out)},
        "n_no_change": len(no_change),
        "policies": table,
        "true_trans_mm_median": truth,
        "regression_median_relative_change": pooled,
        "comparisons": comparisons,
        "seconds": {"reconstruct": t_rec, "total": seconds},
    }
    rerun_truth = [truth[f"rerun {r}"] for r in range(args.reruns)]
    print(
        f"{len(no_change)} no-change comparisons "
        f"({len(pairs)} re-run pairs, {args.no_shift_seeds} no-shift), "
        f"{args.power_seeds} sampler seeds per regression; {seconds:.0f} s"
    )
    print(
        f"true median camera error (mm, mean of panicles): ours {truth['ours']:.4f}, re-runs "
        f"{min(rerun_truth):.4f}-{max(rerun_truth):.4f}, "
        + ", ".join(f"{v} {truth[v]:.4f}" for v in ("no-shift", *regressions))
    )
    head = ["policy", "false alarms", *regressions]
    print(" | ".join(head))
    for name, row in table.items():
        print(
            " | ".join(
                [name, f"{row['false_alarms']}/{len(no_change)}", *(f"{row[v]:.0%}" for v in regressions)]
            )
        )
    write_json(args.out, result)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
