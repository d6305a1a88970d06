"""Benchmark of ``panicle import coco`` on full-size photos: polygon seeds on 18 MP frames.

    python -m bench.perf.coco [--frames 10] [--width 4896] [--height 3672] [--instances 890]
        [--repeats 3] [--no-reference] [--seed 0] [--out bench/results/perf_coco.json]

Writes, once, into a temporary folder: a monocular panicle (``calib.json``, ``poses.json`` and gray
``left/<id>.png`` photos, of which the importer reads only the headers) and a COCO instances file of
``--instances`` star-shaped polygon seeds 40-80 px across, spread over the frames.  It then times
:func:`reconstruct.io.import_coco` on it (``--repeats`` times) and, as the reference, the same import
with each frame's mask made the full-frame way (:func:`full_frame_mask`: every annotation decoded by
pycocotools over the whole frame, as the COCO API's ``annToMask``, and assigned where it is set), in
the same process, so that the ratio compares like with like.  Both must write the same masks.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import os
import statistics
import tempfile
import time
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from pycocotools import mask as mask_utils

from bench.perf import RESULTS
from reconstruct import camera as cam
from reconstruct.io import Calibration, import_coco, write_json, write_png, write_poses
from reconstruct.io import coco as coco_module

SEED_DIAMETER_PX = (40.0, 80.0)
"""Range of the seeds' longer axis, pixels (a seed spans 40-80 px on an 18 MP photo)."""


def seed_polygon(rng: np.random.Generator, width: int, height: int) -> list[float]:
    """One seed's outline, flattened ``[x0, y0, x1, y1, ...]``: a jittered ellipse of 16-32 vertices.

    Its longer axis is drawn from :data:`SEED_DIAMETER_PX`, its aspect from 0.5-0.9, its turn at
    random; the centre anywhere in the image, so that some seeds cross a border.
    """
    n = int(rng.integers(16, 33))
    a = rng.uniform(*SEED_DIAMETER_PX) / 2
    b = a * rng.uniform(0.5, 0.9)
    turn = rng.uniform(0, np.pi)
    t = np.sort(rng.uniform(0, 2 * np.pi, n))
    r = rng.uniform(0.9, 1.0, n)
    x, y = a * r * np.cos(t), b * r * np.sin(t)
    cx, cy = rng.uniform(0, width), rng.uniform(0, height)
    xs = cx + x * np.cos(turn) - y * np.sin(turn)
    ys = cy + x * np.sin(turn) + y * np.cos(turn)
    return np.round(np.stack([xs, ys], axis=1), 2).ravel().tolist()


def write_case(root: Path, frames: int, width: int, height: int, instances: int, seed: int) -> Path:
    """Write the panicle folder ``root/p000`` and ``root/seeds.json``; returns the COCO file's path."""
    rng = np.random.default_rng(seed)
    panicle = root / "p000"
    f = 0.9 * width
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]])
    write_json(panicle / "calib.json", Calibration(width, height, K, None, None).to_json())
    ids = [f"{k:03d}" for k in range(frames)]
    angles = np.linspace(0, 2 * np.pi, frames, endpoint=False)
    poses = [cam.look_at([0.3 * np.cos(a), 0.3 * np.sin(a), 0.1], [0, 0, 0]) for a in angles]
    write_poses(panicle / "poses.json", ids, np.stack(poses))
    photo = np.full((height, width), 90, dtype=np.uint8)
    for fid in ids:
        write_png(panicle / "left" / f"{fid}.png", photo)
    images = [
        {"id": k, "file_name": f"images/{fid}.jpg", "width": width, "height": height}
        for k, fid in enumerate(ids)
    ]
    anns = [
        {
            "id": n + 1,
            "image_id": int(n * frames // instances),
            "category_id": 1,
            "segmentation": [seed_polygon(rng, width, height)],
            "score": round(float(rng.uniform(0.3, 1.0)), 4),
            "iscrowd": 0,
        }
        for n in range(instances)
    ]
    coco = root / "seeds.json"
    write_json(coco, {"images": images, "annotations": anns, "categories": [{"id": 1, "name": "seed"}]})
    return coco


def full_frame_mask(
    annotations: Path, anns: list[dict], image: str | None, size: tuple[int, int]
) -> tuple[np.ndarray, dict[str, float]]:
    """The reference for ``reconstruct.io.coco._frame_mask`` (polygons only): full-frame masks.

    Each annotation is decoded by pycocotools over the whole (h, w) frame and assigned where it is
    set, later over earlier: work that grows with the frame size times the number of annotations.
    """
    h, w = size
    mask = np.zeros(size, dtype=np.uint16)
    scores: dict[str, float] = {}
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"__array__ implementation", category=DeprecationWarning)
        for k, ann in enumerate(anns, start=1):
            rle = mask_utils.merge(mask_utils.frPyObjects(ann["segmentation"], h, w))
            mask[mask_utils.decode(rle).astype(bool)] = k
            scores[str(k)] = float(ann.get("score", 1.0))
    return mask, scores


