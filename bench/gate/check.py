"""CI regression gate: ``panicle check``.

Runs the pipeline on a fixed, seeded synthetic tier, scores and counts it,
and compares each tracked figure with a baseline file.

Figures (per panicle x variant, and ``overall`` = mean over panicles):
``ab_mse``, ``lovo_ab_mse``, ``lovo_rel_ab_mse`` (lower is better), ``ab_ssim``, ``lovo_ab_ssim``
(higher is better), ``trans_mm_median``, ``rot_deg_median`` (true pose error,
lower is better) and ``count_rel_error`` (|count - GT| / GT, lower is better).

Tolerances are measured, not chosen, and recorded in the baseline:

* run-to-run spread: ``--update`` reconstructs once and scores with
  ``n_run_seeds`` different sampler seeds (the only random choice in a run:
  which seeds λ samples; the reconstruction itself is deterministic, which
  the test suite checks by gating three unchanged runs). ``sigma_run`` is the
  standard deviation of a figure over those seeds.
* seed-to-seed spread: the same figure over the panicles of the tier
  (``sigma_panicles``); the overall figure is a mean over panicles, so a
  change smaller than ``sigma_panicles / sqrt(n)`` is within what another
  draw of panicles would give.

A figure is worse when it moves in its bad direction by more than
``tol = k_sigma * sigma_run + rel_floor * |baseline|`` (or is no longer finite), where ``k_sigma`` = 4
(a 4-sigma excursion of the sampler noise has probability < 1e-4 per figure)
and ``rel_floor`` = 0.1: figures that are exactly reproducible (pose error,
count) would otherwise fail on any float-level change; 10 % is a third of the
30 % degradation the gate must catch. Both numbers are recorded in the file.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any
from xml.sax.saxutils import escape

import numpy as np

from bench import synthetic as synth
from bench.experiments import fuse_and_score, panicle_frames, perturb_poses, score_cloud
from bench.experiments.paired import PAIRED_SCORES, PairedConfig, compare_seeds
from bench.gate.comparison import compare_figures
from metrics.panicle_score import PanicleScore, ScoreConfig
from metrics.sampler import SamplerConfig
from metrics.score_fields import LOWER_IS_BETTER as SCORE_LOWER_IS_BETTER
from reconstruct.check import DatasetError, InputError
from reconstruct.config import VARIANT_NAMES, PipelineConfig, variant_config
from reconstruct.io import load_dataset, write_json, write_text
from reconstruct.pipeline import reconstruct_panicle
from reconstruct.provenance import provenance

SCORE_FIGURES = ("ab_mse", "lovo_ab_mse", "lovo_rel_ab_mse", "ab_ssim", "lovo_ab_ssim")
"""The scores gated (their direction from :data:`metrics.score_fields.LOWER_IS_BETTER`)."""
ERROR_FIGURES = ("trans_mm_median", "rot_deg_median", "count_rel_error")
"""The true errors gated (true pose error, |count - GT| / GT): lower is better."""
FIGURES = SCORE_FIGURES + ERROR_FIGURES
"""Tracked figures, in the order a baseline file lists them."""
LOWER_IS_BETTER = {
    **{m: SCORE_LOWER_IS_BETTER[m] for m in SCORE_FIGURES},
    **dict.fromkeys(ERROR_FIGURES, True),
}
"""Which way each tracked figure improves.  A baseline written before a figure was tracked simply does
not gate it (:func:`compare` walks the baseline)."""
K_SIGMA = 4.0
"""Tolerance in run-to-run standard deviations (see the module docstring)."""
REL_FLOOR = 0.1
"""Tolerance floor, relative to the baseline value (see the module docstring)."""
BASELINE_VERSION = 1
"""The baseline file's ``format``."""
NOISE_SEED = 99
"""Seed of the pose noise of ``--pose-noise`` (trial 0 of :func:`bench.experiments.noise_transforms`)."""


@dataclass(frozen=True)
class CheckConfig:
    """What a check runs."""

    tier: str = "tiny"
    data_seed: int = 0
    """Seed of the synthetic data (fixed: the gate compares like with like)."""
    n_panicles: int | None = None
    """Panicles of the tier to use (None = the tier's default)."""
    variants: tuple[str, ...] = ("ours",)
    run_seed: int = 0
    """Sampler seed of this run's score."""
    pose_noise_scale: float = 0.0
    """Degrade the refined poses with the noise model at this scale (for testing the gate)."""
    overrides: tuple[tuple[str, str], ...] = ()
    """``(dotted.field, value)`` overrides of the pipeline config, e.g. ``("register.enabled", "false")``."""


