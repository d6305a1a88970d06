"""Benchmarks apart from the tests: each ``python -m bench.perf.<name>`` is seeded, prints a table and
writes JSON (by default into ``bench/results/``).

``render`` (renderers, scoring a panicle), ``synth`` (the generator), ``jobs`` (``--jobs`` speed-up),
``reconstruct`` (one ``panicle reconstruct``), ``count`` (counting, per step), ``metric_bias``
(where the score's optimum lies) and ``fingerprint`` (hashes of every output of a fixed set of runs,
to prove a refactor moved no byte).
"""
