"""The stereo stage taken apart, and the floor it is measured against: one plain SGBM pass per pair.

    python -m bench.perf.stereo DATASET [--panicle ID] [--out bench/results/perf_stereo.json]

For every stereo pair of one panicle, in one process:

* **decode**: reading both PNGs once (:meth:`reconstruct.io.Panicle.load_left`, ``load_right``:
  the same checked decoder the pipeline uses);
* **the floor**: one plain full-frame OpenCV SGBM pass over the decoded colour pair (RGB, as the
  pipeline matches), ``cv2.StereoSGBM_create(minDisparity=0, numDisparities=128, blockSize=5)``
  with every other parameter OpenCV's default (``MODE_SGBM``), ``cv2.setNumThreads(2)``
  (:data:`FLOOR`); the images are decoded before the clock starts;
* **the stereo stage's parts**, on one OpenCV thread as the pipeline's workers run
  (:func:`bench.experiments.executor` sets 1): the seed instances (the dataset's masks and scores),
  rectification, the matching region (:func:`reconstruct.stereo.roi`), the left SGBM pass, the
  mirrored right pass, the LR check, triangulation and labelling
  (:func:`reconstruct.frames.frame_cloud` with the disparity given), and writing the cache file and
  its record; then the 2D count baseline (``count2d.json``), which the stage makes once per panicle.

The parts repeat :func:`reconstruct.stereo.disparity_in_roi` step by step; the first frame's
disparity is checked against it, so that the benchmark times what the pipeline does.
:func:`bench.perf.reconstruct` runs this beside a whole ``panicle reconstruct`` and prints every
stage as a share of the floor.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from bench.perf import RESULTS
from reconstruct.camera import depth_range
from reconstruct.config import PipelineConfig
from reconstruct.count.count2d import count2d
from reconstruct.frames import frame_cloud, save_frame_cloud
from reconstruct.io import Panicle, load_panicle, write_json
from reconstruct.rectify import rectify_pair
from reconstruct.segment import frame_instances
from reconstruct.stereo import bright_pixels, disparity_in_roi, lr_check, match_columns, roi, sgbm_matcher
from reconstruct.units import RECORD_SUFFIX, write_record


@dataclass(frozen=True)
class Floor:
    """The plain SGBM pass the reconstruction is measured against (issue 23)."""

    num_disparities: int = 128
    """Disparities searched, ``[0, 128)``."""
    block_size: int = 5
    """SGBM block side, pixels."""
    threads: int = 2
    """``cv2.setNumThreads`` while it runs."""


FLOOR = Floor()
"""The floor of issue 23's goal."""

PARTS = (
    "decode",
    "segment",
    "rectify",
    "roi",
    "sgbm_left",
    "sgbm_right",
    "lr_check",
    "triangulate",
    "write",
)
"""The per-frame parts of the stereo stage, in the order the pipeline runs them (``decode`` is also the
floor's decoding)."""


def stereo_parts(panicle: Panicle, config: PipelineConfig | None = None) -> dict:
    """Seconds of the floor, of decoding and of each part of the stereo stage, summed over the frames.

    Returns ``{"floor_s", "parts_s": {part: s}, "count2d_s", "n_frames", "roi": [...]}``, where
    ``roi`` holds each frame's matched region (rows, left and right columns) and ``floor`` is
    :data:`FLOOR` over every pair, the images decoded beforehand.
    """
    config = config or PipelineConfig()
    stereo = config.stereo
    if config.fit_depth_range:  # as reconstruct.frames.frame_clouds fits it
        stereo = stereo.for_calibration(panicle.calib, depth_range(panicle.poses))
    floor = cv2.StereoSGBM_create(
        minDisparity=0, numDisparities=FLOOR.num_disparities, blockSize=FLOOR.block_size
    )
    parts = dict.fromkeys(PARTS, 0.0)
    floor_s = 0.0
    regions = []
    threads = cv2.getNumThreads()
    with tempfile.TemporaryDirectory(prefix="perf_stereo_") as tmp:
        for i, fid in enumerate(panicle.frame_ids):
            t = time.perf_counter()
            left, right = panicle.load_left(fid), panicle.load_right(fid)
            parts["decode"] += time.perf_counter() - t
            cv2.setNumThreads(FLOOR.threads)
            t = time.perf_counter()
            floor.compute(left, right)
            floor_s += time.perf_counter() - t
            cv2.setNumThreads(1)
            _frame_parts(panicle, i, config, stereo, left, right, parts, regions, Path(tmp))
    cv2.setNumThreads(threads)
    t = time.perf_counter()
    count2d(panicle, config.segment)
    count2d_s = time.perf_counter() - t
    return {
        "floor_s": floor_s,
        "parts_s": parts,
        "count2d_s": count2d_s,
        "n_frames": len(panicle.frame_ids),
        "stereo": {"min_disparity": stereo.min_disparity, "num_disparities": stereo.num_disparities},
        "roi": regions,
    }