def _coerce(text: str, current: Any) -> Any:
    """``text`` as a value of ``current``'s type (bool, int, float, a tuple of them, or text)."""
    if isinstance(current, bool):
        if text.lower() in ("1", "true", "yes", "on"):
            return True
        if text.lower() in ("0", "false", "no", "off"):
            return False
        raise InputError(f"expected a boolean, got {text!r}")
    try:
        if isinstance(current, int):
            return int(text)
        if isinstance(current, float):
            return float(text)
        if isinstance(current, tuple):
            return tuple(type(current[0])(t) for t in text.split(",")) if current else tuple(text.split(","))
    except ValueError as exc:  # the user's text is not a number: int() and float() say which
        raise InputError(str(exc)) from None
    return text


def apply_overrides(base, overrides: Sequence[tuple[str, str]]):
    """A copy of a (nested) frozen dataclass config with dotted fields replaced."""
    for key, value in overrides:
        parts = key.split(".")
        objs = [base]
        for p in parts[:-1]:
            if not hasattr(objs[-1], p):
                raise InputError(f"unknown config field {key!r}")
            objs.append(getattr(objs[-1], p))
        leaf = parts[-1]
        if not hasattr(objs[-1], leaf):
            raise InputError(f"unknown config field {key!r}")
        new = replace(objs[-1], **{leaf: _coerce(value, getattr(objs[-1], leaf))})
        for obj, p in zip(reversed(objs[:-1]), reversed(parts[:-1])):
            new = replace(obj, **{p: new})
        base = new
    return base


def ensure_data(work: Path, config: CheckConfig) -> Path:
    """The seeded synthetic dataset (synthesised once into ``work``)."""
    data = work / f"data-{config.tier}-s{config.data_seed}-n{config.n_panicles or 'default'}"
    if not (data / "panicles.csv").is_file():  # written last
        synth.synth_dataset(data, synth.make_config(config.tier, config.n_panicles, seed=config.data_seed))
    return data


def reconstruct_all(data: Path, run: Path, config: CheckConfig) -> dict:
    """Reconstruct every panicle x variant (fresh: the point of the gate is to rerun the pipeline).

    Returns ``{(panicle id, variant): (panicle, reconstruction, GT seed count)}``; with
    ``config.pose_noise_scale`` the refined poses are perturbed and the cloud fused again with them.
    """
    base = apply_overrides(PipelineConfig(), config.overrides)
    ds = load_dataset(data)
    out = {}
    for k, pid in enumerate(ds.panicle_ids):
        p, frames = panicle_frames(data, run, pid, base)
        for v in config.variants:
            rec = reconstruct_panicle(p, frames, apply_overrides(variant_config(v, base), config.overrides))
            if config.pose_noise_scale > 0:
                poses = perturb_poses(rec.poses, config.pose_noise_scale, NOISE_SEED, k, 0)
                noisy = fuse_and_score(p, frames, poses, base.fuse, gt_seed=0)
                rec = replace(rec, poses=poses, cloud=noisy.cloud, pose_error=noisy.gt_errors)
            out[(pid, v)] = (p, rec, int(ds.table[pid]["gt_seed_count"]))
    return out


def unit_figures(s: PanicleScore, pose_error: dict, count: int, gt_count: int) -> dict[str, float]:
    """The :data:`FIGURES` of one reconstruction: its scores, true pose error and relative count error."""
    return {
        **{m: getattr(s, m) for m in SCORE_FIGURES},
        "trans_mm_median": pose_error["trans_mm_median"],
        "rot_deg_median": pose_error["rot_deg_median"],
        "count_rel_error": abs(count - gt_count) / gt_count,
    }


