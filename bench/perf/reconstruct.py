"""Benchmark of one reconstruction: wall time of ``panicle reconstruct`` and its stage times.

    .venv/bin/python bench/perf_reconstruct.py DATASET [--panicle ID] [--variant ours] [--jobs 2] \
        [--out bench/results/perf_reconstruct.json]

Runs ``panicle reconstruct DATASET --out FRESH --panicle ID --variant V --jobs N --no-score``
in a subprocess on a fresh run folder (stereo, registration, fusion, counting
and the ground-truth comparison included; nothing cached), so the time is what
a user waits, then reads the stage times the harness logged and the unit's
``timing.json``. For the paper tier (one panicle, 86 stereo pairs at
1440x1080)::

    panicle synth DS --tier paper --panicles 1
    .venv/bin/python bench/perf_reconstruct.py DS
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from reconstruct.io import write_json

STAGE_LINE = re.compile(r"bench\.harness: (\w+): (\d+) unit\(s\) in ([0-9.]+) s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--panicle", default=None, help="panicle id (default: the dataset's first)")
    ap.add_argument("--variant", default="ours")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default="bench/results/perf_reconstruct.json")
    args = ap.parse_args()
    pid = args.panicle or sorted(p.name for p in args.dataset.iterdir() if p.is_dir())[0]
    with tempfile.TemporaryDirectory(prefix="perf_reconstruct_") as tmp:
        run = Path(tmp) / "run"
        cmd = [
            sys.executable,
            "-m",
            "bench.cli",
            "reconstruct",
            str(args.dataset),
            "--out",
            str(run),
            "--panicle",
            pid,
            "--variant",
            args.variant,
            "--jobs",
            str(args.jobs),
            "--no-score",
        ]
        env = dict(os.environ, PYOPENGL_PLATFORM="osmesa", TQDM_DISABLE="1")
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            sys.stderr.write(proc.stderr[-2000:])
            raise SystemExit(f"panicle reconstruct failed with exit code {proc.returncode}")
        stages = {m.group(1): float(m.group(3)) for m in STAGE_LINE.finditer(proc.stderr + proc.stdout)}
        timing = json.loads((run / pid / args.variant / "timing.json").read_text())
        pose = run / pid / args.variant / "pose_error.json"
        pose_error = json.loads(pose.read_text()) if pose.is_file() else None
    n_frames = len([p for p in (args.dataset / pid).glob("left/*") if p.is_file()])
    print(f"{args.dataset / pid}: {n_frames} frames, variant {args.variant}, --jobs {args.jobs}")
    print(f"{'step':28s} {'s':>7s}")
    print(f"{'wall (whole command)':28s} {wall:7.1f}")
    for k, v in stages.items():
        print(f"{'stage ' + k:28s} {v:7.1f}")
    for k, v in timing.items():
        print(f"{'  ' + k:28s} {v:7.1f}")
    if pose_error:
        print(f"median camera-centre error {pose_error['trans_mm_median']:.3f} mm")
    write_json(
        Path(args.out),
        {
            "dataset": str(args.dataset),
            "panicle": pid,
            "variant": args.variant,
            "jobs": args.jobs,
            "cpu_count": os.cpu_count(),
            "n_frames": n_frames,
            "wall_s": wall,
            "stages_s": stages,
            "timing_s": timing,
            "pose_error": pose_error,
        },
    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