def _frame_parts(panicle, i, config, stereo, left, right, parts, regions, tmp: Path) -> None:
    """Add the seconds of each part of frame ``i`` to ``parts`` and its region to ``regions``."""
    fid = panicle.frame_ids[i]

    def tick(name: str, t0: float) -> float:
        now = time.perf_counter()
        parts[name] += now - t0
        return now

    t = time.perf_counter()
    seg = frame_instances(panicle, fid, config.segment)
    t = tick("segment", t)
    rect = rectify_pair(left, right, panicle.calib)
    t = tick("rectify", t)
    bright = bright_pixels(rect.left, stereo.min_intensity)
    region = roi(bright, bright_pixels(rect.right, stereo.min_intensity), stereo)
    t = tick("roi", t)
    (r0, r1), lc, rc = region.rows, region.left_cols, region.right_cols
    h, w = bright.shape
    lo, n = stereo.min_disparity, stereo.num_disparities
    matcher = sgbm_matcher(stereo, 1 if left.ndim == 2 else 3)
    disp = np.full((h, w), np.nan, dtype=np.float32)
    disp[r0:r1, lc[0] : lc[1]] = match_columns(matcher, rect.left[r0:r1], rect.right[r0:r1], lc, lo, n)
    t = tick("sgbm_left", t)
    disp_r = np.full((h, w), np.nan, dtype=np.float32)
    if rc is not None and stereo.lr_check_px is not None:
        a, b = rc
        m = match_columns(matcher, rect.right[r0:r1], rect.left[r0:r1], (w - b, w - a), lo, n, mirrored=True)
        disp_r[r0:r1, a:b] = m[:, ::-1]
    t = tick("sgbm_right", t)
    if stereo.lr_check_px is not None:
        disp = lr_check(disp, disp_r, stereo.lr_check_px)
    t = tick("lr_check", t)
    fc = frame_cloud(
        left,
        right,
        panicle.calib,
        frame_index=i,
        mask=seg.mask,
        scores=seg.scores,
        config=stereo,
        disparity=disp,
    )
    t = tick("triangulate", t)
    path = tmp / f"{fid}.npz"
    save_frame_cloud(path, fc)
    write_record(path.with_suffix(RECORD_SUFFIX), "perf", [path])
    tick("write", t)
    regions.append({"frame": fid, "rows": region.rows, "left_cols": lc, "right_cols": rc})
    if i == 0:  # the parts must be the pipeline's matching, not a variant of it
        ref = disparity_in_roi(rect.left, rect.right, stereo, bright)
        if not np.array_equal(ref, disp, equal_nan=True):
            raise SystemExit(
                "bench.perf.stereo: its steps no longer reproduce reconstruct.stereo.disparity_in_roi"
            )


def print_parts(res: dict) -> None:
    """The table of the floor, decoding and the parts: seconds and share of the floor."""
    floor = res["floor_s"]
    print(
        f"{'step (one process, summed over ' + str(res['n_frames']) + ' pairs)':44s} {'s':>7s} {'/floor':>7s}"
    )
    print(f"{'SGBM floor (full frame, 128 d, block 5)':44s} {floor:7.2f} {1:7.2f}")
    for k, v in res["parts_s"].items():
        print(f"{'  ' + k:44s} {v:7.2f} {v / floor:7.2f}")
    total = sum(res["parts_s"].values())
    print(f"{'  stereo parts, total (one core)':44s} {total:7.2f} {total / floor:7.2f}")
    print(f"{'  count2d (once per panicle)':44s} {res['count2d_s']:7.2f} {res['count2d_s'] / floor:7.2f}")


def main() -> None:
    """Time the stereo stage's parts and the floor on one panicle; prints the table and writes ``--out``."""
    ap = argparse.ArgumentParser(prog=f"python -m {__spec__.name}", description=__doc__.splitlines()[0])
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--panicle", default=None, help="panicle id (default: the dataset's first)")
    ap.add_argument("--out", default=str(RESULTS / "perf_stereo.json"))
    args = ap.parse_args()
    pid = args.panicle or sorted(p.name for p in args.dataset.iterdir() if p.is_dir())[0]
    res = stereo_parts(load_panicle(args.dataset / pid))
    print_parts(res)
    write_json(Path(args.out), {"dataset": str(args.dataset), "panicle": pid, "floor": asdict(FLOOR), **res})
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
