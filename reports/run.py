"""Reading a run folder for the report: what it holds, parsed into tables and dicts.

A run folder (docs/design.md, "The run folder") holds ``<panicle>/<variant>/``
result folders (``run.json``, ``count.json``, ``score.json``,
``pose_error.json``, ``timing.json``, ``cloud.ply``, ...), per-panicle
``<panicle>/count2d.json`` files and the experiment tables ``noise.csv``,
``ablation.csv``, ``ablation_summary.csv`` and ``validation.csv``; the dataset
it names in ``run.json`` adds ``panicles.csv`` (ground-truth count and
weight) and ``synth.json`` (tier). :func:`scan_run` makes the inventory
(:class:`Run`); the other functions read one kind of value out of it. Nothing
here computes a statistic (:mod:`reports.analysis`) or writes HTML
(:mod:`reports.html`). A file the report cannot parse is a
:class:`ReportError` naming it.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from PIL import Image

from metrics.score_fields import TABLE_FIELDS
from reconstruct.check import InputError
from reconstruct.evaluate import GT_ERROR_FIELDS
from reconstruct.io import Cloud, read_cloud

PAPER_VARIANTS = ("ours", "no-shift", "no-final-opt", "full-cloud-icp", "arm-kinematics")
"""The five variants in the paper's order."""

VARIANT_FILES = ("run.json", "count.json", "score.json")
"""A sub-folder of a panicle folder holding one of these is a variant's result."""

SCORE_KEYS = TABLE_FIELDS
"""The score columns that bench.experiments writes into noise.csv and ablation.csv (and score.json holds)."""

ERROR_KEYS = GT_ERROR_FIELDS
"""The true-error keys of ``pose_error.json`` (:data:`reconstruct.evaluate.GT_ERROR_FIELDS`), written
where the dataset has gt/."""

SEED_PATCH_COLUMNS = ("frame_id", "u", "v", "radius", "mse", "ssim")
"""The columns of ``score_seeds.csv`` that the seed-patch figure needs."""


class ReportError(InputError):
    """A run folder the report cannot read; ``str(err)`` is one line naming the file."""


@dataclass
class Run:
    """What a run folder holds (paths and parsed small files)."""

    root: Path
    """The run folder."""
    variants: dict[str, dict[str, Path]] = field(default_factory=dict)
    """panicle id -> variant -> folder."""
    count2d: dict[str, dict] = field(default_factory=dict)
    """panicle id -> parsed count2d.json."""
    tables: dict[str, pd.DataFrame] = field(default_factory=dict)
    """noise / ablation / ablation_summary / validation / sweep_summary tables that exist."""
    dataset: Path | None = None
    """The dataset folder (from run.json or the caller), None where it is unknown or missing here."""
    dataset_note: str | None = None
    """Why the dataset (or part of it) is unavailable or ambiguous; None when all is well."""
    gt: pd.DataFrame | None = None
    """panicles.csv indexed by panicle_id."""
    synth: dict | None = None
    """The dataset's parsed synth.json (None for a dataset not made by ``panicle synth``)."""

    @property
    def panicles(self) -> list[str]:
        """Sorted ids of the panicles with a variant folder or a count2d.json."""
        return sorted(set(self.variants) | set(self.count2d))

    def folder(self, pid: str, variant: str) -> Path | None:
        """The result folder of ``pid`` and ``variant``, None where the run has none."""
        return self.variants.get(pid, {}).get(variant)

    def variant_names(self) -> list[str]:
        """Every variant with a folder, in :func:`paper_order`."""
        return paper_order({v for vs in self.variants.values() for v in vs})


def paper_order(names: Iterable[str]) -> list[str]:
    """The distinct ``names``: the paper's variants first in the paper's order, then the others sorted."""
    have = set(names)
    return [v for v in PAPER_VARIANTS if v in have] + sorted(have - set(PAPER_VARIANTS))


def is_number(v: Any) -> bool:
    """Whether ``v`` is a real number (Python or numpy int or float); a bool is not (JSON ``true``)."""
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


def read_json(path: Path) -> dict:
    """Parse a JSON file of the run; raises :class:`ReportError` when it is missing or corrupt."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ReportError(f"{path}: cannot read JSON ({exc})") from None


def optional_json(path: Path) -> dict | None:
    """:func:`read_json` of a file that may be absent (None then); a corrupt file still raises."""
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


def need_columns(df: pd.DataFrame, columns: Sequence[str], path: Path) -> None:
    """Raise :class:`ReportError` naming the first of ``columns`` that the table read from ``path`` lacks."""
    need = [c for c in columns if c not in df.columns]
    if need:
        raise ReportError(f"{path}: no column {need[0]!r}")


def scan_run(root: Path, dataset: Path | None = None) -> Run:
    """Inventory of a run folder; raises :class:`ReportError` when it holds no result at all."""
    root = Path(root)
    if not root.is_dir():
        raise ReportError(
            f"{root}: not a folder (give the RUN folder written by `panicle reconstruct`, `noise` or "
            "`ablate`)"
        )
    run = Run(root)
    for name in ("noise", "ablation", "ablation_summary", "validation", "sweep_summary"):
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
    """Set ``run.dataset``, ``gt``, ``synth`` and ``dataset_note`` from ``override`` or the run.json files."""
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


# ------------------------------------------------------------------ results per panicle


def per_panicle_results(run: Run) -> tuple[pd.DataFrame, str]:
    """One row per panicle x variant: ablation.csv when the run has it, else the folders' JSON files.

    Returns the table and a description of where it came from (for the file list).
    """
    if "ablation" in run.tables:
        t = run.tables["ablation"]
        need_columns(t, ("panicle", "variant"), run.root / "ablation.csv")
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


def has_finite_values(df: pd.DataFrame, col: str) -> bool:
    """Whether ``df`` has a column ``col`` with at least one finite number (so that it is worth a panel)."""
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


def gt_by_panicle(run: Run, col: str) -> dict[str, float]:
    """Finite values of the ground-truth column ``col`` of panicles.csv per panicle id.

    For ``gt_seed_count`` a run without panicles.csv (its dataset gone) falls back on the
    ``gt_seed_count`` column that ``panicle ablate`` copied into ablation.csv.
    """
    out: dict[str, float] = {}
    if run.gt is not None and col in run.gt.columns:
        for pid, v in pd.to_numeric(run.gt[col], errors="coerce").items():
            if np.isfinite(v):
                out[str(pid)] = float(v)
    if (
        col == "gt_seed_count"
        and not out
        and "ablation" in run.tables
        and col in run.tables["ablation"].columns
    ):
        t = run.tables["ablation"].dropna(subset=[col])
        out = {str(p): float(v) for p, v in zip(t["panicle"], t[col])}
    return out


def gt_text(run: Run, pids: Sequence[str], col: str) -> list[str]:
    """The text of panicles.csv's column ``col`` for each of ``pids`` ('' without table, column or row)."""
    return [
        str(run.gt.loc[p, col]) if run.gt is not None and col in run.gt.columns and p in run.gt.index else ""
        for p in pids
    ]


