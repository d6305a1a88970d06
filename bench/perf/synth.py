"""Benchmark of the synthetic generator: time per tier and seed visibility per variety.

    python -m bench.perf.synth [--tier small] [--out bench/results/perf_synth.json]

Visibility is measured with the ray caster alone (the same masks that
``panicle synth`` writes, without rendering the photos): for each of the ten
varieties one panicle is grown at the tier's scale (mid-range seed count) and
the fraction of its seeds whose centre is seen in at least one left view is
reported. Synth time is the wall time of ``synth_dataset`` for the number of
panicles given by ``--time-panicles``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from bench import synthetic as synth
from bench.perf import RESULTS
from reconstruct.io import write_json


def visible_fraction(tier: synth.Tier, variety: synth.Variety, seed: int) -> tuple[int, float]:
    """Seeds of one panicle grown at the tier's mid-range count, and the share seen in a left view or more."""
    rng = np.random.default_rng(seed)
    target = int(np.mean(tier.seeds_range))
    model = synth.build_panicle(rng, tier, variety, target)
    mesh = synth.build_scene_mesh(rng, model)
    rig = synth.make_rig(tier, model)
    seen = np.zeros(len(model.seeds_xyz), dtype=bool)
    for (mask, _), T in zip(
        synth.raycast_views(mesh, rig.K, rig.poses_true, rig.width, rig.height), rig.poses_true
    ):
        seen |= synth.centres_seen(model.seeds_xyz, rig.K, T, mask)
    return len(model.seeds_xyz), float(seen.mean())


def main() -> None:
    """Visibility per variety and the synth time of a tier; prints the table and writes ``--out``."""
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")  # before the photo renderer imports OpenGL
    ap = argparse.ArgumentParser(prog=f"python -m {__spec__.name}", description=__doc__.splitlines()[0])
    ap.add_argument("--tier", default="small", choices=list(synth.TIERS))
    ap.add_argument("--time-tier", default="tiny", choices=list(synth.TIERS))
    ap.add_argument("--time-panicles", type=int, default=None)
    ap.add_argument("--out", default=str(RESULTS / "perf_synth.json"))
    args = ap.parse_args()
    tier = synth.TIERS[args.tier]
    rows = []
    print(f"{'variety':10s} {'shape':12s} {'seeds':>6s} {'visible':>8s}")
    for k, v in enumerate(synth.VARIETIES):
        n, frac = visible_fraction(tier, v, seed=k)
        rows.append(
            {"variety": v.name, "shape": v.shape, "packing": v.packing, "seeds": n, "visible_fraction": frac}
        )
        print(f"{v.name:10s} {v.shape:12s} {n:6d} {frac:8.3f}")
    with tempfile.TemporaryDirectory() as tmp:
        cfg = synth.make_config(args.time_tier, args.time_panicles, seed=0)
        t0 = time.perf_counter()
        synth.synth_dataset(Path(tmp) / "d", cfg)
        dt = time.perf_counter() - t0
    print(f"synth {args.time_tier} ({cfg.n_panicles} panicles): {dt:.1f} s")
    write_json(
        args.out,
        {
            "visibility_tier": args.tier,
            "visibility": rows,
            "synth_tier": args.time_tier,
            "synth_panicles": cfg.n_panicles,
            "synth_seconds": dt,
            "cores": os.cpu_count(),
        },
    )


if __name__ == "__main__":
    main()
