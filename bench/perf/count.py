"""Benchmark of counting: ``count_seeds`` and ``estimate_total`` on a finished reconstruction folder.

    python -m bench.perf.count RUN/PANICLE/VARIANT [--repeats 5] [--out bench/results/perf_count.json]

Reads the folder's ``seeds.csv`` (per-frame seed centres), ``seed_cloud.ply``
(the fused seed-mask points) and ``poses.json``, as ``panicle count`` does, and
times the counting alone: the first call in the process (:data:`FIRST_CALL`) and
then ``--repeats`` calls, with the time of each step of ``count_seeds``. Every
call must give the same count.

The steps are timed where ``count_seeds`` looks them up: for the benchmark's duration their names in
:mod:`reconstruct.count.count3d` are bound to timing wrappers.

For a paper-tier panicle, make the folder with
``panicle synth DS --tier paper --panicles 1`` and
``panicle reconstruct DS --out RUN --variant ours --no-score``.
"""

from __future__ import annotations

import argparse
import contextlib
import inspect
import os
import statistics
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

import reconstruct.count as count_pkg
from bench.perf import RESULTS
from reconstruct import camera as cam
from reconstruct.count import count3d
from reconstruct.io import read_cloud, read_poses, read_seed_centres, write_json

STEPS = ("assign_to_nearest", "gaussian_density", "local_maxima_indices")
"""The steps of ``count_seeds`` timed: the functions :mod:`reconstruct.count.count3d` calls by these
names (it defines the first and imports the other two)."""
FIRST_CALL = "first (with sklearn import)"
"""The label of the first call's row, kept as the results have it; historical: scikit-learn is imported
with :mod:`reconstruct.count.count3d`, before any call is timed (docs/notes/perf.md)."""


def step_function(name: str) -> Callable:
    """The function that :mod:`reconstruct.count.count3d` calls as step ``name``."""
    fn = count3d.__dict__.get(name)
    if not inspect.isfunction(fn):
        raise SystemExit(f"no function {name!r} in {count3d.__name__}: update {__name__}.STEPS")
    return fn


def _timer(fn: Callable, name: str, steps: dict[str, float]) -> Callable:
    """``fn`` adding its wall time to ``steps[name]``."""

    def timed(*a, **k):
        """``fn(*a, **k)``, timed."""
        t0 = time.perf_counter()
        try:
            return fn(*a, **k)
        finally:
            steps[name] = steps.get(name, 0.0) + time.perf_counter() - t0

    return timed


@contextlib.contextmanager
def timed_steps(steps: dict[str, float]) -> Iterator[None]:
    """Within the block, every call of a :data:`STEPS` function adds its time to ``steps[step]``."""
    originals = {name: step_function(name) for name in STEPS}
    try:
        for name, fn in originals.items():
            setattr(count3d, name, _timer(fn, name, steps))
        yield
    finally:
        for name, fn in originals.items():
            setattr(count3d, name, fn)


def load_inputs(folder: Path) -> tuple[np.ndarray, np.ndarray, tuple]:
    """Seed centres, seed-mask points (float64) and the ring axis of a reconstruction folder."""
    centres = read_seed_centres(folder / "seeds.csv")
    mask = read_cloud(folder / "seed_cloud.ply", require_colors=False).points.astype(np.float64)
    axis = cam.ring_axis(np.stack([f.T_world_cam for f in read_poses(folder / "poses.json")]))
    return centres, mask, axis


def time_calls(centres: np.ndarray, mask: np.ndarray, axis: tuple, repeats: int) -> list[dict]:
    """One row per call (the first, then ``repeats``): times of the count, its steps and the completion."""
    steps: dict[str, float] = {}
    rows = []
    with timed_steps(steps):
        for k in range(repeats + 1):
            steps.clear()
            t0 = time.perf_counter()
            res = count_pkg.count_seeds(centres, mask)
            t1 = time.perf_counter()
            total = count_pkg.estimate_total(res.sites, mask, *axis)
            t2 = time.perf_counter()
            rows.append(
                {
                    "call": FIRST_CALL if k == 0 else f"repeat {k}",
                    "count_s": t1 - t0,
                    "total_s": t2 - t1,
                    "count": res.count,
                    "total": round(float(total.total), 1),
                    **{f"{n}_s": steps.get(n, 0.0) for n in STEPS},
                }
            )
    return rows


def print_rows(rows: list[dict], n_centres: int, n_mask: int) -> None:
    """The per-call table."""
    print(
        f"{n_centres} seed centres, {n_mask} seed-mask points, count {rows[0]['count']}, "
        f"completed {rows[0]['total']}"
    )
    print(f"{'call':28s} {'count s':>8s} {'assign':>7s} {'density':>8s} {'maxima':>7s} {'total s':>8s}")
    for r in rows:
        print(
            f"{r['call']:28s} {r['count_s']:8.2f} {r['assign_to_nearest_s']:7.2f} "
            f"{r['gaussian_density_s']:8.2f} {r['local_maxima_indices_s']:7.2f} {r['total_s']:8.2f}"
        )


def summarise(rows: list[dict]) -> dict[str, float]:
    """Median, min and max of the repeated calls' count times (the first call's without repeats), and the
    first call's."""
    rep = [r["count_s"] for r in rows[1:]] or [rows[0]["count_s"]]
    return {
        "median_s": statistics.median(rep),
        "min_s": min(rep),
        "max_s": max(rep),
        "first_s": rows[0]["count_s"],
    }


def main() -> None:
    """Time the counting of one folder; prints the table and writes ``--out``."""
    ap = argparse.ArgumentParser(prog=f"python -m {__spec__.name}", description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path, help="a reconstruction folder (RUN/PANICLE/VARIANT)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=str(RESULTS / "perf_count.json"))
    args = ap.parse_args()
    centres, mask, axis = load_inputs(args.folder)
    rows = time_calls(centres, mask, axis, args.repeats)
    if len({r["count"] for r in rows}) != 1:
        raise SystemExit(f"counts differ between calls: {[r['count'] for r in rows]}")
    print_rows(rows, len(centres), len(mask))
    summary = summarise(rows)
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
