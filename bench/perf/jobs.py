"""Benchmark of ``--jobs``: wall time of the same ablation with 1 and with N worker processes.

    python -m bench.perf.jobs DATASET [--panicles 4] [--variants ours,arm-kinematics] \
        [--jobs 1,2] [--out bench/results/perf_jobs.json]

Each configuration runs ``panicle ablate DATASET --out FRESH --own-segmentation``
in a subprocess on a fresh run folder (stereo, segmentation, registration,
fusion, counting and scoring all included; nothing cached), so the times are
what a user waits. The tables of every configuration are compared byte for
byte: parallel runs must give the same ``ablation.csv`` as the serial one.

``--jobs 1`` runs in-process with the libraries' own threading (OpenCV,
torch, BLAS, llvmpipe may use every core for parts of the work); ``--jobs N``
starts N single-threaded workers. The speed-up therefore measures what a user
gains by asking for N workers, not ideal process scaling.

The machine's own ceiling is measured first: the same pure-Python loop run
N times in one process and once in each of N processes. Virtual machines
often give less than N x (shared physical cores, SMT siblings, a shared
power budget); the harness's speed-up is reported beside that ceiling.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.perf import REPOSITORY, RESULTS
from reconstruct.io import write_json


def run_once(
    dataset: Path, panicles: list[str], variants: str, jobs: int, workdir: Path
) -> tuple[float, bytes]:
    """``panicle ablate`` with ``--jobs jobs`` into a fresh folder: its wall time and ``ablation.csv``."""
    out = workdir / f"jobs{jobs}"
    cmd = [
        sys.executable,
        "-m",
        "bench.cli",
        "ablate",
        str(dataset),
        "--out",
        str(out),
        "--own-segmentation",
        "--variants",
        variants,
        "--jobs",
        str(jobs),
    ]
    for p in panicles:
        cmd += ["--panicle", p]
    env = dict(os.environ, PYOPENGL_PLATFORM="osmesa", TQDM_DISABLE="1")
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=REPOSITORY, env=env, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0, (out / "ablation.csv").read_bytes()


def _spin(n: int) -> int:
    s = 0
    for i in range(n):
        s += i * i % 7
    return s


def hardware_ceiling(jobs: int, n: int = 20_000_000, repeats: int = 3) -> float:
    """Best-of-``repeats`` speed-up of ``jobs`` processes over one on CPU-bound pure Python."""
    best = 0.0
    with mp.get_context("spawn").Pool(jobs) as pool:
        pool.map(_spin, [1000] * jobs)  # workers started
        for _ in range(repeats):
            t0 = time.perf_counter()
            for _ in range(jobs):
                _spin(n)
            serial = time.perf_counter() - t0
            t0 = time.perf_counter()
            pool.map(_spin, [n] * jobs)
            best = max(best, serial / (time.perf_counter() - t0))
    return best


def main() -> None:
    """Time the ablation at each ``--jobs``; prints the table and writes ``--out``."""
    ap = argparse.ArgumentParser(prog=f"python -m {__spec__.name}", description=__doc__.splitlines()[0])
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--panicles", type=int, default=4, help="the first N panicles of the dataset")
    ap.add_argument("--variants", default="ours,arm-kinematics")
    ap.add_argument("--jobs", default="1,2")
    ap.add_argument("--out", default=str(RESULTS / "perf_jobs.json"))
    args = ap.parse_args()
    pids = sorted(p.name for p in args.dataset.iterdir() if p.is_dir())[: args.panicles]
    jobs = [int(j) for j in args.jobs.split(",")]
    rows = []
    ceiling = {j: (1.0 if j == 1 else hardware_ceiling(j)) for j in jobs}
    with tempfile.TemporaryDirectory(prefix="perf_jobs_") as tmp:
        ref = None
        for j in jobs:
            wall, table = run_once(args.dataset, pids, args.variants, j, Path(tmp))
            same = ref is None or table == ref
            ref = table if ref is None else ref
            rows.append({"jobs": j, "wall_s": wall, "same_table": same})
    t1 = rows[0]["wall_s"]
    print(f"{'jobs':>4s} {'wall s':>8s} {'speed-up':>9s} {'machine ceiling':>16s} {'same table':>11s}")
    for r in rows:
        r["speedup"] = t1 / r["wall_s"]
        r["hardware_ceiling"] = ceiling[r["jobs"]]
        print(
            f"{r['jobs']:4d} {r['wall_s']:8.1f} {r['speedup']:8.2f}x {r['hardware_ceiling']:15.2f}x "
            f"{str(r['same_table']):>11s}"
        )
    write_json(
        Path(args.out),
        {
            "dataset": str(args.dataset),
            "panicles": pids,
            "variants": args.variants,
            "cpu_count": os.cpu_count(),
            "rows": rows,
        },
    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
