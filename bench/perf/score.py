"""Profile of scoring one panicle: time per stage, each beside the floors measured in the same run.

    python -m bench.perf.score [--points 1000000] [--reps 3] [--renderers surfel]
                               [--out bench/results/perf_score.json]
    python -m bench.perf.score --panicle DATASET/ID --cloud RUN/ID/VARIANT/cloud.ply

Without ``--panicle`` the panicle is the 85-view double ring of :mod:`bench.perf.render` (a 1M-point
cloud of textured seeds, its photos and seed masks splat renders of the cloud, K = 10 seeds per
image), written as a dataset panicle folder (PNG photos and uint16 masks) and a cloud PLY with a
source frame per point.  Measured, on one machine in one run:

* **floors**: decoding the panicle's left images and seed masks once (``decode``, what any score
  must read), reading the cloud file, and projecting every point of the cloud once into every
  camera (``project``: one float32 matrix product and division per view, the least a renderer of
  the whole cloud does);
* ``score_panicle`` from memory (photos and masks already decoded) and from the PNG files, with and
  without leave-one-view-out, the median of ``--reps`` calls;
* the stages of one PNG score with leave-one-view-out (reading, sampling, the renderer's per-cloud
  data, rendering the windows, plain and left-one-view-out, cutting the photo crops, comparing the
  seeds), timed by wrapping the functions ``score_panicle`` calls; reading and sampling run in the
  reader threads, beside the rest;
* with ``--renderers``, the same scores with other renderers (once each, from memory);
* the whole ``panicle score --cloud --panicle`` command (leave-one-view-out on, the default renderer)
  in a fresh process: what a user waits, imports included.

Prints a table of seconds and each as a multiple of the decode floor, and writes JSON with the
machine, the load average and the versions.  Seeded.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import logging
import os
import statistics
import sys
import tempfile
import threading
import time
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

import metrics.panicle_score as ps
from bench.perf import RESULTS, machine, timed_command
from bench.perf.render import make_panicle, write_panicle
from metrics.panicle_score import PanicleScore, ScoreConfig, score_panicle
from metrics.render.splat import SplatRenderer
from reconstruct.camera import invert
from reconstruct.io import load_panicle, read_cloud, write_json, write_ply
from reconstruct.provenance import git_commit, versions

log = logging.getLogger("perf_score")

STAGES = (
    ("read", "decode the left image, seed mask and scores (reader threads)"),
    ("sample", "sample the seeds (reader threads)"),
    ("prepare", "check the inputs, build the renderer's per-cloud data"),
    ("render", "render the seed windows"),
    ("render_lovo", "render them leaving the view's points out"),
    ("crops", "cut the photo crops"),
    ("compare", "compare all seeds (stacked)"),
)
"""The stages :func:`profile_stages` times, in the order of a score, with what each does."""

LOADERS = ("load_left", "load_mask", "load_scores", "load_object")
"""The panicle's methods timed as ``read`` (those its class has)."""


class _Timers:
    """Seconds summed per stage, from any thread."""

    def __init__(self):
        self.seconds: dict[str, float] = defaultdict(float)
        self._lock = threading.Lock()

    def wrap(self, name: str, fn):
        @functools.wraps(fn)
        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                with self._lock:
                    self.seconds[name] += time.perf_counter() - t0

        return timed


@contextlib.contextmanager
def _patched(obj, name: str, value) -> Iterator[None]:
    """``setattr(obj, name, value)`` inside the block."""
    before = getattr(obj, name)
    setattr(obj, name, value)
    try:
        yield
    finally:
        setattr(obj, name, before)


def _timed_patch(timers: _Timers, obj, name: str, stage: str):
    return _patched(obj, name, timers.wrap(stage, getattr(obj, name)))


def profile_stages(panicle, cloud, cfg: ScoreConfig) -> tuple[dict[str, float], float, PanicleScore]:
    """Seconds per stage of one ``score_panicle`` call (:data:`STAGES`), its wall time and its score."""
    timers = _Timers()
    render = ps.patch_windows

    def windows(renderer, cloud_, camera, T, seeds, exclude_label=None):
        stage = "render" if exclude_label is None else "render_lovo"
        return timers.wrap(stage, render)(renderer, cloud_, camera, T, seeds, exclude_label)

    with contextlib.ExitStack() as stack:
        kind = type(panicle)
        loaders = [(kind, n, "read") for n in LOADERS if hasattr(kind, n)]
        for obj, name, stage in (
            *loaders,
            (ps, "sample_seeds", "sample"),
            (ps, "_prepare_inputs", "prepare"),
            (SplatRenderer, "device_cloud", "prepare"),
            (ps, "photo_crops", "crops"),
            (ps, "score_seeds", "compare"),
        ):
            stack.enter_context(_timed_patch(timers, obj, name, stage))
        stack.enter_context(_patched(ps, "patch_windows", windows))
        t0 = time.perf_counter()
        score = score_panicle(cloud.points, cloud.colors, cloud.sources, panicle, None, cfg)
        wall = time.perf_counter() - t0
    return {name: timers.seconds.get(name, 0.0) for name, _ in STAGES}, wall, score


