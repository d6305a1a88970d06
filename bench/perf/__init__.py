"""Benchmarks apart from the tests: each ``python -m bench.perf.<name>`` is seeded, prints a table and
writes JSON (by default into ``bench/results/``).

``render`` (renderers, scoring a panicle), ``synth`` (the generator), ``jobs`` (``--jobs`` speed-up),
``reconstruct`` (one ``panicle reconstruct``, each stage as a share of the SGBM floor), ``stereo`` (the stereo
stage's parts and that floor), ``count`` (counting, per step), ``coco``
(``panicle import coco`` on 18 MP photos), ``metric_bias`` (where the score's optimum lies) and
``fingerprint`` (hashes of every output of a fixed set of runs, to prove a refactor moved no byte).
"""

import os
import platform
import subprocess
import sys
import time
from pathlib import Path

__all__ = ["REPOSITORY", "RESULTS", "machine", "timed_command"]

REPOSITORY = Path(__file__).resolve().parents[2]
"""The repository's root.  The benchmarks that start ``python -m bench.cli`` in a subprocess start it
here, so that it imports this checkout's code (``-m`` puts the current folder first on the path)."""
RESULTS = REPOSITORY / "bench" / "results"
"""``bench/results/``: where each benchmark writes its JSON by default, wherever it is started from."""


def machine(load_before: tuple[float, float, float]) -> dict:
    """What a benchmark's JSON records of the machine: platform, processor, cores and the load average
    before (``load_before``, :func:`os.getloadavg` when it started) and after."""
    return {
        "platform": platform.platform(),
        "cpus": os.cpu_count(),
        "processor": platform.processor(),
        "loadavg_before": load_before,
        "loadavg_after": os.getloadavg(),
    }


def timed_command(args: list[str]) -> tuple[float, subprocess.CompletedProcess]:
    """``python -m bench.cli ARGS`` in a fresh process started in :data:`REPOSITORY` (OSMesa, no progress
    bars): its wall seconds and the finished process (text output captured); a failure prints the end
    of its stderr and exits."""
    env = dict(os.environ, PYOPENGL_PLATFORM="osmesa", TQDM_DISABLE="1")
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "bench.cli", *args], cwd=REPOSITORY, env=env, capture_output=True, text=True
    )
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr[-2000:])
        raise SystemExit(f"panicle {args[0]} failed with exit code {proc.returncode}")
    return wall, proc
