"""Benchmark of one reconstruction: wall time of ``panicle reconstruct``, its stages, and the SGBM floor.

    python -m bench.perf.reconstruct DATASET [--panicle ID] [--variant ours] [--jobs 2] \
        [--out bench/results/perf_reconstruct.json]

Runs ``panicle reconstruct DATASET --out FRESH --panicle ID --variant V --jobs N --no-score``
in a subprocess on a fresh run folder (stereo, registration, fusion, counting
and the ground-truth comparison included; nothing cached), so the time is what
a user waits, then reads the stage times the harness logged and the unit's
``timing.json``.  In the same run it times, in this process, the floor of issue 23 (one plain
full-frame OpenCV SGBM pass over the same pairs, :data:`bench.perf.stereo.FLOOR`), decoding the
pairs' PNGs once, and the stereo stage's parts (:func:`bench.perf.stereo.stereo_parts`), and prints
every stage as a share of the floor: on a shared machine only such ratios of one run compare.
For the paper tier (one panicle, 86 stereo pairs at 1440x1080)::

    panicle synth DS --tier paper --panicles 1
    python -m bench.perf.reconstruct DS
"""

from __future__ import annotations

import argparse
import json
import os
import re
import tempfile
from dataclasses import asdict
from pathlib import Path

from bench.experiments.executor import log as executor_log
from bench.perf import RESULTS, machine, timed_command
from bench.perf.stereo import FLOOR, stereo_parts
from reconstruct.io import load_panicle, write_json
from reconstruct.provenance import git_commit

STAGE_LINE = re.compile(re.escape(executor_log.name) + r": (\w+): (\d+) unit\(s\) in ([0-9.]+) s")
"""The line :func:`bench.experiments.run_units` logs at the end of a stage: its name, units, seconds."""


def reconstruct_once(dataset: Path, pid: str, variant: str, jobs: int) -> dict:
    """``panicle reconstruct`` of one panicle x variant into a fresh folder: wall time, stage times, files."""
    with tempfile.TemporaryDirectory(prefix="perf_reconstruct_") as tmp:
        run = Path(tmp) / "run"
        args = ["reconstruct", str(dataset), "--out", str(run), "--panicle", pid, "--variant", variant]
        wall, proc = timed_command([*args, "--jobs", str(jobs), "--no-score"])
        pose = run / pid / variant / "pose_error.json"
        return {
            "wall_s": wall,
            "stages_s": {
                m.group(1): float(m.group(3)) for m in STAGE_LINE.finditer(proc.stderr + proc.stdout)
            },
            "timing_s": json.loads((run / pid / variant / "timing.json").read_text()),
            "pose_error": json.loads(pose.read_text()) if pose.is_file() else None,
        }


def share_rows(res: dict, parts: dict) -> list[tuple[str, float]]:
    """``(step, seconds)`` rows of the table, indented by their nesting: the floor, decoding, the whole
    command and its stages (the stereo stage's parts summed over the frames on one core, the
    reconstruction's from ``timing.json``)."""
    stages, timing = res["stages_s"], res["timing_s"]
    rows = [("SGBM floor: full frame, 128 d, block 5, 2 threads", parts["floor_s"])]
    rows.append(("PNG decode of the pairs, once", parts["parts_s"]["decode"]))
    rows.append(("reconstruct, wall (whole command)", res["wall_s"]))
    rows.append(("  start, imports, harness (wall - stages)", res["wall_s"] - sum(stages.values())))
    for k, v in stages.items():
        rows.append((f"  stage {k} (wall)", v))
        if k == "stereo":
            for part, s in parts["parts_s"].items():
                rows.append((f"    {part} (one core, summed)", s))
            rows.append(("    count2d (once per panicle)", parts["count2d_s"]))
        if k == "reconstruct":
            for step, s in timing.items():
                if step.startswith("register_"):
                    continue
                rows.append((f"    {step}", s))
                if step == "register":  # its own steps (register_total is the same as register)
                    subs = [(n[9:], t) for n, t in timing.items() if n.startswith("register_")]
                    rows += [(f"      {n}", t) for n, t in subs if n != "total"]
            rest = v - sum(s for step, s in timing.items() if not step.startswith("register_"))
            rows.append(("    rest: load clouds, gt errors, write files", rest))
    return rows


def print_result(
    dataset: Path, pid: str, variant: str, jobs: int, n_frames: int, res: dict, parts: dict
) -> None:
    """The table: each step's seconds and share of the SGBM floor, then the pose error."""
    print(f"{dataset / pid}: {n_frames} frames, variant {variant}, --jobs {jobs}")
    floor = parts["floor_s"]
    print(f"{'step':50s} {'s':>7s} {'/floor':>7s}")
    for name, s in share_rows(res, parts):
        print(f"{name:50s} {s:7.1f} {s / floor:7.2f}")
    if res["pose_error"]:
        print(f"median camera-centre error {res['pose_error']['trans_mm_median']:.3f} mm")


def main() -> None:
    """Time one reconstruction; prints the table and writes ``--out``."""
    ap = argparse.ArgumentParser(prog=f"python -m {__spec__.name}", description=__doc__.splitlines()[0])
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--panicle", default=None, help="panicle id (default: the dataset's first)")
    ap.add_argument("--variant", default="ours")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default=str(RESULTS / "perf_reconstruct.json"))
    args = ap.parse_args()
    pid = args.panicle or sorted(p.name for p in args.dataset.iterdir() if p.is_dir())[0]
    load_before = os.getloadavg()
    res = reconstruct_once(args.dataset, pid, args.variant, args.jobs)
    parts = stereo_parts(load_panicle(args.dataset / pid))
    n_frames = parts["n_frames"]
    print_result(args.dataset, pid, args.variant, args.jobs, n_frames, res, parts)
    write_json(
        Path(args.out),
        {
            "dataset": str(args.dataset),
            "panicle": pid,
            "variant": args.variant,
            "jobs": args.jobs,
            "cpu_count": os.cpu_count(),
            "machine": machine(load_before),
            "git_commit": git_commit(),
            "n_frames": n_frames,
            "floor": asdict(FLOOR),
            "ratio_to_floor": res["wall_s"] / parts["floor_s"],
            **res,
            "stereo_parts": parts,
        },
    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
