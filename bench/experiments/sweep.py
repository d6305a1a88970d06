"""The paper's metric selection, reproduced: every patch comparison's response to injected pose noise.

One unit per (panicle, noise scale, trial), as in :mod:`bench.experiments.noise` (the same noise
draws for the same ``--seed``): the poses are perturbed, the cloud is fused again and rendered once
per view (and once per view without that view's points, for the leave-one-view-out versions); each
sampled seed's photo and render crops are then compared in every way of
:data:`metrics.sweep.COMBINATIONS` and for every smoothing sigma of ``smooths`` (render once, compare
many).  A unit's row holds the mean over its seeds of each ``(smooth, plain or lovo, combination)``
and the true pose error.

``sweep.csv`` has one row per panicle × scale × trial × measure (a combination at one smoothing,
plain or leave-one-view-out); ``sweep_summary.csv`` one row per measure: the pooled Spearman
correlation with the noise scale and with the true median camera error, the mean of the
per-panicle correlations, and an effect size: the mean change from scale 0 to ``effect_scale`` over
the pooled standard deviation across trials, signed so that positive is "got worse".
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from bench.experiments.frames import panicle_frames, redo_units, run_after_stereo
from bench.experiments.noise import NoiseUnit
from bench.experiments.tables import table_csv
from metrics.panicle_score import ScoreConfig, score_panicle
from metrics.patches import centre_pixel, half_size
from metrics.sweep import COMBINATIONS, LOWER_IS_BETTER, PAPER, combination_table
from reconstruct.config import PipelineConfig
from reconstruct.evaluate import gt_errors
from reconstruct.fuse import fuse
from reconstruct.io import write_json, write_text
from reconstruct.units import write_record

SWEEP_COLUMNS = ("panicle", "scale", "trial", "measure", "smooth", "lovo", "combination", "value",
                 "trans_mm_median", "rot_deg_median")  # fmt: skip
"""The columns of ``sweep.csv``."""
SUMMARY_COLUMNS = ("measure", "smooth", "lovo", "combination", "paper", "spearman_scale", "spearman_error",
                   "spearman_scale_per_panicle", "effect_size", "n")  # fmt: skip
"""The columns of ``sweep_summary.csv``."""


def measure_name(smooth: float, lovo: bool, combination: str) -> str:
    """``[lovo/]s<smooth>/<combination>``: one measure of the sweep."""
    return f"{'lovo/' if lovo else ''}s{smooth:g}/{combination}"


@dataclass(frozen=True)
class SweepUnit(NoiseUnit):
    """One panicle × noise scale × trial of a sweep: a noise unit's draw and files (under ``sweep/``),
    compared at every smoothing sigma of ``smooths``."""

    KIND = "sweep"

    smooths: tuple[float, ...] = (0.0, 1.0, 2.0)


def sweep_unit(u: SweepUnit) -> dict:
    """Perturb, fuse, render once and compare every way; writes the unit's JSON row."""
    u.record.unlink(missing_ok=True)
    p, frames = panicle_frames(u.dataset, u.run, u.panicle, u.base)
    poses = u.poses(p)
    cloud = fuse(frames, poses, u.base.fuse)
    alpha, beta, held_out, radii = [], [], [], []

    def on_seed(i, seed, photo, window, lovo_window):
        x, y = centre_pixel((seed.u, seed.v))
        h = half_size(seed.radius_px)
        alpha.append(photo[y - h : y + h + 1, x - h : x + h + 1].copy())
        beta.append(window.rgb)
        held_out.append(None if lovo_window is None else lovo_window.rgb)
        radii.append(seed.radius_px)

    score_panicle(cloud.points, cloud.colors, cloud.frame, p, poses, replace(u.score, smooth_sigma_px=0.0),
                  on_seed=on_seed)  # fmt: skip
    err = gt_errors(p, poses, cloud, seed=u.seed) if p.has_gt else {}
    values = {}
    lovo = [j for j, b in enumerate(held_out) if b is not None]
    for s in u.smooths:  # every seed at once (metrics.sweep.combination_table)
        for lv, rows in ((False, range(len(alpha))), (True, lovo)):
            rows = list(rows)
            if rows:
                crops = [held_out[j] if lv else beta[j] for j in rows]
                table = combination_table([alpha[j] for j in rows], crops, [radii[j] for j in rows], s)
                means = np.nanmean(table, axis=0)
                values.update({measure_name(s, lv, c): float(m) for c, m in zip(COMBINATIONS, means)})
    row = {
        "panicle": u.panicle,
        "scale": u.scale,
        "trial": u.trial,
        "values": values,
        "trans_mm_median": err.get("trans_mm_median"),
        "rot_deg_median": err.get("rot_deg_median"),
    }
    write_json(u.path, row)
    write_record(u.record, u.key, [u.path])
    return row


