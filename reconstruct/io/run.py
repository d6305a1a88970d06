"""The per-frame seed centres of a run folder (``seeds.csv``).

:func:`seed_centres_csv` writes the table the pipeline stores;
:func:`read_seed_centres` reads its centres back (for a recount).
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from reconstruct.check import DatasetError
from reconstruct.io.formats import read_csv_rows, xyz_columns


def seed_centres_csv(seeds: dict, frame_ids: list[str]) -> str:
    """Text of ``seeds.csv``: columns frame, instance, x, y, z (metres, world), score; one row per centre.

    ``seeds`` holds the columns of :func:`reconstruct.fuse.seed_centres` (``frame`` indexes
    ``frame_ids``); coordinates are written with ``repr`` so that they read back exactly.
    """
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["frame", "instance", "x", "y", "z", "score"])
    for f, i, (x, y, z), s in zip(seeds["frame"], seeds["instance"], seeds["xyz"], seeds["score"]):
        w.writerow(
            [frame_ids[int(f)], int(i), repr(float(x)), repr(float(y)), repr(float(z)), f"{float(s):.6g}"]
        )
    return buf.getvalue()


def read_seed_centres(path: Path) -> np.ndarray:
    """(k, 3) world seed centres of a run's ``seeds.csv`` (empty when it has no rows)."""
    fields, rows = read_csv_rows(path)
    missing = [c for c in ("frame", "instance", "x", "y", "z", "score") if c not in fields]
    if missing:
        what = "is empty (no header line)" if not fields else f"lacks the column(s) {', '.join(missing)}"
        raise DatasetError(f"{path}: {what}; expected columns frame,instance,x,y,z,score")
    try:
        return xyz_columns(rows)
    except (KeyError, ValueError) as exc:
        raise DatasetError(f"{path}: expected columns frame,instance,x,y,z,score ({exc})") from None
