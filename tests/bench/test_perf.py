"""The benchmarks' own machinery (the benchmarks are run by hand: ``python -m bench.perf.<name>``)."""

from __future__ import annotations

import numpy as np

import reconstruct.count as count_pkg
from bench.perf import count as perf_count


def test_count_benchmark_finds_every_step():
    """Each timed step of count_seeds is a function of reconstruct.count.count3d (guards against renames)."""
    for name in perf_count.STEPS:
        assert perf_count.step_function(name)


def test_timed_steps_time_count_seeds_and_restore_the_functions():
    rng = np.random.default_rng(0)
    seeds = rng.uniform(-0.02, 0.02, (30, 3))
    centres = np.repeat(seeds, 4, axis=0) + rng.normal(0, 2e-4, (120, 3))
    mask = np.repeat(seeds, 40, axis=0) + rng.normal(0, 1e-3, (1200, 3))
    before = {n: perf_count.step_function(n) for n in perf_count.STEPS}
    plain = count_pkg.count_seeds(centres, mask).count
    steps: dict[str, float] = {}
    with perf_count.timed_steps(steps):
        timed = count_pkg.count_seeds(centres, mask).count
    assert timed == plain
    assert set(steps) == set(perf_count.STEPS) and all(t > 0 for t in steps.values())
    after = {n: perf_count.step_function(n) for n in perf_count.STEPS}
    assert after == before
