"""Benchmark harnesses: reconstruction runs, pose-noise injection, ablations, metric validation.

Work is split into units (panicle x variant, or panicle x noise scale x
trial) that run on a ``concurrent.futures`` executor: a local process pool
(``--jobs N``) or a Dask cluster (``--scheduler ADDRESS``; dask.distributed's
``Client.get_executor()`` is a concurrent.futures Executor). Each finished
unit is one JSON file written atomically; a re-run skips the units whose file
exists, and the tables (``noise.csv``, ``ablation.csv``, ...) are always
rebuilt from the unit files in a fixed order, so an interrupted and resumed
run gives the same bytes as an uninterrupted one.

Noise model (the paper's Fig. "Response of chosen metrics to introduced
noise"): every camera pose is multiplied on the right by a homogeneous
transform with translations ``(x, y, z) ~ N(0, scale * 0.4 mm)`` and rotations
``(theta, phi, psi) ~ N(0, scale * 0.0005 rad)`` (an axis-angle vector with
those per-axis deviations). The same standard-normal draws are used for every
scale of a (panicle, trial), so the scales differ only in magnitude. The
unperturbed poses are the true poses where ``gt/`` exists (the response is
then to known error), else the dataset's poses. The cloud is re-fused from the
per-frame stereo clouds with the perturbed poses, rendered with those poses
and scored.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import csv
import io
import json
import logging
import os
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from metrics.score import TABLE_FIELDS
from reconstruct.io import write_json, write_text

log = logging.getLogger(__name__)

TRANS_SIGMA_M = 0.0004
"""Translation noise per axis at scale 1 (the paper: 0.4 mm)."""
ROT_SIGMA_RAD = 0.0005
"""Rotation noise per axis at scale 1 (the paper: 0.0005 rad)."""
DEFAULT_SCALES = (0.0, 1.0, 2.0, 4.0, 8.0, 16.0)

_THREAD_VARS = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "LP_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
)


# ------------------------------------------------------------------ executors


@contextlib.contextmanager
def executor(jobs: int = 1, scheduler: str | None = None):
    """A concurrent.futures Executor: in-process (jobs=1), a process pool, or a Dask cluster.

    Pool workers are started with one thread per library (OpenMP, BLAS,
    llvmpipe) so ``jobs`` processes use ``jobs`` cores without oversubscription.
    """
    if scheduler:
        try:
            from dask.distributed import Client
        except ImportError:
            raise RuntimeError(
                "--scheduler needs dask.distributed: pip install 'dask[distributed]'"
            ) from None
        client = Client(scheduler)
        try:
            yield client.get_executor()
        finally:
            client.close()
        return
    if jobs <= 1:
        yield _InlineExecutor()
        return
    import multiprocessing as mp

    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    for k in _THREAD_VARS:
        os.environ[k] = "1"
    try:
        with cf.ProcessPoolExecutor(
            max_workers=jobs, mp_context=mp.get_context("spawn"), initializer=_worker_init
        ) as ex:
            yield ex
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _worker_init() -> None:
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass
    try:
        import cv2

        cv2.setNumThreads(1)  # OpenCV's own thread pool ignores OMP_NUM_THREADS
    except ImportError:  # pragma: no cover
        pass


class _InlineExecutor(cf.Executor):
    """Runs each call at submit time, in this process (``--jobs 1``: easy to debug, no pickling)."""

    def submit(self, fn, /, *args, **kwargs):
        fut: cf.Future = cf.Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - handed to the caller through the future
            fut.set_exception(exc)
        return fut


def run_units(
    units: Sequence,
    fn: Callable,
    *,
    jobs: int = 1,
    scheduler: str | None = None,
    desc: str = "units",
    ex: cf.Executor | None = None,
) -> list:
    """Run ``fn(unit)`` for every unit (done / total with ETA on a progress bar); results in unit order.

    ``ex``: an open executor to reuse (a pool's workers then start once for several stages); else one is made
    from ``jobs`` / ``scheduler`` for this call.
    """
    import time

    from tqdm import tqdm

    results: list[Any] = [None] * len(units)
    if not units:
        return results
    t0 = time.perf_counter()
    with (
        contextlib.nullcontext(ex) if ex is not None else executor(jobs, scheduler) as pool,
        tqdm(total=len(units), desc=desc, unit="unit", file=sys.stderr, disable=None) as bar,
    ):
        futures = {pool.submit(fn, u): k for k, u in enumerate(units)}
        for fut in cf.as_completed(futures):
            results[futures[fut]] = fut.result()
            bar.update(1)
    log.info("%s: %d unit(s) in %.1f s", desc, len(units), time.perf_counter() - t0)
    return results


# ------------------------------------------------------------------ shared pieces


def _panicle(dataset: str, pid: str, require_right: bool = True):
    from reconstruct.dataset import load_panicle

    return load_panicle(Path(dataset) / pid, require_right=require_right)


def prepare_frames(dataset: str, run: str, pid: str, base, only: Sequence[int] | None = None) -> int:
    """Per-frame clouds (cached) of one panicle, or of the frames ``only``, and the 2D count baseline
    (``count2d.json``, with the first chunk); returns the number of frames made."""
    from reconstruct.count2d import count2d
    from reconstruct.pipeline import frame_clouds

    p = _panicle(dataset, pid, require_right=base.stereo.backend == "sgbm" and base.depth_dir is None)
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
    from reconstruct.dataset import read_poses

    per = max(1, -(-2 * max(1, jobs) // max(1, len(pids))))
    out = []
    for pid in pids:
        n = len(read_poses(Path(dataset) / pid / "poses.json"))
        k = min(per, n)
        for c in range(k):
            idx = list(range(c * n // k, (c + 1) * n // k))
            out.append((str(dataset), str(run), pid, base, None if k == 1 else idx))
    return out


def score_cloud(panicle, points, colors, frame, poses, score_config):
    """Score a cloud against a panicle's photos (:class:`metrics.score.PanicleScore`)."""
    from metrics.score import score_panicle

    return score_panicle(points, colors, frame, panicle, poses, score_config)


def _score_json(s, extra: dict | None = None) -> dict:
    from reconstruct.provenance import provenance

    out = s.to_json()
    cfg = out.pop("config", None)
    out.update(extra or {})
    out.update(provenance(cfg, seed=(cfg or {}).get("sampler", {}).get("seed"), with_date=False))
    return out


SCORE_FIELDS = TABLE_FIELDS
"""The scores of a :class:`metrics.score.PanicleScore` that go into the noise and ablation rows."""


def _seed_rows_csv(s) -> str:
    rows = s.seed_rows()
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    return buf.getvalue()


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

    p = _panicle(
        u.dataset, u.panicle, require_right=u.base.stereo.backend == "sgbm" and u.base.depth_dir is None
    )
    frames = frame_clouds(p, u.base, cache_dir=Path(u.run) / u.panicle / "_frames")
    cfg = variant_config(u.variant, u.base)
    folder = u.folder
    rec = reconstruct_panicle(p, frames, cfg, out_dir=None, workers=u.threads)
    if u.score is not None:
        s = score_cloud(p, rec.cloud.points, rec.cloud.colors, rec.cloud.frame, rec.poses, u.score)
        write_text(folder / "score_seeds.csv", _seed_rows_csv(s))
        write_json(folder / "score.json", _score_json(s, {"variant": u.variant}))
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
        run_units(stereo_units(dataset, run, pids, base, jobs), _prepare_star, desc="stereo", ex=ex)
        run_units(todo, recon_unit, desc="reconstruct", ex=ex)
    return [read_recon_row(u.folder, u.panicle, u.variant) for u in units]


def _prepare_star(args) -> int:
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
    from reconstruct.fuse import fuse
    from reconstruct.pipeline import frame_clouds, gt_errors

    p = _panicle(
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
        run_units(stereo_units(dataset, run, pids, base, jobs), _prepare_star, desc="stereo", ex=ex)
        run_units(todo, noise_unit, desc="noise", ex=ex)
    rows = [json.loads(u.path.read_text()) for u in units]
    write_text(run / "noise.csv", table_csv(rows, NOISE_COLUMNS))
    return run / "noise.csv"


# ------------------------------------------------------------------ tables


def _fmt(v: Any) -> str:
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
        w.writerow([_fmt(r.get(c)) for c in columns])
    return buf.getvalue()


ABLATION_COLUMNS = (
    ("panicle", "variant")
    + SCORE_FIELDS
    + (
        "count",
        "clusters",
        "gt_seed_count",
        "trans_mm_median",
        "trans_mm_p90",
        "rot_deg_median",
        "rot_deg_p90",
        "chamfer_mm",
    )
)
SUMMARY_METRICS = (
    "ab_mse",
    "ab_ssim",
    "psnr",
    "lovo_ab_mse",
    "lovo_ab_ssim",
    "rel_ab_mse",
    "lovo_rel_ab_mse",
    "trans_mm_median",
    "rot_deg_median",
    "chamfer_mm",
    "count_error",
    "count_total_error",
)


def ablation_tables(rows: list[dict], variants: Sequence[str], gt_counts: dict[str, int]) -> tuple[str, str]:
    """``ablation.csv`` and ``ablation_summary.csv`` (mean and 95 % Student-t CI over panicles per variant)."""
    from reports.stats import mean_ci

    for r in rows:
        if r["panicle"] in gt_counts:
            r["gt_seed_count"] = gt_counts[r["panicle"]]
            r["count_error"] = r["count"] - gt_counts[r["panicle"]]
            if r.get("count_total") is not None:
                r["count_total_error"] = round(r["count_total"] - gt_counts[r["panicle"]], 1)
    summary = []
    for v in variants:
        sel = [r for r in rows if r["variant"] == v]
        out: dict[str, Any] = {"variant": v, "n_panicles": len(sel)}
        for m in SUMMARY_METRICS:
            vals = [r.get(m) for r in sel if r.get(m) is not None]
            ci = mean_ci(np.array(vals, dtype=np.float64)) if vals else None
            out[f"{m}_mean"] = ci.mean if ci else None
            out[f"{m}_ci_low"] = ci.low if ci else None
            out[f"{m}_ci_high"] = ci.high if ci else None
        summary.append(out)
    cols = ["variant", "n_panicles"] + [
        f"{m}_{s}" for m in SUMMARY_METRICS for s in ("mean", "ci_low", "ci_high")
    ]
    return table_csv(rows, ABLATION_COLUMNS + ("count_error", "count_total", "count_total_error")), table_csv(
        summary, cols
    )


# ------------------------------------------------------------------ metric validation


VALIDATION_METRICS = (
    "ab_mse",
    "ab_ssim",
    "lovo_ab_mse",
    "lovo_ab_ssim",
    "psnr",
    "rel_ab_mse",
    "lovo_rel_ab_mse",
)
TRUE_ERRORS = ("trans_mm_median", "rot_deg_median", "chamfer_mm")


def validation(noise_rows: list[dict] | None, ablation_rows: list[dict] | None) -> list[dict]:
    """Spearman correlations between each αβ metric and the true errors.

    Over all panicles x scales (noise, per-trial means) and over all
    panicles x variants (ablation); for noise also between the scale and each
    metric's per-panicle means (the paper's "response to introduced noise").
    A good metric has positive correlation for MSE and negative for SSIM/PSNR.
    Sources ``noise`` / ``ablation`` pool all panicles; ``noise-within`` /
    ``ablation-within`` are the mean over panicles of each panicle's own
    correlation (n = panicles with at least three rows), which leaves out the
    differences between panicles' baseline scores.  ``ablation-ceiling`` is the
    pooled correlation a metric would reach if it ranked every panicle's rows
    perfectly while keeping each panicle's own set of scores (its values
    re-assigned in the order of the true error, increasing for MSE, decreasing
    for SSIM and PSNR): what the panicles' differing baselines leave attainable.
    """
    from reports.stats import spearman

    out = []

    def rho(rows: list[dict], m: str, against: str) -> float | None:
        x = [r.get(against) for r in rows]
        y = [r.get(m) for r in rows]
        if any(v is None for v in x + y):
            return None
        return spearman(np.array(x, float), np.array(y, float))  # nan with fewer than 3 pairs

    def add(source: str, rows: list[dict], against: str) -> None:
        for m in VALIDATION_METRICS:
            pooled = rho(rows, m, against)
            if pooled is not None:
                out.append(
                    {"source": source, "metric": m, "against": against, "n": len(rows), "spearman": pooled}
                )
        # Within panicle: each panicle's own correlation, averaged over the panicles that have one.
        by: dict[str, list[dict]] = {}
        for r in rows:
            by.setdefault(str(r["panicle"]), []).append(r)
        for m in VALIDATION_METRICS:
            rhos = [v for rs in by.values() if (v := rho(rs, m, against)) is not None and np.isfinite(v)]
            if rhos:
                out.append(
                    {
                        "source": f"{source}-within",
                        "metric": m,
                        "against": against,
                        "n": len(rhos),
                        "spearman": float(np.mean(rhos)),
                    }
                )
        if source != "ablation":
            return
        for m in VALIDATION_METRICS:
            ideal: list[dict] = []
            for rs in by.values():
                if any(r.get(m) is None or r.get(against) is None for r in rs):
                    break
                vals = sorted(float(r[m]) for r in rs)
                if "mse" not in m:
                    vals = vals[::-1]
                order = sorted(range(len(rs)), key=lambda i: float(rs[i][against]))
                ideal += [{against: rs[i][against], m: v} for i, v in zip(order, vals)]
            else:
                if ideal:
                    out.append(
                        {
                            "source": "ablation-ceiling",
                            "metric": m,
                            "against": against,
                            "n": len(ideal),
                            "spearman": rho(ideal, m, against),
                        }
                    )

    if noise_rows:
        groups: dict[tuple, list[dict]] = {}
        for r in noise_rows:
            groups.setdefault((r["panicle"], float(r["scale"])), []).append(r)
        means = []
        for (pid, scale), rs in sorted(groups.items()):
            row = {"panicle": pid, "scale": scale}
            for k in VALIDATION_METRICS + TRUE_ERRORS:
                vals = [r.get(k) for r in rs if r.get(k) not in (None, "")]
                row[k] = float(np.mean(np.array(vals, float))) if vals else None
            means.append(row)
        add("noise", means, "scale")
        for e in TRUE_ERRORS:
            add("noise", means, e)
    if ablation_rows:
        for e in TRUE_ERRORS:
            add("ablation", ablation_rows, e)
    return out


def read_csv_rows(path: Path) -> list[dict]:
    """Rows of a table written by :func:`table_csv`, numbers parsed back."""

    def conv(v: str):
        if v == "":
            return None
        try:
            return int(v)
        except ValueError:
            try:
                return float(v)
            except ValueError:
                return v

    with open(path, newline="") as fh:
        return [{k: conv(v) for k, v in r.items()} for r in csv.DictReader(fh)]
