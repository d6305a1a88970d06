"""Paired comparison of two reconstructions of one capture, seed by seed (``panicle compare``).

A score's tolerance against an absolute baseline has to absorb everything that differs between
captures and runs; two reconstructions of the *same* capture scored on the *same* sampled seeds in
the *same* views differ only by the reconstruction.  The sampler's draw depends on the masks, the
photos and its seed only (:mod:`metrics.sampler`, :mod:`metrics.features`), so two ``score_seeds.csv``
of one panicle made with one sampler seed list the same patches; they are matched by
``(frame_id, seed, u, v)``.

For each score, with ``d = candidate - baseline`` signed so that ``d > 0`` is worse
(:data:`metrics.score_fields.LOWER_IS_BETTER`):

* the mean paired difference and its bootstrap 95 % interval (percentile, ``n_boot`` resamples of
  the seeds, seeded);
* the share of seeds that got worse (``d > 0``);
* the one-sided Wilcoxon signed-rank p-value of "the candidate is worse" (scipy, zeros dropped
  as Wilcox's method does);
* the mean difference relative to the baseline's mean score magnitude.

A score *fails* when ``p`` is below its level **and** the relative worsening exceeds ``margin``:
with hundreds of seeds a signed-rank test finds differences too small to matter, and the margin is
the practical floor.  The pooled comparison (all units' seeds) is tested at ``alpha``; each unit
(panicle x variant) at ``alpha / n_units`` (Bonferroni), so that testing every panicle as well does
not multiply the false alarms: a regression confined to one panicle still fails when it is strong.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import stats

from metrics.score_fields import LOWER_IS_BETTER
from reconstruct.check import DatasetError

PAIRED_SCORES = ("lovo_mse", "lovo_ssim", "lovo_rel_mse", "mse", "ssim", "rel_mse")
"""Per-seed columns of ``score_seeds.csv`` compared (leave-one-view-out first)."""
GATED_SCORES = ("lovo_mse", "lovo_ssim")
"""The scores whose failure fails the comparison by default (the paper's two, held out)."""
SCORE_MARGINS = (("lovo_ssim", 0.12),)
"""Default per-score margins (:attr:`PairedConfig.margins`) beside :attr:`PairedConfig.margin`: the
held-out SSIM of a no-change re-run moves about four times as much as the held-out MSE.  Both
defaults lie just above the largest per-panicle change measured between no-change re-runs
(``python -m bench.perf.paired_gate``; ``docs/notes/paired_gate.md``)."""
KEY = ("frame_id", "seed", "u", "v")
"""Columns that identify one sampled patch."""
_PANICLE_FIELD = {
    "lovo_mse": "lovo_ab_mse",
    "lovo_ssim": "lovo_ab_ssim",
    "lovo_rel_mse": "lovo_rel_ab_mse",
    "mse": "ab_mse",
    "ssim": "ab_ssim",
    "rel_mse": "rel_ab_mse",
}
"""Per-seed column -> the panicle score it averages (whose direction :data:`LOWER_IS_BETTER` gives)."""


@dataclass(frozen=True)
class PairedConfig:
    """Settings of :func:`compare_seeds`."""

    alpha: float = 0.01
    """Significance level of the one-sided signed-rank test."""
    margin: float = 0.03
    """Smallest relative worsening (mean difference / baseline mean magnitude) that fails, for every
    score not in ``margins``."""
    margins: tuple[tuple[str, float], ...] = SCORE_MARGINS
    """``(score, margin)`` pairs overriding ``margin`` for those scores."""
    per_unit: bool = True
    """Also test each unit (at ``alpha / n_units``) besides the pooled comparison; False gates on the
    pooled comparison alone (each unit is still reported)."""
    gated: tuple[str, ...] = GATED_SCORES
    """Scores that can fail the comparison; the others are reported only."""
    n_boot: int = 2000
    """Bootstrap resamples of the confidence interval."""
    seed: int = 0
    """Seed of the bootstrap."""

    def margin_of(self, score: str) -> float:
        """The margin that applies to ``score``."""
        return dict(self.margins).get(score, self.margin)


@dataclass(frozen=True)
class PairedResult:
    """One score of one comparison (a panicle x variant, or pooled)."""

    name: str
    """Where: ``PANICLE/VARIANT`` or ``pooled``."""
    score: str
    n: int
    """Matched seeds with a finite value on both sides."""
    base_mean: float
    cand_mean: float
    mean_diff: float
    """Mean of ``d`` (candidate - baseline, > 0 = worse)."""
    ci_low: float
    ci_high: float
    worse_share: float
    p_value: float
    """One-sided signed-rank p of "worse"; 1 when there is nothing to test."""
    relative: float
    """``mean_diff / |base_mean|`` (inf when the baseline mean is 0)."""
    gated: bool
    failed: bool

    def to_json(self) -> dict:
        """The result as plain JSON values (NaN and inf as None)."""
        return {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in self.__dict__.items()
        }


def read_seed_rows(path: Path) -> dict[tuple, dict[str, float]]:
    """``score_seeds.csv`` as ``{(frame_id, seed, u, v): {score: value}}`` (empty cells: NaN)."""
    if not path.is_file():
        raise DatasetError(
            f"{path}: no per-seed scores (score the reconstruction first: panicle reconstruct)"
        )
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        missing = [c for c in (*KEY, *PAIRED_SCORES[3:]) if c not in (reader.fieldnames or [])]
        if missing:
            raise DatasetError(f"{path}: not a score_seeds.csv (no column {missing[0]!r})")
        return seed_table(reader)


def seed_table(rows: Iterable[Mapping]) -> dict[tuple, dict[str, float]]:
    """Per-seed rows (``score_seeds.csv``'s, or :meth:`PanicleScore.seed_rows`) as
    ``{(frame_id, seed, u, v): {score: value}}``, the key as text (as the CSV writes it), missing or
    empty values NaN."""
    return {
        tuple(str(r[k]) for k in KEY): {
            s: float(r[s]) if r.get(s) not in (None, "") else math.nan for s in PAIRED_SCORES
        }
        for r in rows
    }


def paired_differences(base: Mapping[tuple, dict], cand: Mapping[tuple, dict], score: str) -> np.ndarray:
    """(n, 2) baseline and candidate values of ``score`` on the seeds both list with finite values."""
    keys = sorted(set(base) & set(cand))
    arr = np.array([(base[k][score], cand[k][score]) for k in keys], dtype=np.float64).reshape(-1, 2)
    return arr[np.isfinite(arr).all(axis=1)]


def compare_pairs(
    name: str, score: str, pairs: np.ndarray, config: PairedConfig, level: float | None = None
) -> PairedResult:
    """The :class:`PairedResult` of one score's (baseline, candidate) pairs, tested at ``level``
    (default ``config.alpha``)."""
    sign = 1.0 if LOWER_IS_BETTER[_PANICLE_FIELD[score]] else -1.0
    d = sign * (pairs[:, 1] - pairs[:, 0])
    n = len(d)
    if n == 0:
        nan = math.nan
        return PairedResult(
            name, score, 0, nan, nan, nan, nan, nan, nan, 1.0, nan, score in config.gated, False
        )
    base_mean, cand_mean = float(pairs[:, 0].mean()), float(pairs[:, 1].mean())
    mean = float(d.mean())
    rng = np.random.default_rng(np.random.SeedSequence([config.seed, n]))
    boot = d[rng.integers(0, n, (config.n_boot, n))].mean(axis=1)
    lo, hi = (float(v) for v in np.percentile(boot, [2.5, 97.5]))
    p = _signed_rank_p(d)
    rel = mean / abs(base_mean) if base_mean != 0 else (math.inf if mean > 0 else 0.0)
    gated = score in config.gated
    failed = gated and p < (config.alpha if level is None else level) and rel > config.margin_of(score)
    return PairedResult(
        name, score, n, base_mean, cand_mean, mean, lo, hi, float(np.mean(d > 0)), p, rel, gated, failed
    )


def _signed_rank_p(d: np.ndarray) -> float:
    """One-sided Wilcoxon signed-rank p-value of ``d > 0`` (1 when every difference is 0)."""
    nz = d[d != 0]
    if nz.size == 0:
        return 1.0
    return float(stats.wilcoxon(nz, alternative="greater").pvalue)


def compare_seeds(
    units: Iterable[tuple[str, Mapping[tuple, dict], Mapping[tuple, dict]]],
    config: PairedConfig | None = None,
) -> list[PairedResult]:
    """Every score of every ``(name, baseline rows, candidate rows)`` unit, then of all units pooled."""
    config = config or PairedConfig()
    out: list[PairedResult] = []
    pooled: dict[str, list[np.ndarray]] = {s: [] for s in PAIRED_SCORES}
    units = list(units)
    level = config.alpha / max(1, len(units))
    for name, base, cand in units:
        if not set(base) & set(cand):
            raise DatasetError(
                f"{name}: the two runs share no sampled seed (other datasets, or other sampler seeds?)"
            )
        for s in PAIRED_SCORES:
            pairs = paired_differences(base, cand, s)
            pooled[s].append(pairs)
            out.append(compare_pairs(name, s, pairs, config, level if config.per_unit else 0.0))
    for s in PAIRED_SCORES:
        out.append(
            compare_pairs("pooled", s, np.concatenate(pooled[s]) if pooled[s] else np.zeros((0, 2)), config)
        )
    return out


def run_units(
    base_run: Path, cand_run: Path, variants: tuple[str, str] | None = None
) -> list[tuple[str, Path, Path]]:
    """``(PANICLE/VARIANT, base csv, candidate csv)`` of every unit scored in both run folders.

    ``variants``: ``(base variant, candidate variant)`` to compare two variants of each panicle
    (e.g. of one ablation run) instead of each variant with the same-named one.
    """
    for run in (base_run, cand_run):
        if not run.is_dir():
            raise DatasetError(f"{run}: run folder not found")
    found = []
    pattern = "*/*/score_seeds.csv" if variants is None else f"*/{variants[0]}/score_seeds.csv"
    for csv_path in sorted(base_run.glob(pattern)):
        rel = csv_path.relative_to(base_run)
        pid, variant = rel.parts[0], rel.parts[1]
        other = cand_run / pid / (variant if variants is None else variants[1]) / "score_seeds.csv"
        if other.is_file():
            name = f"{pid}/{variant}" if variants is None else f"{pid}/{variants[1]} vs {variant}"
            found.append((name, csv_path, other))
    if not found:
        raise DatasetError(
            f"{base_run} and {cand_run}: no panicle/variant scored in both "
            "(RUN/<panicle>/<variant>/score_seeds.csv)"
        )
    return found


def failed(results: Sequence[PairedResult]) -> list[PairedResult]:
    """The results that fail (gated, significant and beyond the margin)."""
    return [r for r in results if r.failed]
