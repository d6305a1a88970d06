"""The benchmarks' own machinery (the benchmarks are run by hand: ``python -m bench.perf.<name>``)."""

from __future__ import annotations

import os

import numpy as np

import reconstruct.count as count_pkg
from bench.perf import count as perf_count
from bench.perf import fingerprint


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


def test_fingerprint_runs_a_moved_module_where_the_code_has_it():
    """A step names a module's paths newest first; the first that imports is run (a revision where a
    parent of the newer path is a plain module, as bench/gate.py was, falls through to the older one)."""
    step = fingerprint.Step(
        "gate",
        ["NEW", "BASE"],
        codes=(0, 1),
        modules=("bench.gate.score_gate.moved", "bench.gate.score_gate"),
    )
    assert fingerprint.command(step, dict(os.environ))[-4:] == ["-m", "bench.gate.score_gate", "NEW", "BASE"]


def test_fingerprint_hashes_a_rewritten_file_again(tmp_path):
    """The tree is hashed after every step; a file rewritten with other content gets its new digest."""
    known: dict = {}
    (tmp_path / "a.json").write_text('{"x": 1, "date": "today"}')
    (tmp_path / "j.xml").write_text('<testsuite time="1.5"/>')
    first = fingerprint.hash_tree(tmp_path, known)
    (tmp_path / "j.xml").write_text('<testsuite time="2.5"/>')  # only its wall time changed
    assert fingerprint.hash_tree(tmp_path, known) == first
    (tmp_path / "a.json").write_text('{"x": 20, "date": "today"}')  # another size: whatever the clock
    assert fingerprint.hash_tree(tmp_path, known)["a.json"] != first["a.json"]
    assert fingerprint.hash_tree(tmp_path) == fingerprint.hash_tree(tmp_path, known)