# ------------------------------------------------------------------ provenance


def run_metas(run: Run) -> dict[tuple[str, str], dict]:
    """(panicle, variant) -> parsed run.json, for every folder with a non-empty one (panicles sorted)."""
    metas = {}
    for pid, vs in sorted(run.variants.items()):
        for v, f in vs.items():
            m = optional_json(f / "run.json")
            if m:
                metas[(pid, v)] = m
    return metas


def first_score(run: Run) -> dict | None:
    """The first non-empty score.json of the run (panicles sorted), None where there is none."""
    for _, vs in sorted(run.variants.items()):
        for f in vs.values():
            score = optional_json(f / "score.json")
            if score:
                return score
    return None


def stage_seconds(run: Run) -> list[dict]:
    """Rows ``panicle, variant, stage, seconds`` of every timing.json (numbers only), panicles sorted."""
    rows = []
    for pid, vs in sorted(run.variants.items()):
        for v, f in vs.items():
            t = optional_json(f / "timing.json") or {}
            rows += [
                {"panicle": pid, "variant": v, "stage": k, "seconds": float(s)}
                for k, s in t.items()
                if is_number(s)
            ]
    return rows


# ------------------------------------------------------------------ the qualitative figure's inputs


def panicle_ssims(run: Run, variant: str) -> list[tuple[str, float]]:
    """(panicle, ab_ssim) of each panicle whose ``variant`` folder has score_seeds.csv (NaN: no score)."""
    cand = []
    for pid in run.panicles:
        f = run.folder(pid, variant)
        if f and (f / "score_seeds.csv").is_file():
            s = optional_json(f / "score.json") or {}
            v = s.get("ab_ssim")
            cand.append((pid, float(v) if is_number(v) else float("nan")))
    return cand


def read_score_seeds(folder: Path) -> pd.DataFrame:
    """``folder/score_seeds.csv``, the per-seed scores; raises :class:`ReportError` without the columns
    :data:`SEED_PATCH_COLUMNS`."""
    seeds = read_table(folder / "score_seeds.csv")
    need_columns(seeds, SEED_PATCH_COLUMNS, folder / "score_seeds.csv")
    return seeds


def read_rgb(path: Path) -> np.ndarray:
    """A dataset photo as (h, w, 3) uint8 RGB, decoded by PIL (any mode through ``convert("RGB")``).

    Parameters
    ----------
    path : Path, an image of the dataset's ``<panicle>/left/`` folder (a PNG in format v1).

    Not :func:`reconstruct.io.read_image` (OpenCV), because the two decoders
    differ on 16-bit greyscale PNGs: PIL's ``convert("RGB")`` clips every value
    above 255 to white, OpenCV keeps the high byte, so the seed-patch figure of
    such a dataset would change (docs/notes/report.md).
    """
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


def read_cloud_and_poses(run: Run, pid: str, variant: str) -> tuple[Cloud, dict[str, np.ndarray]]:
    """The fused cloud of a result folder and its camera poses.

    Returns the :class:`reconstruct.io.Cloud` of ``cloud.ply`` and frame id ->
    (4, 4) float64 ``T_world_cam`` (metres) in the file's frame order, from the
    folder's refined ``poses.json``, else the dataset's (empty where neither exists).
    """
    f = run.folder(pid, variant)
    cloud = read_cloud(f / "cloud.ply")
    poses_file = (
        f / "poses.json"
        if (f / "poses.json").is_file()
        else (run.dataset / pid / "poses.json" if run.dataset else None)
    )
    poses = {}
    if poses_file is not None and poses_file.is_file():
        poses = {
            str(fr["id"]): np.asarray(fr["T_world_cam"], float) for fr in read_json(poses_file)["frames"]
        }
    return cloud, poses


def read_seed_sites(folder: Path) -> np.ndarray | None:
    """(k, 3) float64 seed sites of the 3D count (``seed_sites.ply``, metres); None where there is no file."""
    if not (folder / "seed_sites.ply").is_file():
        return None
    return read_cloud(folder / "seed_sites.ply", require_colors=False, allow_empty=True).points
