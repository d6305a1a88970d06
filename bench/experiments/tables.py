"""The experiments' CSV tables: fixed column order, numbers written exactly (``repr``) and read back.

Every table (``noise.csv``, ``ablation.csv``, ``validation.csv``, ...) is rebuilt from the unit files
in a fixed order, so a resumed run writes the same bytes as an uninterrupted one.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from reconstruct.evaluate import GT_ERROR_FIELDS

GT_ERROR_COLUMNS = GT_ERROR_FIELDS
"""The columns of :func:`reconstruct.evaluate.gt_errors` (:data:`reconstruct.evaluate.GT_ERROR_FIELDS`)."""
TRUE_ERRORS = ("trans_mm_median", "rot_deg_median", "chamfer_mm")
"""The true errors that validation ranks the scores against and the ablation summary averages."""


def format_value(v: Any) -> str:
    """One CSV cell: empty for None, ``repr`` of floats (round-trips exactly), ``nan`` for NaN."""
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return "nan" if v != v else repr(float(v))
    return str(v)


def table_csv(rows: Iterable[dict], columns: Sequence[str]) -> str:
    """CSV text with a fixed column order (missing values empty)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([format_value(r.get(c)) for c in columns])
    return buf.getvalue()


def parse_value(v: str) -> int | float | str | None:
    """One CSV cell read back: None for empty, else an int, a float, or the text."""
    if v == "":
        return None
    try:
        return int(v)
    except ValueError:
        try:
            return float(v)
        except ValueError:
            return v


def read_csv_rows(path: Path) -> list[dict]:
    """Rows of a table written by :func:`table_csv`, numbers parsed back."""
    with open(path, newline="") as fh:
        return [{k: parse_value(v) for k, v in r.items()} for r in csv.DictReader(fh)]