def decode_floor(panicle) -> float:
    """Seconds to decode every frame's left image, seed mask and scores once, in one thread."""
    t0 = time.perf_counter()
    for fid in panicle.frame_ids:
        panicle.load_left(fid)
        if panicle.has_masks:
            panicle.load_mask(fid)
            panicle.load_scores(fid)
    return time.perf_counter() - t0


def project_floor(points: np.ndarray, panicle) -> float:
    """Seconds to project every point of the cloud into every camera once (float32, one thread):
    ``(u z, v z, z) = A x + b`` and the two divisions, per view."""
    K = np.asarray(panicle.calib.K_left, dtype=np.float64)
    origin = points.mean(axis=0)
    xyz = torch.from_numpy(np.ascontiguousarray((points - origin).T.astype(np.float32)))
    t0 = time.perf_counter()
    for T in panicle.poses:
        Tcw = invert(T)
        A = torch.from_numpy((K @ Tcw[:3, :3]).astype(np.float32))
        b = torch.from_numpy((K @ (Tcw[:3, 3] + Tcw[:3, :3] @ origin)).astype(np.float32).reshape(3, 1))
        uvz = torch.addmm(b, A, xyz)
        uvz[0].div_(uvz[2])
        uvz[1].div_(uvz[2])
    return time.perf_counter() - t0


def median_score(panicle, cloud, cfg: ScoreConfig, reps: int) -> tuple[float, list[float], int]:
    """Median seconds of ``reps`` ``score_panicle`` calls (after one warm-up), all times, seeds."""
    s = score_panicle(cloud.points, cloud.colors, cloud.sources, panicle, None, cfg)
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        score_panicle(cloud.points, cloud.colors, cloud.sources, panicle, None, cfg)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times, s.n_seeds


def command_seconds(panicle_dir: Path, cloud_path: Path, out: Path) -> float:
    """Wall seconds of ``panicle score --cloud --panicle`` (leave-one-view-out on) in a fresh process."""
    args = ["score", "--cloud", str(cloud_path), "--panicle", str(panicle_dir), "--out", str(out)]
    return timed_command(args)[0]


def _bench_case(points: int, root: Path) -> tuple[Path, Path, object]:
    """Write the benchmark panicle (PNG photos and masks) and its cloud; returns the folder, the cloud
    file and the in-memory panicle."""
    memory, pts, cols, frame = make_panicle(points)
    folder = write_panicle(memory, root / "bench")
    cloud_path = write_ply(root / "cloud.ply", pts, cols, frame)
    return folder, cloud_path, memory


def measure(
    panicle_dir: Path, cloud_path: Path, memory, reps: int, tmp: Path, others: tuple[str, ...] = ()
) -> dict:
    """Every measurement of the module docstring, for one panicle folder and cloud file; ``others``
    names more renderers to score with (from memory where there is a memory panicle, else from PNG)."""
    t0 = time.perf_counter()
    cloud = read_cloud(cloud_path)
    read_cloud_s = time.perf_counter() - t0
    disk = load_panicle(panicle_dir, require_right=False)
    lovo_ok = cloud.sources is not None
    plain = ScoreConfig()
    lovo = ScoreConfig(leave_one_view_out=lovo_ok)
    sources = {"png": disk} | ({"memory": memory} if memory is not None else {})
    rows = []
    for source, p in sources.items():
        for name, cfg in (("plain", plain), ("lovo", lovo)):
            med, times, n = median_score(p, cloud, cfg, reps)
            rows.append({"source": source, "case": name, "seconds": med, "all": times, "n_seeds": n})
            log.info("score %s from %s: %.2f s (%d seeds)", name, source, med, n)
    for renderer in others:
        source = "memory" if memory is not None else "png"
        for name, cfg in (("plain", plain), ("lovo", lovo)):
            med, times, n = median_score(sources[source], cloud, replace(cfg, renderer=renderer), 1)
            row = {"source": source, "case": name, "renderer": renderer, "seconds": med, "n_seeds": n}
            rows.append(row | {"all": times})
            log.info("score %s with %s from %s: %.2f s", name, renderer, source, med)
    decode = min(decode_floor(disk) for _ in range(2))
    project = min(project_floor(cloud.points, disk) for _ in range(2))
    stages, wall, _ = profile_stages(disk, cloud, lovo)
    memory_stages = None
    if memory is not None:
        profile_stages(memory, cloud, lovo)  # warm
        st, w, _ = profile_stages(memory, cloud, lovo)
        memory_stages = {"stages_s": st, "wall_s": w}
    command = statistics.median(
        command_seconds(panicle_dir, cloud_path, tmp / "score.json") for _ in range(reps)
    )
    return {
        "panicle": str(panicle_dir),
        "views": len(disk.frame_ids),
        "points": len(cloud.points),
        "image": [disk.calib.width, disk.calib.height],
        "leave_one_view_out": lovo_ok,
        "floors_s": {"decode": decode, "read_cloud": read_cloud_s, "project": project},
        "score_s": rows,
        "stages_s": stages,
        "stages_wall_s": wall,
        "memory_stages": memory_stages,
        "command_s": command,
    }


