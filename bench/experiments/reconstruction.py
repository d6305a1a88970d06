"""Reconstruction runs: the per-frame stereo clouds of each panicle, then one unit per panicle x variant.

A run folder holds ``<panicle>/_frames/`` (the cached stereo clouds, made once per panicle and shared
by every variant and noise trial) and ``<panicle>/<variant>/`` (one reconstruction: cloud, poses,
count, score; ``run.json`` written last marks it complete).  A re-run skips the complete units and
the table rows are always read back from the files (:func:`read_recon_row`), so a resumed run and a
fresh one give the same tables.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from bench.experiments.frames import panicle_frames, redo_units, run_after_stereo
from bench.experiments.scoring import SCORES, score_cloud, score_json, seed_rows_csv
from metrics.panicle_score import ScoreConfig
from metrics.score_fields import TABLE_FIELDS
from reconstruct.config import PipelineConfig, variant_config
from reconstruct.io import write_json, write_text
from reconstruct.pipeline import reconstruct_panicle, write_reconstruction
from reconstruct.units import RECORD_SUFFIX, record_problem, unit_key, write_record


@dataclass(frozen=True)
class ReconUnit:
    """One panicle x variant."""

    dataset: str
    run: str
    panicle: str
    variant: str
    base: PipelineConfig
    """The pipeline config the variant's config is made from."""
    score: ScoreConfig | None = None
    """The score to compute, or None to skip scoring."""
    threads: int = 1
    """Registration threads (more than 1 when there are fewer units than workers; no effect on the result)."""

    @property
    def folder(self) -> Path:
        """``run/<panicle>/<variant>``."""
        return Path(self.run) / self.panicle / self.variant

    @property
    def label(self) -> str:
        """``<panicle>/<variant>``, for messages."""
        return f"{self.panicle}/{self.variant}"

    @property
    def key(self) -> str:
        """What makes this unit (:func:`reconstruct.units.unit_key`): its panicle, variant and
        configs, the code, and the panicle's input files (``threads`` does not change the result)."""
        settings = {"unit": "reconstruction", "panicle": self.panicle, "variant": self.variant}
        settings |= {"base": self.base, "score": self.score}
        return unit_key(settings, [Path(self.dataset) / self.panicle])


def recon_unit(u: ReconUnit) -> str:
    """Reconstruct, count and score one panicle x variant into its folder (``run.json`` last).

    Returns the folder.  The table row is read back from the files (:func:`read_recon_row`), so a
    resumed run and a fresh one give the same tables.
    """
    p, frames = panicle_frames(u.dataset, u.run, u.panicle, u.base)
    cfg = variant_config(u.variant, u.base)
    folder = u.folder
    clear_unit(folder)
    rec = reconstruct_panicle(p, frames, cfg, out_dir=None, workers=u.threads)
    if u.score is not None:
        s = score_cloud(p, rec.cloud.points, rec.cloud.colors, rec.cloud.frame, rec.poses, u.score)
        write_text(folder / "score_seeds.csv", seed_rows_csv(s))
        write_json(folder / "score.json", score_json(s, {"variant": u.variant}))
    write_reconstruction(folder, p, rec, cfg)
    write_record(folder / RECORD, u.key, [f for f in folder.iterdir() if f.name != RECORD])
    return str(folder)


RECORD = "unit" + RECORD_SUFFIX
"""A unit folder's completion record (:func:`reconstruct.units.write_record`), written last."""


def clear_unit(folder: Path) -> None:
    """Empty a unit folder that is about to be (re)made: its record first, so that a run killed
    meanwhile leaves an unfinished unit, then the files of an earlier run (a score.json made with other
    settings must not outlive them)."""
    (folder / RECORD).unlink(missing_ok=True)
    if folder.is_dir():
        for f in folder.iterdir():
            if f.is_file():
                f.unlink()


def unit_problem(u: ReconUnit) -> str | None:
    """Why a unit's folder cannot be reused (:func:`reconstruct.units.record_problem`), or None."""
    return record_problem(u.folder / RECORD, u.key)


VARIANT_COST = {"full-cloud-icp": 4, "ours": 3, "no-shift": 2, "no-final-opt": 1, "arm-kinematics": 0}
"""Relative run time of the variants (the order their units are submitted in; results do not depend on it)."""


def reconstruct_run(
    dataset: Path,
    run: Path,
    panicle_ids: Sequence[str],
    variants: Sequence[str],
    base: PipelineConfig,
    *,
    score: ScoreConfig | None = None,
    jobs: int = 1,
    scheduler: str | None = None,
) -> list[dict]:
    """All panicle x variant units not yet done, after the per-frame clouds of their panicles (cut into
    frame chunks: :func:`bench.experiments.frames.stereo_units`).

    Returns the table rows of every unit (done before or now), panicle-major in the given orders.
    """
    units = [ReconUnit(str(dataset), str(run), pid, v, base, score) for pid in panicle_ids for v in variants]
    todo = redo_units(units, unit_problem, "reconstruction")
    if todo and not scheduler and len(todo) < jobs:  # idle cores: each unit registers on several threads
        todo = [replace(u, threads=jobs // len(todo)) for u in todo]
    # The slowest variants first, so that no worker is left with a long unit at the end.
    todo.sort(key=lambda u: VARIANT_COST.get(u.variant, 0), reverse=True)
    run_after_stereo(
        dataset, run, panicle_ids, base, todo, recon_unit, desc="reconstruct", jobs=jobs, scheduler=scheduler
    )
    return [read_recon_row(u.folder, u.panicle, u.variant) for u in units]


def read_recon_row(folder: Path, pid: str, variant: str) -> dict:
    """The ablation-table row of a finished unit, from its files.  A score flagged ``low_coverage``
    (:attr:`metrics.panicle_score.PanicleScore.low_coverage`) is left empty in the row, so that the
    tables and the report never rank it against covered ones."""
    row: dict[str, Any] = {"panicle": pid, "variant": variant}
    c = json.loads((folder / "count.json").read_text())
    row["count"] = c["count"]
    row["clusters"] = c["clusters"]
    row["count_total"] = c.get("total_estimate")
    if (folder / "score.json").is_file():
        s = json.loads((folder / "score.json").read_text())
        for k in TABLE_FIELDS:
            # a render that missed most of its circles gives no score to rank (score.json keeps it)
            row[k] = None if s.get("low_coverage") and k in SCORES else s.get(k)
    if (folder / "pose_error.json").is_file():
        row.update(json.loads((folder / "pose_error.json").read_text()))
    return row
