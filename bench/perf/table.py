"""The README's speed table, from the benchmarks' JSON (nothing is measured here).

    python -m bench.perf.table [--results bench/results] [--score perf_score.json,perf_score_paper.json]

Reads what :mod:`bench.perf.score`, :mod:`bench.perf.render` and :mod:`bench.perf.reconstruct`
wrote and prints a Markdown table: one row per figure the README quotes, each with the floor it
is measured against in the same run, and a line naming the machine (platform, processor, cores,
load average before and after).  A benchmark whose JSON is missing is left out (and said so).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from bench.perf import RESULTS


def _load(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


def _machine(res: dict) -> str:
    m = res.get("machine", {})
    load = m.get("loadavg_before"), m.get("loadavg_after")
    loads = " → ".join(f"{x[0]:.2f}" for x in load if x)
    return (
        f"{m.get('platform', '?')}, {m.get('processor') or 'cpu'}, {m.get('cpus', '?')} cores, load {loads}"
    )


def score_rows(res: dict) -> list[tuple[str, str, str]]:
    """(what, seconds, against the floor) rows of one :mod:`bench.perf.score` result."""
    decode = res["floors_s"]["decode"]
    name = f"{res['views']} views, {res['points'] / 1e6:.2f} M points, {res['image'][0]}×{res['image'][1]}"
    rows = [(f"decode the left images and masks once ({name})", f"{decode:.2f}", "1 (the floor)")]
    rows.append(("project every point into every camera once", f"{res['floors_s']['project']:.2f}", ""))
    for r in res["score_s"]:
        case = "leave-one-view-out" if r["case"] == "lovo" else "plain"
        rows.append(
            (
                f"score_panicle, {r.get('renderer', 'splat')}, from {r['source']}, {case}",
                f"{r['seconds']:.2f}",
                f"{r['seconds'] / decode:.2f}× decode",
            )
        )
    rows.append(
        (
            "the whole `panicle score` command (leave-one-view-out, imports included)",
            f"{res['command_s']:.2f}",
            f"**{res['command_s'] / decode:.2f}× decode**",
        )
    )
    stages = ", ".join(f"{k} {v:.2f}" for k, v in res["stages_s"].items())
    rows.append((f"its stages from PNG (s; read and sample in reader threads): {stages}", "", ""))
    return rows


def render_rows(res: dict) -> list[tuple[str, str, str]]:
    """Rows of :mod:`bench.perf.render`: the full-frame render per renderer at each size, point size 1."""
    rows = []
    osmesa = {
        (r["points"], r["point_size"]): r["ms_median"] for r in res["render"] if r["renderer"] == "osmesa"
    }
    for r in res["render"]:
        if r["point_size"] != 1 or r["renderer"] == "osmesa":
            continue
        threads = f", {r['torch_threads']} thread(s)" if r.get("torch_threads") else ""
        ref = osmesa.get((r["points"], 1))
        against = f"OSMesa {ref:.0f} ms: {ref / r['ms_median']:.1f}× faster" if ref else ""
        rows.append(
            (
                f"full {res['image'][0]}×{res['image'][1]} render, {r['renderer']}{threads}, "
                f"{r['points'] / 1e6:g} M points (ms)",
                f"{r['ms_median']:.1f}",
                against,
            )
        )
    return rows


def reconstruct_rows(res: dict) -> list[tuple[str, str, str]]:
    """Rows of :mod:`bench.perf.reconstruct`: the floor, the whole command and its stages beside it."""
    parts = res.get("stereo_parts", {})
    floor = parts.get("floor_s")
    wall = res["wall_s"]
    n = res["n_frames"]

    def share(v: float) -> str:
        return f"{v / floor:.2f}× SGBM" if floor else ""

    rows = []
    if floor:
        rows.append(
            (
                f"one plain full-frame OpenCV SGBM pass over the {n} pairs (2 threads)",
                f"{floor:.1f}",
                "1 (the floor)",
            )
        )
    rows.append(
        (f"`panicle reconstruct`, {n} pairs at --jobs {res['jobs']}", f"{wall:.1f}", f"**{share(wall)}**")
    )
    for k, v in res.get("stages_s", {}).items():
        rows.append((f"its {k} stage (wall)", f"{v:.1f}", share(v)))
    timing = res.get("timing_s", {})
    for k in ("register", "fuse", "count"):
        if k in timing:
            rows.append((f"its {k} (in the reconstruct stage)", f"{timing[k]:.1f}", share(timing[k])))
    return rows


def main(argv: list[str] | None = None) -> int:
    """Print the table from ``--results``."""
    ap = argparse.ArgumentParser(prog=f"python -m {__spec__.name}", description=__doc__.split("\n\n")[0])
    ap.add_argument("--results", type=Path, default=RESULTS, help="folder of the benchmarks' JSON")
    ap.add_argument("--score", default="perf_score.json,perf_score_paper.json", help="score results to list")
    ap.add_argument("--reconstruct", default="perf_reconstruct.json", help="reconstruction result")
    args = ap.parse_args(argv)
    sections = []
    for name in [n for n in args.score.split(",") if n]:
        res = _load(args.results / name)
        sections.append((name, res, score_rows(res) if res else None))
    res = _load(args.results / "perf_render.json")
    sections.append(("perf_render.json", res, render_rows(res) if res else None))
    res = _load(args.results / args.reconstruct)
    sections.append((args.reconstruct, res, reconstruct_rows(res) if res else None))
    print("| measured | seconds | against the floor of the same run |")
    print("| --- | --- | --- |")
    machines = []
    for name, res, rows in sections:
        if rows is None:
            print(f"(no {args.results / name})", file=sys.stderr)
            continue
        machines.append(f"`{name}`: {_machine(res)}, commit {str(res.get('git_commit', '?'))[:7]}")
        for what, secs, against in rows:
            print(f"| {what} | {secs} | {against} |")
    print()
    for m in machines:
        print(f"- {m}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
