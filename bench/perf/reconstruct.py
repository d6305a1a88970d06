"""Benchmark of one reconstruction: wall time of ``panicle reconstruct`` and its stage times.

    python -m bench.perf.reconstruct DATASET [--panicle ID] [--variant ours] [--jobs 2] \
        [--out bench/results/perf_reconstruct.json]

Runs ``panicle reconstruct DATASET --out FRESH --panicle ID --variant V --jobs N --no-score``
in a subprocess on a fresh run folder (stereo, registration, fusion, counting
and the ground-truth comparison included; nothing cached), so the time is what
a user waits, then reads the stage times the harness logged and the unit's
``timing.json``. For the paper tier (one panicle, 86 stereo pairs at
1440x1080)::

    panicle synth DS --tier paper --panicles 1
    python -m bench.perf.reconstruct DS
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.experiments.executor import log as executor_log
from bench.perf import REPOSITORY, RESULTS
from reconstruct.io import write_json

STAGE_LINE = re.compile(re.escape(executor_log.name) + r": (\w+): (\d+) unit\(s\) in ([0-9.]+) s")
"""The line :func:`bench.experiments.run_units` logs at the end of a stage: its name, units, seconds."""


def reconstruct_once(dataset: Path, pid: str, variant: str, jobs: int) -> dict:
    """``panicle reconstruct`` of one panicle x variant into a fresh folder: wall time, stage times, files."""
    with tempfile.TemporaryDirectory(prefix="perf_reconstruct_") as tmp:
        run = Path(tmp) / "run"
        cmd = [sys.executable, "-m", "bench.cli", "reconstruct", str(dataset), "--out", str(run)]
        cmd += ["--panicle", pid, "--variant", variant, "--jobs", str(jobs), "--no-score"]
        env = dict(os.environ, PYOPENGL_PLATFORM="osmesa", TQDM_DISABLE="1")
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=REPOSITORY, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            sys.stderr.write(proc.stderr[-2000:])
            raise SystemExit(f"panicle reconstruct failed with exit code {proc.returncode}")
        pose = run / pid / variant / "pose_error.json"
        return {
            "wall_s": wall,
            "stages_s": {
                m.group(1): float(m.group(3)) for m in STAGE_LINE.finditer(proc.stderr + proc.stdout)
            },
            "timing_s": json.loads((run / pid / variant / "timing.json").read_text()),
            "pose_error": json.loads(pose.read_text()) if pose.is_file() else None,
        }


def print_result(dataset: Path, pid: str, variant: str, jobs: int, n_frames: int, res: dict) -> None:
    """The table: wall time, the harness's stages, the unit's own stage times, the pose error."""
    print(f"{dataset / pid}: {n_frames} frames, variant {variant}, --jobs {jobs}")
    print(f"{'step':28s} {'s':>7s}")
    print(f"{'wall (whole command)':28s} {res['wall_s']:7.1f}")
    for k, v in res["stages_s"].items():
        print(f"{'stage ' + k:28s} {v:7.1f}")
    for k, v in res["timing_s"].items():
        print(f"{'  ' + k:28s} {v:7.1f}")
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
    res = reconstruct_once(args.dataset, pid, args.variant, args.jobs)
    n_frames = len([p for p in (args.dataset / pid).glob("left/*") if p.is_file()])
    print_result(args.dataset, pid, args.variant, args.jobs, n_frames, res)
    write_json(
        Path(args.out),
        {
            "dataset": str(args.dataset),
            "panicle": pid,
            "variant": args.variant,
            "jobs": args.jobs,
            "cpu_count": os.cpu_count(),
            "n_frames": n_frames,
            **res,
        },
    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
