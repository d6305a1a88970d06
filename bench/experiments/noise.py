"""Pose-noise injection: the metric's response to known camera error (the paper's Fig. "Response of
chosen metrics to introduced noise").

Noise model: every camera pose is multiplied on the right by a homogeneous transform with
translations ``(x, y, z) ~ N(0, scale * 0.4 mm)`` and rotations ``(theta, phi, psi) ~ N(0, scale *
0.0005 rad)`` (an axis-angle vector with those per-axis deviations).  The same standard-normal draws
are used for every scale of a (panicle, trial), so the scales differ only in magnitude.  The
unperturbed poses are the true poses where ``gt/`` exists (the response is then to known error),
else the dataset's poses.  The cloud is re-fused from the per-frame stereo clouds with the perturbed
poses, rendered with those poses and scored (:func:`perturb_poses`, then :func:`fuse_and_score`).

Each (panicle, scale, trial) is one unit whose row is one JSON file written atomically; a re-run
skips the units whose file exists, and ``noise.csv`` is always rebuilt from the unit files in a
fixed order.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from bench.experiments.frames import panicle_frames, redo_units, run_after_stereo
from bench.experiments.scoring import score_cloud
from bench.experiments.tables import GT_ERROR_COLUMNS, table_csv
from metrics.panicle_score import PanicleScore, ScoreConfig
from metrics.score_fields import TABLE_FIELDS
from reconstruct.camera import small_transform
from reconstruct.config import PipelineConfig
from reconstruct.evaluate import gt_errors
from reconstruct.frames import FrameCloud
from reconstruct.fuse import FuseConfig, FusedCloud, fuse
from reconstruct.io import Panicle, write_json, write_text
from reconstruct.units import RECORD_SUFFIX, record_problem, unit_key, write_record

TRANS_SIGMA_M = 0.0004
"""Translation noise per axis at scale 1 (the paper: 0.4 mm)."""
ROT_SIGMA_RAD = 0.0005
"""Rotation noise per axis at scale 1 (the paper: 0.0005 rad)."""


def noise_transforms(n_frames: int, scale: float, seed: int, panicle_index: int, trial: int) -> np.ndarray:
    """(n_frames, 4, 4) right-multiplied pose perturbations at ``scale`` (see the module docstring).

    The draws depend on ``(seed, panicle_index, trial)`` only, not on ``scale``.
    """
    rng = np.random.default_rng(np.random.SeedSequence([seed, panicle_index, trial]))
    z = rng.standard_normal((n_frames, 6))
    return np.stack(
        [small_transform(zi[:3] * scale * ROT_SIGMA_RAD, zi[3:] * scale * TRANS_SIGMA_M) for zi in z]
    )


def perturb_poses(poses: np.ndarray, scale: float, seed: int, panicle_index: int, trial: int) -> np.ndarray:
    """(n, 4, 4) camera-to-world ``poses``, each multiplied on the right by its :func:`noise_transforms`."""
    return np.einsum("nij,njk->nik", poses, noise_transforms(len(poses), scale, seed, panicle_index, trial))


class FusedScore(NamedTuple):
    """Frame clouds fused again with given poses, and what was measured on the result."""

    cloud: FusedCloud
    """The frame clouds fused with the caller's poses."""
    score: PanicleScore | None
    """The score rendered with the caller's poses; None where no score config was given."""
    gt_errors: dict | None
    """:func:`reconstruct.evaluate.gt_errors` of the poses and ``cloud``; None where not asked for or
    the panicle has no ``gt/``."""


def fuse_and_score(
    panicle: Panicle,
    frames: Sequence[FrameCloud],
    poses: np.ndarray,
    fuse_config: FuseConfig | None = None,
    *,
    score: ScoreConfig | None = None,
    gt_seed: int | None = None,
) -> FusedScore:
    """Fuse ``frames`` with ``poses``; score the cloud and measure its GT errors.

    The one re-fusion of the noise runs and of ``panicle check --pose-noise``, so that both measure
    the same thing (``bench.perf.metric_bias`` fuses once and scores with several renderers).

    Parameters
    ----------
    frames : the panicle's per-frame clouds (camera frame), one per pose.
    poses : (n, 4, 4) camera-to-world poses to fuse with (and to render with, for the score).
    fuse_config : the fusion settings (None: the default :class:`reconstruct.fuse.FuseConfig`).
    score : the score to compute; None skips it.
    gt_seed : the seed of :func:`reconstruct.evaluate.gt_errors`' subsampling; None skips the GT
        errors (so does a panicle without ``gt/``).
    """
    cloud = fuse(frames, poses, fuse_config)
    s = None if score is None else score_cloud(panicle, cloud.points, cloud.colors, cloud.frame, poses, score)
    errors = None
    if gt_seed is not None and panicle.has_gt:
        errors = gt_errors(panicle, poses, cloud, seed=gt_seed)
    return FusedScore(cloud, s, errors)


