"""How well each built-in segmenter finds the seeds of synthetic frames, against their exact masks.

``python -m bench.segmenter.evaluate DATASET ... [--model FILE] [--every N] [--json FILE]`` runs the
classical and the learned segmenter on every ``N``-th frame of each panicle and prints, per dataset and
segmenter, the mean over frames of the instance precision, recall and F1 at IoU >= 0.5
(:func:`reconstruct.evaluate.instance_precision_recall`, one-to-one matching), the recall without the
slivers of hidden seeds (ground-truth instances under a quarter of a full seed's area, the
``recall*`` of ``docs/notes/segment.md``), the count error per frame (instances found minus
ground-truth instances) and the time per frame; ``--json`` writes the per-frame rows and the table.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from reconstruct.evaluate import instance_precision_recall
from reconstruct.io import load_dataset, write_json
from reconstruct.segment import SegmentConfig
from reconstruct.segment.classical import segment_seeds
from reconstruct.segment.learned import load_seednet, segment_learned

SLIVER_AREA_PX = 33
"""Ground-truth instances smaller than this are slivers (a quarter of a full seed of radius 6.5 px)."""


def evaluate_frames(datasets: Sequence[Path], model: Path | None, every: int = 4) -> list[dict]:
    """One row per dataset x panicle x frame x segmenter (see the module docstring)."""
    load_seednet(model)  # a bad weights file fails before any work
    learned = SegmentConfig(segmenter="learned", model=str(model) if model else None)
    rows = []
    for d in datasets:
        ds = load_dataset(Path(d))
        synth = Path(d) / "synth.json"
        cfg = json.loads(synth.read_text())["config"] if synth.is_file() else {}
        for pid in ds.panicle_ids:
            p = ds.panicle(pid, require_right=False)
            for fid in p.frame_ids[::every]:
                if not p.mask_path(fid).is_file():
                    continue
                img, gt = p.load_left(fid), p.load_mask(fid)
                for name, run in (
                    ("classical", lambda im: segment_seeds(im)),
                    ("learned", lambda im: segment_learned(im, learned)),
                ):
                    t = time.perf_counter()
                    seg = run(img)
                    dt = time.perf_counter() - t
                    pr = instance_precision_recall(seg.mask, gt)
                    pr_star = instance_precision_recall(seg.mask, gt, min_gt_area=SLIVER_AREA_PX)
                    f1 = (
                        2 * pr.precision * pr.recall / (pr.precision + pr.recall)
                        if pr.precision + pr.recall
                        else 0.0
                    )
                    rows.append(
                        {
                            "dataset": Path(d).name,
                            "tier": cfg.get("tier", {}).get("name"),
                            "lighting": cfg.get("lighting", "flash"),
                            "panicle": pid,
                            "frame": fid,
                            "segmenter": name,
                            "precision": pr.precision,
                            "recall": pr.recall,
                            "recall_star": pr_star.recall,
                            "f1": f1,
                            "n_pred": pr.n_pred,
                            "n_gt": pr.n_gt,
                            "count_error": pr.n_pred - pr.n_gt,
                            "seconds": dt,
                        }
                    )
    return rows


def summary(rows: Sequence[dict]) -> list[dict]:
    """Means over frames per dataset x segmenter."""
    keys = sorted({(r["dataset"], r["segmenter"]) for r in rows}, key=lambda k: (k[0], k[1]))
    out = []
    for d, s in keys:
        rs = [r for r in rows if r["dataset"] == d and r["segmenter"] == s]
        row = {
            "dataset": d,
            "lighting": rs[0]["lighting"],
            "tier": rs[0]["tier"],
            "segmenter": s,
            "frames": len(rs),
        }
        for k in ("precision", "recall", "recall_star", "f1", "count_error", "seconds"):
            row[k] = float(np.mean([r[k] for r in rs]))
        row["abs_count_error"] = float(np.mean([abs(r["count_error"]) for r in rs]))
        out.append(row)
    return out


TABLE_COLUMNS = (
    ("dataset", "<22", "s", "dataset"),
    ("segmenter", "<10", "s", "segmenter"),
    ("frames", ">6", "d", "frames"),
    ("precision", ">6", ".3f", "prec"),
    ("recall", ">6", ".3f", "recall"),
    ("recall_star", ">7", ".3f", "recall*"),
    ("f1", ">6", ".3f", "F1"),
    ("abs_count_error", ">11", ".1f", "|count err|"),
    ("seconds", ">8", ".3f", "s/frame"),
)
"""The printed table's columns: key, alignment and width, number format, heading."""


def format_table(table: Sequence[dict]) -> str:
    """The summary as aligned text."""
    lines = [" ".join(format(h, w) for _, w, _, h in TABLE_COLUMNS)]
    lines += [" ".join(format(r[k], w + f) for k, w, f, _ in TABLE_COLUMNS) for r in table]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """The command line (see the module docstring)."""
    ap = argparse.ArgumentParser(
        prog="python -m bench.segmenter.evaluate", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("datasets", nargs="+", help="dataset folders with masks/ (panicle synth)")
    ap.add_argument("--model", help="weights of the learned segmenter (default: the shipped weights)")
    ap.add_argument("--every", type=int, default=4, help="every n-th frame of each panicle (default 4)")
    ap.add_argument("--json", help="write the rows and the table here")
    args = ap.parse_args(argv)
    rows = evaluate_frames(
        [Path(d) for d in args.datasets], Path(args.model) if args.model else None, args.every
    )
    table = summary(rows)
    print(format_table(table))
    if args.json:
        write_json(args.json, {"command": " ".join(sys.argv), "table": table, "rows": rows})
    return 0 if all(math.isfinite(r["f1"]) for r in table) else 1


if __name__ == "__main__":
    sys.exit(main())