def score_all(recs: dict, run_seed: int, seeds: dict | None = None) -> dict[str, dict[str, float]]:
    """Figures per ``<panicle>/<variant>`` and ``overall/<variant>``.

    ``seeds``: when given, filled with each ``<panicle>/<variant>``'s per-seed scores
    (:func:`compact_seed_rows`) for the paired comparison.
    """
    cfg = ScoreConfig(sampler=replace(SamplerConfig(), seed=run_seed), leave_one_view_out=True)
    figs: dict[str, dict[str, float]] = {}
    for (pid, v), (p, rec, gt) in recs.items():
        s = score_cloud(p, rec.cloud.points, rec.cloud.colors, rec.cloud.frame, rec.poses, cfg)
        figs[f"{pid}/{v}"] = unit_figures(s, rec.pose_error, rec.count.count, gt)
        if seeds is not None:
            seeds[f"{pid}/{v}"] = compact_seed_rows(s.seed_rows())
    for v in sorted({k.split("/")[1] for k in figs}):
        rows = [f for k, f in figs.items() if k.endswith("/" + v)]
        figs[f"overall/{v}"] = {m: float(np.mean([r[m] for r in rows])) for m in FIGURES}
    return figs


def measure(work: Path, config: CheckConfig, run_seeds: Sequence[int]) -> tuple[list[dict], float]:
    """Figures for each run seed (one reconstruction, scored per seed); returns them and the seconds taken."""
    samples, _, secs = measure_with_seeds(work, config, run_seeds)
    return samples, secs


def measure_with_seeds(
    work: Path, config: CheckConfig, run_seeds: Sequence[int]
) -> tuple[list[dict], dict, float]:
    """:func:`measure`, and the per-seed scores of the first run seed (``{unit: compact rows}``)."""
    t0 = time.perf_counter()
    data = ensure_data(work, config)
    run = work / f"run-{int(time.time() * 1000)}"
    recs = reconstruct_all(data, run, config)
    seeds: dict = {}
    samples = [score_all(recs, s, seeds if k == 0 else None) for k, s in enumerate(run_seeds)]
    return samples, seeds, time.perf_counter() - t0


SEED_KEY = ("frame_id", "seed", "u", "v")
"""Columns that identify a sampled seed in the baseline's per-seed scores."""


def compact_seed_rows(rows: list[dict]) -> list[list]:
    """Per-seed score rows as ``[frame_id, seed, u, v, *PAIRED_SCORES]`` lists, values to 6 significant
    digits (a baseline file of a few tens of kB; the current run is rounded alike before the test, so
    an unchanged pipeline differs by exactly 0)."""
    out = []
    for r in rows:
        vals = [float(f"{float(r[k]):.6g}") if r.get(k) is not None else None for k in PAIRED_SCORES]
        out.append(
            [
                str(r["frame_id"]),
                int(r["seed"]),
                float(f"{float(r['u']):.6g}"),
                float(f"{float(r['v']):.6g}"),
                *vals,
            ]
        )
    return out


def _seed_table(rows: list[list]) -> dict[tuple, dict[str, float]]:
    """Compact rows as :func:`bench.experiments.paired.compare_seeds` takes them."""
    return {
        tuple(r[:4]): {k: (math.nan if v is None else float(v)) for k, v in zip(PAIRED_SCORES, r[4:])}
        for r in rows
    }


def paired_rows(seeds: dict, baseline: dict, config: PairedConfig | None = None) -> list[dict]:
    """Check-table rows of the paired per-seed comparison of this run with the baseline's seeds.

    One row per gated score of each unit both have and of each variant's units pooled
    (``overall/<variant>``); ``worse`` where the paired test fails (:mod:`bench.experiments.paired`).  A
    baseline without per-seed scores gives none.
    """
    stored = baseline.get("seeds", {}).get("units", {})
    by_variant: dict[str, list] = {}
    for u in stored:
        if u in seeds:
            by_variant.setdefault(u.split("/")[1], []).append(
                (u, _seed_table(stored[u]), _seed_table(seeds[u]))
            )
    out = []
    for variant, units in by_variant.items():  # pooled per variant: the variants are different pipelines
        for r in compare_seeds(units, config):
            if not r.gated:
                continue
            name = f"overall/{variant}" if r.name == "pooled" else r.name
            note = f"paired: {100 * r.relative:+.1f}% on {r.n} seeds, p = {r.p_value:.2g}" if r.failed else ""
            out.append(
                {
                    "figure": f"paired {name}",
                    "metric": r.score,
                    "baseline": r.base_mean,
                    "value": r.cand_mean,
                    "delta": r.cand_mean - r.base_mean,
                    "tolerance": (config or PairedConfig()).margin_of(r.score) * abs(r.base_mean),
                    "worse": r.failed,
                    "note": note,
                }
            )
    return out


