"""TODO: module docstring."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from metrics.panicle_score import TABLE_FIELDS
from reconstruct.check import InputError

PAPER_VARIANTS = ("ours", "no-shift", "no-final-opt", "full-cloud-icp", "arm-kinematics")
"""The five variants in the paper's order."""

VARIANT_FILES = ("run.json", "count.json", "score.json")
"""A sub-folder of a panicle folder holding one of these is a variant's result."""


SCORE_KEYS = TABLE_FIELDS  # the columns bench/harness.py writes into noise.csv and ablation.csv
ERROR_KEYS = ("trans_mm_median", "trans_mm_p90", "rot_deg_median", "rot_deg_p90", "chamfer_mm")


class ReportError(InputError):
    """A run folder the report cannot read; ``str(err)`` is one line naming the file."""


# ------------------------------------------------------------------ reading the run


@dataclass
class Run:
    """What a run folder holds (paths and parsed small files)."""

    root: Path
    variants: dict[str, dict[str, Path]] = field(default_factory=dict)
    """panicle id -> variant -> folder."""
    count2d: dict[str, dict] = field(default_factory=dict)
    """panicle id -> parsed count2d.json."""
    tables: dict[str, pd.DataFrame] = field(default_factory=dict)
    """noise / ablation / ablation_summary / validation tables that exist."""
    dataset: Path | None = None
    dataset_note: str | None = None
    gt: pd.DataFrame | None = None
    """panicles.csv indexed by panicle_id."""
    synth: dict | None = None

    @property
    def panicles(self) -> list[str]:
        return sorted(set(self.variants) | set(self.count2d))

    def folder(self, pid: str, variant: str) -> Path | None:
        return self.variants.get(pid, {}).get(variant)

    def variant_names(self) -> list[str]:
        have = {v for vs in self.variants.values() for v in vs}
        return [v for v in PAPER_VARIANTS if v in have] + sorted(have - set(PAPER_VARIANTS))


def read_json(path: Path) -> dict:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ReportError(f"{path}: cannot read JSON ({exc})") from None


def optional_json(path: Path) -> dict | None:
    return read_json(path) if Path(path).is_file() else None


def read_table(path: Path) -> pd.DataFrame:
    """A CSV of the run (ids as strings, empty cells NaN)."""
    try:
        return pd.read_csv(
            path,
            dtype={
                "panicle": str,
                "variant": str,
                "panicle_id": str,
                "frame_id": str,
                "source": str,
                "metric": str,
                "against": str,
            },
        )
    except (OSError, ValueError, pd.errors.ParserError) as exc:
        raise ReportError(f"{path}: cannot read CSV ({exc})") from None


def scan_run(root: Path, dataset: Path | None = None) -> Run:
    """Inventory of a run folder; raises :class:`ReportError` when it holds no result at all."""
    root = Path(root)
    if not root.is_dir():
        raise ReportError(
            f"{root}: not a folder (give the RUN folder written by `panicle reconstruct`, `noise` or `ablate`)"
        )
    run = Run(root)
    for name in ("noise", "ablation", "ablation_summary", "validation"):
        p = root / f"{name}.csv"
        if p.is_file():
            run.tables[name] = read_table(p)
    for d in sorted(p for p in root.iterdir() if p.is_dir() and p.name[0] not in "._" and p.name != "noise"):
        if (d / "count2d.json").is_file():
            run.count2d[d.name] = read_json(d / "count2d.json")
        vs = {
            v.name: v
            for v in sorted(d.iterdir())
            if v.is_dir() and any((v / f).is_file() for f in VARIANT_FILES)
        }
        if vs:
            run.variants[d.name] = vs
    if not run.tables and not run.variants and not run.count2d:
        raise ReportError(f"{root}: no results (no noise.csv, ablation.csv or <panicle>/<variant>/ folders)")
    _find_dataset(run, dataset)
    return run


def _find_dataset(run: Run, override: Path | None) -> None:
    recorded = []
    for vs in run.variants.values():
        for f in vs.values():
            meta = optional_json(f / "run.json")
            if meta and meta.get("dataset"):
                recorded.append(meta["dataset"])
    path = Path(override) if override else (Path(recorded[0]) if recorded else None)
    if path is None:
        run.dataset_note = "no run.json records a dataset: ground truth and photos are unavailable"
        return
    if len(set(recorded)) > 1 and not override:
        run.dataset_note = f"run.json files name {len(set(recorded))} datasets; using {path}"
    if not path.is_dir():
        run.dataset_note = (
            f"dataset {path} (from run.json) not found here: ground truth and photos are unavailable"
        )
        return
    run.dataset = path
    if (path / "panicles.csv").is_file():
        gt = read_table(path / "panicles.csv")
        if "panicle_id" not in gt.columns:
            raise ReportError(f"{path / 'panicles.csv'}: no panicle_id column (have {', '.join(gt.columns)})")
        run.gt = gt.set_index("panicle_id")
    else:
        run.dataset_note = f"{path / 'panicles.csv'} not found: no ground-truth count or weight"
    run.synth = optional_json(path / "synth.json")


# ------------------------------------------------------------------ HTML helpers


def is_number(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


def per_panicle_results(run: Run) -> tuple[pd.DataFrame, str]:
    """One row per panicle x variant: ablation.csv when the run has it, else the folders' JSON files."""
    if "ablation" in run.tables:
        t = run.tables["ablation"]
        need = [c for c in ("panicle", "variant") if c not in t.columns]
        if need:
            raise ReportError(f"{run.root / 'ablation.csv'}: no column {need[0]!r}")
        return t.copy(), "ablation.csv"
    rows = []
    for pid, vs in sorted(run.variants.items()):
        for v, f in vs.items():
            row: dict[str, Any] = {"panicle": pid, "variant": v}
            c = optional_json(f / "count.json")
            if c:
                row["count"], row["clusters"] = c.get("count"), c.get("clusters")
            s = optional_json(f / "score.json")
            if s:
                row.update({k: s.get(k) for k in SCORE_KEYS})
            e = optional_json(f / "pose_error.json")
            if e:
                row.update({k: e.get(k) for k in ERROR_KEYS})
            rows.append(row)
    df = pd.DataFrame(rows)
    for k in ("count",) + SCORE_KEYS + ERROR_KEYS:
        if k in df.columns:
            df[k] = pd.to_numeric(df[k], errors="coerce")
    return df, "<panicle>/<variant>/{count,score,pose_error}.json"


def has_values(df: pd.DataFrame, col: str) -> bool:
    return col in df.columns and bool(np.isfinite(pd.to_numeric(df[col], errors="coerce")).any())


def counts_3d(run: Run, variant: str = "ours", key: str = "count") -> dict[str, float]:
    """Seed count per panicle of ``variant`` (count.json; ablation.csv where a folder lacks it).

    ``key="count"``: the visible seeds (local maxima); ``key="total"``: that count
    completed with the hidden seeds (count.json's ``total_estimate``, ablation's ``count_total``).
    """
    jkey, ckey = ("count", "count") if key == "count" else ("total_estimate", "count_total")
    out = {}
    for pid in run.panicles:
        f = run.folder(pid, variant)
        c = optional_json(f / "count.json") if f else None
        if c and c.get(jkey) is not None:
            out[pid] = float(c[jkey])
    if "ablation" in run.tables and ckey in run.tables["ablation"].columns:
        t = run.tables["ablation"]
        for p, v in zip(t.loc[t["variant"] == variant, "panicle"], t.loc[t["variant"] == variant, ckey]):
            if p not in out and np.isfinite(v):
                out[str(p)] = float(v)
    return out
