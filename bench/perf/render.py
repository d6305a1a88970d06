"""Benchmark of the renderers and of scoring one panicle.

    python -m bench.perf.render [--sizes 100000,1000000,3000000] [--reps 5]
                                [--splat-threads 1,2] [--out bench/results/perf_render.json]

1. ms per camera for each renderer (osmesa, splat, surfel, numpy) at each cloud size,
   1440 x 1080, point size 1 and 3 (surfel: its own disc sizes): the median of ``--reps``
   full renders of a prepared cloud (``prepare`` — validation, device copy, the torch
   renderers' Morton sort, the surfel renderer's normals and radii — is timed separately,
   once per cloud), plus the torch renderers' ``render_patches`` for 10 seed windows (what
   scoring needs).
2. :func:`make_panicle` and :func:`write_panicle` build the panicle of 85 views (double ring)
   whose photos and masks are renders of a 1M-point cloud, which :mod:`bench.perf.score` scores
   (the profile of scoring, stage by stage, beside its floors).

The cloud is a synthetic panicle: textured 4 mm seeds on a 6 x 20 cm spindle,
points shuffled (no helpful order).  Seeded; prints a table and writes JSON
with the machine, library versions, thread count and load average.
"""

from __future__ import annotations

import argparse
import logging
import os
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from bench.perf import RESULTS, machine
from metrics.render import RENDERERS, get_renderer, prepare_cloud, torch_threads
from metrics.render.registry import TORCH_BACKENDS
from reconstruct.camera import look_at, make_K
from reconstruct.io import Calibration, Frame, write_json, write_png
from reconstruct.provenance import git_commit, versions

log = logging.getLogger("perf_render")

WIDTH, HEIGHT = 1440, 1080
K_BENCH = make_K(1700.0, 1700.0, 719.5, 539.5)
VIEWS = 85
SEEDS = 3000