class TrialUnit:
    """What a unit of one panicle x noise scale x trial (``dataset``, ``run``, ``panicle``, ``scale``,
    ``trial`` fields) knows of its files: its row ``run/<KIND>/<panicle>/s<scale>_t<trial>.json``, its
    completion record beside it, its label and key.  ``KIND`` names the harness (``noise``, ``sweep``)."""

    KIND = "noise"

    @property
    def path(self) -> Path:
        """The unit's row: ``run/<KIND>/<panicle>/s<scale>_t<trial>.json``."""
        return Path(self.run) / self.KIND / self.panicle / f"s{self.scale:g}_t{self.trial}.json"

    @property
    def record(self) -> Path:
        """The unit's completion record, written after its row."""
        return self.path.with_name(self.path.stem + RECORD_SUFFIX)

    @property
    def label(self) -> str:
        """``<panicle> scale <s> trial <t>``, for messages."""
        return f"{self.panicle} scale {self.scale:g} trial {self.trial}"

    @property
    def key(self) -> str:
        """What makes this unit (:func:`reconstruct.units.unit_key`): all its fields but the run
        folder, the code, and the panicle's input files."""
        settings = {"unit": self.KIND, **{k: v for k, v in vars(self).items() if k not in ("dataset", "run")}}
        return unit_key(settings, [Path(self.dataset) / self.panicle])

    def problem(self) -> str | None:
        """Why this unit's files cannot be reused (:func:`reconstruct.units.record_problem`), or None."""
        return record_problem(self.record, self.key)

    def poses(self, panicle: Panicle) -> np.ndarray:
        """The unit's perturbed poses: the true poses where ``gt/`` exists (else the dataset's), with
        the noise of its scale, trial and seed (:func:`perturb_poses`)."""
        base = panicle.load_gt_poses() if panicle.has_gt else panicle.poses
        return perturb_poses(base, self.scale, self.seed, self.panicle_index, self.trial)


@dataclass(frozen=True)
class NoiseUnit(TrialUnit):
    """One panicle x noise scale x trial of a noise run."""

    dataset: str
    run: str
    panicle: str
    panicle_index: int
    """The panicle's position in the run (part of the noise draw's seed)."""
    scale: float
    trial: int
    seed: int
    """The run's noise seed (``--seed``)."""
    base: PipelineConfig
    """The pipeline config of the frame clouds and the fusion."""
    score: ScoreConfig
    """The score to compute."""


def noise_unit(u: NoiseUnit) -> dict:
    """Perturb, re-fuse, render, score one (panicle, scale, trial); writes its JSON row."""
    u.record.unlink(missing_ok=True)
    p, frames = panicle_frames(u.dataset, u.run, u.panicle, u.base)
    poses = u.poses(p)
    r = fuse_and_score(p, frames, poses, u.base.fuse, score=u.score, gt_seed=u.seed)
    row: dict[str, Any] = {
        "panicle": u.panicle,
        "scale": u.scale,
        "trial": u.trial,
        **{k: getattr(r.score, k) for k in TABLE_FIELDS},
    }
    if r.gt_errors is not None:
        row.update(r.gt_errors)
    write_json(u.path, row)
    write_record(u.record, u.key, [u.path])
    return row


NOISE_COLUMNS = ("panicle", "scale", "trial") + TABLE_FIELDS + GT_ERROR_COLUMNS
"""The columns of ``noise.csv``."""


def noise_run(
    dataset: Path,
    run: Path,
    panicle_ids: Sequence[str],
    scales: Sequence[float],
    trials: int,
    seed: int,
    base: PipelineConfig,
    score: ScoreConfig,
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
    todo = redo_units(units, NoiseUnit.problem, "noise")
    run_after_stereo(
        dataset, run, panicle_ids, base, todo, noise_unit, desc="noise", jobs=jobs, scheduler=scheduler
    )
    rows = [json.loads(u.path.read_text()) for u in units]
    write_text(run / "noise.csv", table_csv(rows, NOISE_COLUMNS))
    return run / "noise.csv"