@contextlib.contextmanager
def reference_masks() -> Iterator[None]:
    """Within the block, :func:`import_coco` makes each frame's mask with :func:`full_frame_mask`."""
    original = coco_module._frame_mask
    coco_module._frame_mask = full_frame_mask
    try:
        yield
    finally:
        coco_module._frame_mask = original


def timed_import(coco: Path, panicle: Path) -> tuple[float, dict[str, str]]:
    """Seconds of one ``import_coco`` (replacing the masks) and the SHA-256 of each mask it wrote."""
    t0 = time.perf_counter()
    import_coco(coco, panicle, replace=True)
    dt = time.perf_counter() - t0
    digests = {
        p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted((panicle / "masks").iterdir())
    }
    return dt, digests


def main() -> None:
    """Time the import (and the full-frame reference); prints the table and writes ``--out``."""
    ap = argparse.ArgumentParser(prog=f"python -m {__spec__.name}", description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--width", type=int, default=4896)
    ap.add_argument("--height", type=int, default=3672)
    ap.add_argument("--instances", type=int, default=890)
    ap.add_argument("--repeats", type=int, default=3, help="timed imports (default 3)")
    ap.add_argument("--no-reference", action="store_true", help="skip the full-frame reference (slow)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(RESULTS / "perf_coco.json"))
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        coco = write_case(Path(tmp), args.frames, args.width, args.height, args.instances, args.seed)
        setup = time.perf_counter() - t0
        panicle = Path(tmp) / "p000"
        runs = [timed_import(coco, panicle) for _ in range(args.repeats)]
        times = [dt for dt, _ in runs]
        reference_s = None
        if not args.no_reference:
            with reference_masks():
                reference_s, reference_digests = timed_import(coco, panicle)
            if reference_digests != runs[0][1]:
                raise SystemExit("the import and the full-frame reference wrote different masks")
    mp = args.width * args.height / 1e6
    print(
        f"{args.instances} polygon instances on {args.frames} frames of {args.width}x{args.height} "
        f"({mp:.1f} MP); case written in {setup:.1f} s; {os.cpu_count()} cores"
    )
    print(f"{'import':28s} {'median s':>9s} {'min s':>7s} {'max s':>7s}")
    print(f"{'import_coco':28s} {statistics.median(times):9.2f} {min(times):7.2f} {max(times):7.2f}")
    if reference_s is not None:
        print(f"{'full-frame reference':28s} {reference_s:9.2f} {reference_s:7.2f} {reference_s:7.2f}")
        print(f"speed-up (reference / median): {reference_s / statistics.median(times):.1f}x, same masks")
    write_json(
        Path(args.out),
        {
            "frames": args.frames,
            "width": args.width,
            "height": args.height,
            "instances": args.instances,
            "seed": args.seed,
            "cpu_count": os.cpu_count(),
            "import_s": times,
            "median_s": statistics.median(times),
            "reference_s": reference_s,
            "same_masks": None if reference_s is None else True,
        },
    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