def sweep_rows(unit_rows: Sequence[dict]) -> list[dict]:
    """The rows of ``sweep.csv`` (:data:`SWEEP_COLUMNS`) from the units' rows, in their order."""
    out = []
    for r in unit_rows:
        for measure, value in r["values"].items():
            lovo = measure.startswith("lovo/")
            smooth, combination = measure.removeprefix("lovo/").split("/", 1)
            out.append(
                {
                    "panicle": r["panicle"],
                    "scale": r["scale"],
                    "trial": r["trial"],
                    "measure": measure,
                    "smooth": float(smooth[1:]),
                    "lovo": int(lovo),
                    "combination": combination,
                    "value": value,
                    "trans_mm_median": r["trans_mm_median"],
                    "rot_deg_median": r["rot_deg_median"],
                }
            )
    return out


def _spearman(x: np.ndarray, y: np.ndarray) -> float:
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3 or np.ptp(x[ok]) == 0 or np.ptp(y[ok]) == 0:
        return float("nan")
    return float(spearmanr(x[ok], y[ok]).statistic)


def summary_rows(rows: Sequence[dict], effect_scale: float = 2.0) -> list[dict]:
    """One row per measure (:data:`SUMMARY_COLUMNS`); correlations are signed so that a measure that
    gets worse with the error is positive (an SSIM that falls gives +1, as an MSE that rises)."""
    by_measure: dict[str, list[dict]] = {}
    for r in rows:
        by_measure.setdefault(r["measure"], []).append(r)
    out = []
    for measure, rs in by_measure.items():
        comb = rs[0]["combination"]
        sign = 1.0 if LOWER_IS_BETTER[comb] else -1.0
        v = sign * np.array([r["value"] for r in rs], dtype=np.float64)
        scale = np.array([r["scale"] for r in rs], dtype=np.float64)
        err = np.array([np.nan if r["trans_mm_median"] is None else r["trans_mm_median"] for r in rs])
        per = [
            _spearman(v[idx], scale[idx])
            for pid in sorted({r["panicle"] for r in rs})
            for idx in [np.array([r["panicle"] == pid for r in rs])]
        ]
        at0, at_s = v[scale == 0], v[scale == effect_scale]
        spread = np.sqrt(np.nanmean([np.nanvar(v[scale == s], ddof=1) for s in np.unique(scale)
                                     if (scale == s).sum() > 1]))  # fmt: skip
        effect = (
            (np.nanmean(at_s) - np.nanmean(at0)) / spread if at0.size and at_s.size and spread > 0 else np.nan
        )
        out.append(
            {
                "measure": measure,
                "smooth": rs[0]["smooth"],
                "lovo": rs[0]["lovo"],
                "combination": comb,
                "paper": int(comb in PAPER),
                "spearman_scale": _spearman(v, scale),
                "spearman_error": _spearman(v, err),
                "spearman_scale_per_panicle": float(np.nanmean(per)) if np.isfinite(per).any() else np.nan,
                "effect_size": float(effect),
                "n": len(rs),
            }
        )
    return out


def sweep_run(
    dataset: Path,
    run: Path,
    panicle_ids: Sequence[str],
    scales: Sequence[float],
    trials: int,
    seed: int,
    base: PipelineConfig,
    score: ScoreConfig,
    smooths: Sequence[float] = (0.0, 1.0, 2.0),
    *,
    jobs: int = 1,
    scheduler: str | None = None,
) -> tuple[Path, Path]:
    """All (panicle, scale, trial) units, then ``sweep.csv`` and ``sweep_summary.csv`` from the unit files."""
    units = [
        SweepUnit(
            str(dataset), str(run), pid, k, float(s), t, seed, base, score, tuple(float(x) for x in smooths)
        )
        for k, pid in enumerate(panicle_ids)
        for s in scales
        for t in range(trials)
    ]
    todo = redo_units(units, SweepUnit.problem, "sweep")
    run_after_stereo(
        dataset, run, panicle_ids, base, todo, sweep_unit, desc="sweep", jobs=jobs, scheduler=scheduler
    )
    rows = sweep_rows([json.loads(u.path.read_text()) for u in units])
    write_text(run / "sweep.csv", table_csv(rows, SWEEP_COLUMNS))
    effect_scale = 2.0 if 2.0 in scales else float(sorted(scales)[min(1, len(scales) - 1)])
    summary = sorted(
        summary_rows(rows, effect_scale), key=lambda r: -np.nan_to_num(r["spearman_error"], nan=-2)
    )
    write_text(run / "sweep_summary.csv", table_csv(summary, SUMMARY_COLUMNS))
    return run / "sweep.csv", run / "sweep_summary.csv"