def build_baseline(
    samples: list[dict], config: CheckConfig, seconds: float, seeds: dict | None = None
) -> dict:
    """Baseline file content: value, spreads and tolerance of every figure; with ``seeds`` (the first
    run seed's per-seed scores, :func:`measure_with_seeds`) those too, for the paired comparison."""
    keys = list(samples[0])
    panicle_keys = [k for k in keys if not k.startswith("overall/")]
    figures = {}
    for key in keys:
        variant = key.split("/")[1]
        figures[key] = {}
        for m in FIGURES:
            vals = np.array([s[key][m] for s in samples], dtype=np.float64)
            value = float(vals.mean())
            sigma_run = float(vals.std(ddof=1)) if len(vals) > 1 else 0.0
            per_p = np.array(
                [samples[0][k][m] for k in panicle_keys if k.endswith("/" + variant)], dtype=np.float64
            )
            sigma_p = float(per_p.std(ddof=1)) if len(per_p) > 1 else 0.0
            tol = K_SIGMA * sigma_run + REL_FLOOR * abs(value)
            figures[key][m] = {
                "value": value,
                "sigma_run": sigma_run,
                "sigma_panicles": sigma_p,
                "n_panicles": int(len(per_p)),
                "tolerance": tol,
                "worse_if": "higher" if LOWER_IS_BETTER[m] else "lower",
            }
    return {
        "format": BASELINE_VERSION,
        "check": {
            "tier": config.tier,
            "data_seed": config.data_seed,
            "n_panicles": config.n_panicles,
            "variants": list(config.variants),
        },
        "tolerance_rule": {
            "k_sigma": K_SIGMA,
            "rel_floor": REL_FLOOR,
            "n_run_seeds": len(samples),
            "formula": "tol = k_sigma * sigma_run + rel_floor * |value|",
        },
        "seconds": seconds,
        "figures": figures,
        **({} if seeds is None else {"seeds": {"columns": [*SEED_KEY, *PAIRED_SCORES], "units": seeds}}),
        "provenance": provenance(config, seed=config.data_seed),
    }


def _missing_row(key: str) -> dict:
    return {
        "figure": key,
        "metric": "*",
        "baseline": None,
        "value": None,
        "delta": None,
        "tolerance": None,
        "worse": True,
        "note": "missing from this run",
    }


def compare(figs: dict, baseline: dict) -> list[dict]:
    """Every tracked figure with its delta; ``worse`` where it moved beyond tolerance in the bad direction.

    figs : ``{"<panicle>/<variant>" or "overall/<variant>": {figure: value}}`` (:func:`score_all`).
    baseline : the baseline file's content (:func:`load_baseline`); its figures, tolerances and
        directions are what is compared (:func:`bench.gate.comparison.compare_figures`), in its order.
    Returns one row per figure (``figure``, ``metric``, ``baseline``, ``value``, ``delta``,
    ``tolerance``, ``worse``, ``note``); a group missing from ``figs`` is one worse row.
    """
    out = []
    for key, ms in baseline["figures"].items():
        if key not in figs:
            out.append(_missing_row(key))
            continue
        rows = compare_figures(
            figs[key],
            {m: b["value"] for m, b in ms.items()},
            {m: b["worse_if"] == "higher" for m, b in ms.items()},
            {m: b["tolerance"] for m, b in ms.items()},
            nonfinite_is_worse=True,
        )
        out += [
            {
                "figure": key,
                "metric": c.name,
                "baseline": c.baseline,
                "value": c.value,
                "delta": c.delta,
                "tolerance": c.tolerance,
                "worse": c.worse,
                "note": "",
            }
            for c in rows
        ]
    return out


def table(rows: list[dict], only_worse: bool) -> str:
    """The rows of :func:`compare` as a text table (only the worse ones with ``only_worse``)."""
    rows = [r for r in rows if r["worse"] or not only_worse]
    lines = [
        f"{'figure':24s} {'metric':16s} {'baseline':>12s} {'now':>12s} {'change':>9s} {'tolerance':>10s}"
    ]
    for r in rows:
        if r["value"] is None:
            lines.append(
                f"{r['figure']:24s} {r['metric']:16s} {'':>12s} {'':>12s} {'':>9s} {'':>10s}  {r['note']}"
            )
            continue
        rel = f"{100 * r['delta'] / abs(r['baseline']):+.1f}%" if r["baseline"] else "n/a"
        lines.append(
            f"{r['figure']:24s} {r['metric']:16s} {r['baseline']:12.5g} {r['value']:12.5g} {rel:>9s} "
            f"{r['tolerance']:10.3g}" + ("  WORSE" if r["worse"] else "")
        )
    return "\n".join(lines)


