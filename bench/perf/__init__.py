"""Benchmarks apart from the tests: each ``python -m bench.perf.<name>`` is seeded, prints a table and
writes JSON (by default into ``bench/results/``).

``render`` (renderers, scoring a panicle), ``synth`` (the generator), ``jobs`` (``--jobs`` speed-up),
``reconstruct`` (one ``panicle reconstruct``, each stage as a share of the SGBM floor), ``stereo`` (the stereo
stage's parts and that floor), ``count`` (counting, per step), ``coco``
(``panicle import coco`` on 18 MP photos), ``metric_bias`` (where the score's optimum lies) and
``fingerprint`` (hashes of every output of a fixed set of runs, to prove a refactor moved no byte).
"""

from pathlib import Path

__all__ = ["REPOSITORY", "RESULTS"]

REPOSITORY = Path(__file__).resolve().parents[2]
"""The repository's root.  The benchmarks that start ``python -m bench.cli`` in a subprocess start it
here, so that it imports this checkout's code (``-m`` puts the current folder first on the path)."""
RESULTS = REPOSITORY / "bench" / "results"
"""``bench/results/``: where each benchmark writes its JSON by default, wherever it is started from."""