def panicle_cloud(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n points on SEEDS textured seed spheres (4 mm) on a spindle.

    Returns points (n, 3) metres, colours (n, 3) uint8 and the seed id (1..SEEDS) of each point.
    """
    rng = np.random.default_rng(seed)
    th = rng.uniform(0, 2 * np.pi, SEEDS)
    z = rng.uniform(-0.1, 0.1, SEEDS)
    r = 0.03 * np.sqrt(1 - (z / 0.11) ** 2)
    centres = np.stack([r * np.cos(th), r * np.sin(th), z], axis=1)
    owner = rng.integers(0, SEEDS, n)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pts = centres[owner] + 0.004 * d
    base = rng.uniform(0.4, 1.0, (SEEDS, 3))
    shade = 0.35 + 0.65 * (0.5 + 0.5 * d[:, 2])
    cols = np.clip(base[owner] * shade[:, None] * 255, 0, 255).astype(np.uint8)
    return pts, cols, owner + 1


def ring_poses(n: int = VIEWS, dist: float = 0.4) -> np.ndarray:
    """Double ring of n cameras around the spindle (alternating heights +-4 cm)."""
    poses = []
    for i in range(n):
        a = 2 * np.pi * i / n
        hgt = 0.04 if i % 2 else -0.04
        poses.append(look_at([dist * np.cos(a), dist * np.sin(a), hgt], [0.0, 0.0, hgt]))
    return np.stack(poses)


def timed(fn, reps: int) -> tuple[float, list[float]]:
    """Median and all of ``reps`` timed calls of ``fn`` (seconds), after one warm-up call."""
    fn()  # warm-up (allocations, GL context, lazy imports)
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def time_renderer(
    name: str, threads: int | None, k: int, pts: np.ndarray, cols: np.ndarray, reps: int
) -> dict:
    """One case: ``prepare`` once, then the median of ``reps`` full renders (for splat also of 10 patches)."""
    T = ring_poses()[0]
    centres = np.stack(
        [np.full(10, WIDTH // 2) + np.arange(10) * 7 - 35, np.linspace(200, 880, 10)], axis=1
    ).astype(int)
    with torch_threads(threads):
        r = get_renderer(name, point_size=k)
        t0 = time.perf_counter()
        cloud = prepare_cloud(pts, cols)
        if name == "splat":
            r.device_cloud(cloud)  # device copy + Morton order, once per cloud
        elif name == "surfel":
            r.device_surfels(cloud)  # neighbours, normals, radii, Morton order: once per cloud
        prep = time.perf_counter() - t0
        med, times = timed(lambda: r.render(cloud, None, K_BENCH, T, WIDTH, HEIGHT), reps)
        row = {
            "renderer": name,
            "torch_threads": threads,
            "points": len(pts),
            "point_size": k,
            "ms_median": med * 1e3,
            "ms_all": [t * 1e3 for t in times],
            "prepare_s": prep,
        }
        if name in TORCH_BACKENDS:
            pm, _ = timed(lambda: r.render_patches(cloud, None, K_BENCH, T, WIDTH, HEIGHT, centres, 20), reps)
            row["patches10_ms_median"] = pm * 1e3
    return row


def bench_renderers(sizes: list[int], reps: int, names: list[str], splat_threads: list[int]) -> list[dict]:
    """:func:`time_renderer` for every cloud size x renderer (x torch threads for splat) x point size 1, 3."""
    rows = []
    for n in sizes:
        pts, cols, _ = panicle_cloud(n)
        for name in names:
            for threads in splat_threads if name in TORCH_BACKENDS else [None]:
                for k in (1,) if name == "surfel" else (1, 3):
                    row = time_renderer(name, threads, k, pts, cols, reps)
                    rows.append(row)
                    thr = f" ({threads} threads)" if threads else ""
                    log.info("%s%s n=%d k=%d: %.1f ms", name, thr, n, k, row["ms_median"])
    return rows


@dataclass
class MemoryPanicle:
    """An in-memory stand-in for :class:`reconstruct.io.Panicle` (the attributes score_panicle uses)."""

    id: str
    root: str
    calib: Calibration
    frames: tuple
    left: dict
    masks: dict
    scores: dict
    has_masks: bool = True

    @property
    def frame_ids(self):
        return [f.id for f in self.frames]

    @property
    def poses(self):
        return np.stack([f.T_world_cam for f in self.frames])

    def load_left(self, fid):
        return self.left[fid]

    def load_mask(self, fid):
        return self.masks[fid]

    def load_scores(self, fid):
        return self.scores[fid]


def make_panicle(n: int) -> tuple[MemoryPanicle, np.ndarray, np.ndarray, np.ndarray]:
    """A panicle whose photos and masks are splat renders of an ``n``-point cloud; the cloud's points,
    colours and a random source frame per point."""
    pts, cols, ids = panicle_cloud(n, seed=1)
    poses = ring_poses()
    r = get_renderer("splat", point_size=2)
    cloud = prepare_cloud(pts, cols)
    id_rgb = np.ascontiguousarray(ids.astype("<u4").view(np.uint8).reshape(-1, 4)[:, :3])
    id_cloud = prepare_cloud(pts, id_rgb)
    frames, left, masks, scores = [], {}, {}, {}
    for i, T in enumerate(poses):
        fid = f"{i:03d}"
        frames.append(Frame(fid, T))
        left[fid] = r.render(cloud, None, K_BENCH, T, WIDTH, HEIGHT).rgb
        m = r.render(id_cloud, None, K_BENCH, T, WIDTH, HEIGHT).rgb.astype(np.uint16)
        masks[fid] = m[..., 0] + 256 * m[..., 1]  # uint16, as a dataset's masks/ PNG decodes
        scores[fid] = {int(i): 0.9 for i in np.unique(masks[fid]) if i}
    calib = Calibration(WIDTH, HEIGHT, K_BENCH, K_BENCH, np.eye(4))
    frame_of_point = np.random.default_rng(2).integers(0, VIEWS, n)
    return (
        MemoryPanicle("bench", "<memory>", calib, tuple(frames), left, masks, scores),
        pts,
        cols,
        frame_of_point,
    )


def write_panicle(p: MemoryPanicle, root: Path) -> Path:
    """Write the in-memory panicle as a dataset v1 panicle folder (PNG photos and masks); returns it."""
    calib = {
        "width": WIDTH,
        "height": HEIGHT,
        "K_left": K_BENCH,
        "K_right": K_BENCH,
        "T_left_right": [[1, 0, 0, 0.05], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
    }
    write_json(root / "calib.json", calib)
    write_json(
        root / "poses.json", {"frames": [{"id": f.id, "T_world_cam": f.T_world_cam} for f in p.frames]}
    )
    for f in p.frames:
        write_png(root / "left" / f"{f.id}.png", p.left[f.id])
        write_png(root / "masks" / f"{f.id}.png", p.masks[f.id])
        write_json(root / "scores" / f"{f.id}.json", p.load_scores(f.id))
    return root


def print_tables(render_rows: list[dict]) -> None:
    """The render table (ms per camera per size and renderer)."""
    sizes = sorted({r["points"] for r in render_rows})
    cols = []  # (label, renderer, threads)
    for r in render_rows:
        key = (
            r["renderer"] + (f" {r['torch_threads']}t" if r["torch_threads"] else ""),
            r["renderer"],
            r["torch_threads"],
        )
        if key not in cols:
            cols.append(key)
    print(f"\nms per camera, {WIDTH}x{HEIGHT}, median (point size 1 / 3); splat Nt = N torch threads")
    print(
        f"{'points':>10} "
        + " ".join(f"{c[0]:>17}" for c in cols)
        + f" {'splat 10 patches':>17} {'osmesa/splat':>14}"
    )
    for n in sizes:
        get = {
            (r["renderer"], r["torch_threads"], r["point_size"]): r for r in render_rows if r["points"] == n
        }
        cells = []
        for _, name, th in cols:
            a, b = get.get((name, th, 1)), get.get((name, th, 3))
            if a and b:
                cells.append(f"{a['ms_median']:7.1f} / {b['ms_median']:7.1f}")
            elif a:  # surfel: one size (its discs are sized from the cloud)
                cells.append(f"{a['ms_median']:7.1f} / {'-':>7}")
            else:
                cells.append(f"{'-':>17}")
        fastest = min(
            (th for _, nm, th in cols if nm == "splat"),
            default=None,
            key=lambda t: get[("splat", t, 1)]["ms_median"],
        )
        patches = ratio = ""
        if fastest is not None:
            patches = " / ".join(f"{get['splat', fastest, k]['patches10_ms_median']:5.1f}" for k in (1, 3))
            if ("osmesa", None, 1) in get:
                ratio = " / ".join(
                    f"{get['osmesa', None, k]['ms_median'] / get['splat', fastest, k]['ms_median']:5.1f}x"
                    for k in (1, 3)
                )
        print(f"{n:>10} " + " ".join(cells) + f" {patches:>17} {ratio:>14}")
        for th in sorted({t for _, nm, t in cols if nm == "surfel"}, key=str):
            sf, sp = get.get(("surfel", th, 1)), get.get(("splat", th, 1))
            if sf and sp:
                x = sf["ms_median"] / sp["ms_median"]
                print(
                    f"{'':>10} surfel {th}t: {sf['ms_median']:.1f} ms full ({x:.1f}x splat), "
                    f"{sf['patches10_ms_median']:.1f} ms for 10 patches, prepare {sf['prepare_s']:.2f} s"
                )


def main(argv: list[str] | None = None) -> int:
    """Time the renderers and the score; prints the tables and writes ``--out``."""
    ap = argparse.ArgumentParser(prog=f"python -m {__spec__.name}", description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="100000,1000000,3000000", help="cloud sizes, comma separated")
    ap.add_argument("--reps", type=int, default=5, help="timed renders per case (median reported)")
    ap.add_argument("--renderers", default=",".join(RENDERERS), help="renderers to time")
    ap.add_argument(
        "--splat-threads", default="1,2", help="torch intra-op thread counts to time the splat renderer with"
    )
    ap.add_argument("--out", default=str(RESULTS / "perf_render.json"))
    args = ap.parse_args(argv)
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")  # before the osmesa renderer imports OpenGL
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    logging.getLogger("OpenGL").setLevel(logging.WARNING)  # PyOpenGL logs "Platform import failed" at exit
    names = [n for n in args.renderers.split(",") if n]
    sizes = [int(float(s)) for s in args.sizes.split(",") if s]
    load_before = os.getloadavg()
    render_rows = bench_renderers(
        sizes, args.reps, names, [int(t) for t in args.splat_threads.split(",") if t]
    )
    print_tables(render_rows)
    result = {
        "benchmark": "perf_render",
        "image": [WIDTH, HEIGHT],
        "reps": args.reps,
        "machine": machine(load_before) | {"cuda": torch.cuda.is_available()},
        "versions": versions(),
        "git_commit": git_commit(),
        "render": render_rows,
    }
    write_json(args.out, result)
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