def junit_xml(rows: list[dict], seconds: float) -> str:
    """A JUnit report: one test case per figure x metric, failed where worse."""
    n_fail = sum(r["worse"] for r in rows)
    parts = [
        f'<?xml version="1.0" encoding="UTF-8"?>\n<testsuite name="panicle check" tests="{len(rows)}" '
        f'failures="{n_fail}" time="{seconds:.1f}">'
    ]
    for r in rows:
        name = escape(f"{r['figure']} {r['metric']}", {'"': "&quot;"})
        parts.append(f'  <testcase classname="panicle.check" name="{name}">')
        if r["worse"]:
            msg = escape(
                r["note"]
                or f"{r['metric']} {r['baseline']:.5g} -> {r['value']:.5g} (tolerance {r['tolerance']:.3g})",
                {'"': "&quot;"},
            )
            parts.append(f'    <failure message="{msg}"/>')
        parts.append("  </testcase>")
    parts.append("</testsuite>\n")
    return "\n".join(parts)


def load_baseline(path: Path) -> dict:
    """A baseline file's content; :class:`DatasetError` when it is missing, corrupt or of another format."""
    if not path.is_file():
        raise DatasetError(
            f"{path}: baseline not found (create it with `panicle check --update --baseline {path}`)"
        )
    try:
        b = json.loads(path.read_text(encoding="utf-8-sig"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path}: corrupt baseline JSON ({exc})") from None
    if not isinstance(b, dict) or b.get("format") != BASELINE_VERSION:
        raise DatasetError(f"{path}: not a panicle check baseline (format {BASELINE_VERSION})")
    problem = baseline_problem(b)
    if problem is not None:
        raise DatasetError(f"{path}: {problem}")
    return b


def baseline_problem(b: dict) -> str | None:
    """What is wrong inside a baseline's content, or None: its ``check`` settings (a known tier and
    variants), and every figure a finite value with a finite tolerance >= 0 (a NaN value or
    tolerance is a figure that can never fail; a negative one fails on an improvement)."""
    chk, figures = b.get("check"), b.get("figures")
    if not isinstance(chk, dict) or not isinstance(figures, dict) or not figures:
        return "a baseline needs a 'check' object and a non-empty 'figures' object"
    if not isinstance(chk.get("tier"), str) or chk["tier"] not in synth.TIERS:
        return f"check.tier {chk.get('tier')!r} is not a tier ({', '.join(synth.TIERS)})"
    for field, none_ok in (("data_seed", False), ("n_panicles", True)):
        x = chk.get(field)
        if not ((none_ok and x is None) or (isinstance(x, int) and not isinstance(x, bool) and x >= 0)):
            return f"check.{field} must be an integer >= 0{' or null' if none_ok else ''}; got {x!r}"
    names = chk.get("variants")
    if (
        not isinstance(names, list)
        or not names
        or any(not isinstance(v, str) or v not in VARIANT_NAMES for v in names)
    ):
        return f"check.variants {names!r} must list known variants ({', '.join(VARIANT_NAMES)})"
    for key, ms in figures.items():
        if not isinstance(ms, dict):
            return f"figures[{key!r}] must be an object of figures"
        for m, f in ms.items():
            where = f"figures[{key!r}][{m!r}]"
            if not isinstance(f, dict) or f.get("worse_if") not in ("higher", "lower"):
                return f"{where} needs 'value', 'tolerance' and 'worse_if' ('higher' or 'lower')"
            for field in ("value", "tolerance"):
                x = f.get(field)
                if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                    return f"{where}.{field} must be a finite number; got {x!r}"
            if f["tolerance"] < 0:
                return f"{where}.tolerance must be >= 0; got {f['tolerance']!r}"
    return None


def write_baseline(path: Path, baseline: dict) -> None:
    """Write a baseline (:func:`build_baseline`) as JSON."""
    write_json(path, baseline)


def write_junit(path: Path, rows: list[dict], seconds: float) -> None:
    """Write :func:`junit_xml` of the rows."""
    write_text(path, junit_xml(rows, seconds))
