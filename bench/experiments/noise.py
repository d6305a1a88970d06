"""TODO: module docstring."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bench.experiments.executor import executor, run_units
from bench.experiments.reconstruction import open_panicle, prepare_unit, stereo_units
from bench.experiments.scoring import SCORE_FIELDS, score_cloud
from bench.experiments.tables import table_csv
from reconstruct.io import write_json, write_text

TRANS_SIGMA_M = 0.0004
"""Translation noise per axis at scale 1 (the paper: 0.4 mm)."""
ROT_SIGMA_RAD = 0.0005
"""Rotation noise per axis at scale 1 (the paper: 0.0005 rad)."""
DEFAULT_SCALES = (0.0, 1.0, 2.0, 4.0, 8.0, 16.0)


# ------------------------------------------------------------------ noise injection


def noise_transforms(n_frames: int, scale: float, seed: int, panicle_index: int, trial: int) -> np.ndarray:
    """(n_frames, 4, 4) right-multiplied pose perturbations at ``scale`` (see the module docstring)."""
    from reconstruct.camera import small_transform

    rng = np.random.default_rng(np.random.SeedSequence([seed, panicle_index, trial]))
    z = rng.standard_normal((n_frames, 6))
    return np.stack(
        [small_transform(zi[:3] * scale * ROT_SIGMA_RAD, zi[3:] * scale * TRANS_SIGMA_M) for zi in z]
    )


@dataclass(frozen=True)
class NoiseUnit:
    dataset: str
    run: str
    panicle: str
    panicle_index: int
    scale: float
    trial: int
    seed: int
    base: Any
    score: Any

    @property
    def path(self) -> Path:
        return Path(self.run) / "noise" / self.panicle / f"s{self.scale:g}_t{self.trial}.json"


def noise_unit(u: NoiseUnit) -> dict:
    """Perturb, re-fuse, render, score one (panicle, scale, trial); writes its JSON row."""
    from reconstruct.evaluate import gt_errors
    from reconstruct.fuse import fuse
    from reconstruct.pipeline import frame_clouds

    p = open_panicle(
        u.dataset, u.panicle, require_right=u.base.stereo.backend == "sgbm" and u.base.depth_dir is None
    )
    frames = frame_clouds(p, u.base, cache_dir=Path(u.run) / u.panicle / "_frames")
    base_poses = p.load_gt_poses() if p.has_gt else p.poses
    poses = np.einsum(
        "nij,njk->nik", base_poses, noise_transforms(len(frames), u.scale, u.seed, u.panicle_index, u.trial)
    )
    cloud = fuse(frames, poses, u.base.fuse)
    s = score_cloud(p, cloud.points, cloud.colors, cloud.frame, poses, u.score)
    row: dict[str, Any] = {
        "panicle": u.panicle,
        "scale": u.scale,
        "trial": u.trial,
        **{k: getattr(s, k) for k in SCORE_FIELDS},
    }
    if p.has_gt:
        row.update(gt_errors(p, poses, cloud, seed=u.seed))
    write_json(u.path, row)
    return row


NOISE_COLUMNS = (
    ("panicle", "scale", "trial")
    + SCORE_FIELDS
    + ("trans_mm_median", "trans_mm_p90", "rot_deg_median", "rot_deg_p90", "chamfer_mm")
)


def noise_run(
    dataset: Path,
    run: Path,
    panicle_ids: Sequence[str],
    scales: Sequence[float],
    trials: int,
    seed: int,
    base,
    score,
    *,
    jobs: int = 1,
    scheduler: str | None = None,
) -> Path:
    """All (panicle, scale, trial) units; then ``noise.csv`` from the unit files."""
    units = [
        NoiseUnit(str(dataset), str(run), pid, k, float(s), t, seed, base, score)
        for k, pid in enumerate(panicle_ids)
        for s in scales
        for t in range(trials)
    ]
    todo = [u for u in units if not u.path.is_file()]
    pids = sorted({u.panicle for u in todo}, key=list(panicle_ids).index)
    with executor(jobs, scheduler) as ex:
        run_units(stereo_units(dataset, run, pids, base, jobs), prepare_unit, desc="stereo", ex=ex)
        run_units(todo, noise_unit, desc="noise", ex=ex)
    rows = [json.loads(u.path.read_text()) for u in units]
    write_text(run / "noise.csv", table_csv(rows, NOISE_COLUMNS))
    return run / "noise.csv"
