"""TODO: module docstring."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from bench.experiments.executor import executor, run_units
from bench.experiments.scoring import SCORE_FIELDS, score_cloud, score_json, seed_rows_csv
from reconstruct.io import write_json, write_text

# ------------------------------------------------------------------ shared pieces


def open_panicle(dataset: str, pid: str, require_right: bool = True):
    from reconstruct.io import load_panicle

    return load_panicle(Path(dataset) / pid, require_right=require_right)


def prepare_frames(dataset: str, run: str, pid: str, base, only: Sequence[int] | None = None) -> int:
    """Per-frame clouds (cached) of one panicle, or of the frames ``only``, and the 2D count baseline
    (``count2d.json``, with the first chunk); returns the number of frames made."""
    from reconstruct.count import count2d
    from reconstruct.pipeline import frame_clouds

    p = open_panicle(dataset, pid, require_right=base.stereo.backend == "sgbm" and base.depth_dir is None)
    frames = frame_clouds(
        p, base, cache_dir=Path(run) / pid / "_frames", only=None if only is None else set(only)
    )
    c2 = Path(run) / pid / "count2d.json"
    if (only is None or 0 in only) and not c2.is_file():
        write_json(c2, count2d(p, base.segment))
    return len(frames)


def stereo_units(dataset: Path, run: Path, pids: Sequence[str], base, jobs: int) -> list[tuple]:
    """Stereo work of ``pids`` cut into frame chunks: with fewer panicles than twice the workers, each
    panicle's frames are split (contiguously) so that every worker has work; else one unit per panicle."""
    from reconstruct.io import read_poses

    per = max(1, -(-2 * max(1, jobs) // max(1, len(pids))))
    out = []
    for pid in pids:
        n = len(read_poses(Path(dataset) / pid / "poses.json"))
        k = min(per, n)
        for c in range(k):
            idx = list(range(c * n // k, (c + 1) * n // k))
            out.append((str(dataset), str(run), pid, base, None if k == 1 else idx))
    return out


# ------------------------------------------------------------------ reconstruct + score (ablation units)


@dataclass(frozen=True)
class ReconUnit:
    """One panicle x variant."""

    dataset: str
    run: str
    panicle: str
    variant: str
    base: Any
    score: Any = None
    """A metrics.score.ScoreConfig, or None to skip scoring."""
    threads: int = 1
    """Registration threads (more than 1 when there are fewer units than workers; no effect on the result)."""

    @property
    def folder(self) -> Path:
        return Path(self.run) / self.panicle / self.variant


def recon_unit(u: ReconUnit) -> str:
    """Reconstruct, count and score one panicle x variant into its folder (``run.json`` last); returns the folder.

    The table row is read back from the files (:func:`read_recon_row`), so a resumed run and a fresh one give the
    same tables.
    """
    from reconstruct.pipeline import frame_clouds, reconstruct_panicle, variant_config, write_reconstruction

    p = open_panicle(
        u.dataset, u.panicle, require_right=u.base.stereo.backend == "sgbm" and u.base.depth_dir is None
    )
    frames = frame_clouds(p, u.base, cache_dir=Path(u.run) / u.panicle / "_frames")
    cfg = variant_config(u.variant, u.base)
    folder = u.folder
    rec = reconstruct_panicle(p, frames, cfg, out_dir=None, workers=u.threads)
    if u.score is not None:
        s = score_cloud(p, rec.cloud.points, rec.cloud.colors, rec.cloud.frame, rec.poses, u.score)
        write_text(folder / "score_seeds.csv", seed_rows_csv(s))
        write_json(folder / "score.json", score_json(s, {"variant": u.variant}))
    write_reconstruction(folder, p, rec, cfg)  # run.json is written last: the unit is complete
    return str(folder)


def unit_done(folder: Path, need_score: bool) -> bool:
    return (folder / "run.json").is_file() and (not need_score or (folder / "score.json").is_file())


VARIANT_COST = {"full-cloud-icp": 4, "ours": 3, "no-shift": 2, "no-final-opt": 1, "arm-kinematics": 0}
"""Relative run time of the variants (the order their units are submitted in; results do not depend on it)."""


def reconstruct_run(
    dataset: Path,
    run: Path,
    panicle_ids: Sequence[str],
    variants: Sequence[str],
    base,
    *,
    score=None,
    jobs: int = 1,
    scheduler: str | None = None,
) -> list[dict]:
    """All panicle x variant units not yet done; per-frame clouds first (one unit per panicle)."""
    units = [ReconUnit(str(dataset), str(run), pid, v, base, score) for pid in panicle_ids for v in variants]
    todo = [u for u in units if not unit_done(u.folder, score is not None)]
    if todo and not scheduler and len(todo) < jobs:  # idle cores: each unit registers on several threads
        todo = [replace(u, threads=jobs // len(todo)) for u in todo]
    pids = sorted({u.panicle for u in todo}, key=list(panicle_ids).index)
    # The slowest variants first, so that no worker is left with a long unit at the end.
    todo.sort(key=lambda u: VARIANT_COST.get(u.variant, 0), reverse=True)
    with executor(jobs, scheduler) as ex:
        run_units(stereo_units(dataset, run, pids, base, jobs), prepare_unit, desc="stereo", ex=ex)
        run_units(todo, recon_unit, desc="reconstruct", ex=ex)
    return [read_recon_row(u.folder, u.panicle, u.variant) for u in units]


def prepare_unit(args) -> int:
    return prepare_frames(*args)


def read_recon_row(folder: Path, pid: str, variant: str) -> dict:
    """The ablation-table row of a finished unit, from its files."""
    row: dict[str, Any] = {"panicle": pid, "variant": variant}
    c = json.loads((folder / "count.json").read_text())
    row["count"] = c["count"]
    row["clusters"] = c["clusters"]
    row["count_total"] = c.get("total_estimate")
    if (folder / "score.json").is_file():
        s = json.loads((folder / "score.json").read_text())
        for k in SCORE_FIELDS:
            row[k] = s.get(k)
    if (folder / "pose_error.json").is_file():
        row.update(json.loads((folder / "pose_error.json").read_text()))
    return row
