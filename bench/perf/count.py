"""Benchmark of counting: ``count_seeds`` and ``estimate_total`` on a finished reconstruction folder.

    .venv/bin/python bench/perf_count.py RUN/PANICLE/VARIANT [--repeats 5] [--out bench/results/perf_count.json]

Reads the folder's ``seeds.csv`` (per-frame seed centres), ``seed_cloud.ply``
(the fused seed-mask points) and ``poses.json``, as ``panicle count`` does, and
times the counting alone: the first call in the process (which also pays the
one-off import of scikit-learn inside ``count_seeds``, about 1 s) and then
``--repeats`` calls, with the time of each step of ``count_seeds``. Every call
must give the same count.

For a paper-tier panicle, make the folder with
``panicle synth DS --tier paper --panicles 1`` and
``panicle reconstruct DS --out RUN --variant ours --no-score``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

import reconstruct.count as count_mod  # noqa: E402
from reconstruct.io import write_json

STEPS = ("_assign_to_nearest", "gaussian_density", "local_maxima_indices")


def _timed(steps: dict[str, float]):
    """Wrap the steps of count_seeds so that each call adds its time to ``steps``."""
    originals = {name: getattr(count_mod, name) for name in STEPS}

    def wrap(name):
        fn = originals[name]

        def timed(*a, **k):
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                steps[name] = steps.get(name, 0.0) + time.perf_counter() - t0

        return timed

    for name in STEPS:
        setattr(count_mod, name, wrap(name))
    return originals


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path, help="a reconstruction folder (RUN/PANICLE/VARIANT)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default="bench/results/perf_count.json")
    args = ap.parse_args()

    from reconstruct import camera as cam
    from reconstruct.io import read_cloud, read_poses, read_seed_centres

    centres = read_seed_centres(args.folder / "seeds.csv")
    mask = read_cloud(args.folder / "seed_cloud.ply", require_colors=False).points.astype(np.float64)
    axis = cam.ring_axis(np.stack([f.T_world_cam for f in read_poses(args.folder / "poses.json")]))
    steps: dict[str, float] = {}
    originals = _timed(steps)
    rows = []
    try:
        for k in range(args.repeats + 1):
            steps.clear()
            t0 = time.perf_counter()
            res = count_mod.count_seeds(centres, mask)
            t1 = time.perf_counter()
            total = count_mod.estimate_total(res.sites, mask, *axis)
            t2 = time.perf_counter()
            rows.append(
                {
                    "call": "first (with sklearn import)" if k == 0 else f"repeat {k}",
                    "count_s": t1 - t0,
                    "total_s": t2 - t1,
                    "count": res.count,
                    "total": round(float(total.total), 1),
                    **{f"{n.strip('_')}_s": steps.get(n, 0.0) for n in STEPS},
                }
            )
    finally:
        for name, fn in originals.items():
            setattr(count_mod, name, fn)
    if len({r["count"] for r in rows}) != 1:
        raise SystemExit(f"counts differ between calls: {[r['count'] for r in rows]}")
    print(
        f"{len(centres)} seed centres, {len(mask)} seed-mask points, count {rows[0]['count']}, "
        f"completed {rows[0]['total']}"
    )
    print(f"{'call':28s} {'count s':>8s} {'assign':>7s} {'density':>8s} {'maxima':>7s} {'total s':>8s}")
    for r in rows:
        print(
            f"{r['call']:28s} {r['count_s']:8.2f} {r['assign_to_nearest_s']:7.2f} {r['gaussian_density_s']:8.2f} "
            f"{r['local_maxima_indices_s']:7.2f} {r['total_s']:8.2f}"
        )
    rep = [r["count_s"] for r in rows[1:]] or [rows[0]["count_s"]]
    summary = {
        "median_s": statistics.median(rep),
        "min_s": min(rep),
        "max_s": max(rep),
        "first_s": rows[0]["count_s"],
    }
    print(
        f"count_seeds after the first call: median {summary['median_s']:.2f} s "
        f"(min {summary['min_s']:.2f}, max {summary['max_s']:.2f}); first call {summary['first_s']:.2f} s"
    )
    write_json(
        Path(args.out),
        {
            "folder": str(args.folder),
            "n_centres": len(centres),
            "n_mask_points": len(mask),
            "cpu_count": os.cpu_count(),
            "rows": rows,
            **summary,
        },
    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