def print_table(res: dict) -> None:
    """The floors, the scores, the stages and the command, each in seconds and × the decode floor."""
    decode = res["floors_s"]["decode"]

    def line(label: str, s: float) -> None:
        print(f"  {label:<58} {s:7.3f} s  {s / decode:5.2f}x decode")

    print(
        f"\nscore one panicle: {res['views']} views at {res['image'][0]}x{res['image'][1]}, "
        f"{res['points']} points ({res['panicle']})"
    )
    print("floors")
    line("decode the left images and seed masks once", decode)
    line("read the cloud file", res["floors_s"]["read_cloud"])
    line("project every point into every camera once", res["floors_s"]["project"])
    print("score_panicle (median)")
    for r in res["score_s"]:
        case = "leave-one-view-out" if r["case"] == "lovo" else "plain"
        line(f"{r.get('renderer', 'splat')} from {r['source']}, {case} ({r['n_seeds']} seeds)", r["seconds"])
    print(f"stages of one score from PNG, leave-one-view-out (wall {res['stages_wall_s']:.3f} s)")
    for name, what in STAGES:
        line(f"{name}: {what}", res["stages_s"][name])
    if res.get("memory_stages"):
        m = res["memory_stages"]
        print(f"stages of one score from memory, leave-one-view-out (wall {m['wall_s']:.3f} s)")
        for name, what in STAGES:
            line(f"{name}: {what}", m["stages_s"][name])
    print("the whole command")
    line("panicle score --cloud --panicle (a fresh process, imports included)", res["command_s"])


def main(argv: list[str] | None = None) -> int:
    """Profile the score; prints the table and writes ``--out``."""
    ap = argparse.ArgumentParser(prog=f"python -m {__spec__.name}", description=__doc__.split("\n\n")[0])
    ap.add_argument("--panicle", type=Path, help="a dataset panicle folder (default: the benchmark panicle)")
    ap.add_argument("--cloud", type=Path, help="its cloud file (PLY with a frame per point for LOVO)")
    ap.add_argument("--points", type=int, default=1_000_000, help="cloud size of the benchmark panicle")
    ap.add_argument("--reps", type=int, default=3, help="timed scores per case (median reported)")
    ap.add_argument(
        "--renderers",
        default="",
        help="more renderers to score with, comma separated (e.g. surfel; once each)",
    )
    ap.add_argument("--out", default=str(RESULTS / "perf_score.json"))
    args = ap.parse_args(argv)
    if (args.panicle is None) != (args.cloud is None):
        ap.error("give both --panicle and --cloud, or neither")
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    logging.getLogger("OpenGL").setLevel(logging.WARNING)
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="perf_score_") as tmp:
        tmp = Path(tmp)
        if args.panicle is None:
            folder, cloud_path, memory = _bench_case(args.points, tmp)
        else:
            folder, cloud_path, memory = args.panicle, args.cloud, None
        others = tuple(r for r in args.renderers.split(",") if r)
        res = measure(folder, cloud_path, memory, args.reps, tmp, others)
    print_table(res)
    result = {
        "benchmark": "perf_score",
        "machine": machine(load_before),
        "torch_threads_score": ScoreConfig().torch_threads,
        "versions": versions(),
        "git_commit": git_commit(),
        **res,
    }
    write_json(args.out, result)
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
