"""The HTML report of a run folder (``panicle report RUN --out DIR``).

Reads only what the run wrote (DESIGN.md "Run output"): ``noise.csv``,
``ablation.csv``, ``validation.csv``, ``<panicle>/count2d.json`` and the
``<panicle>/<variant>/`` files, plus the dataset's ``panicles.csv`` (ground
truth count and weight), ``synth.json`` (tier) and, for the qualitative
figure, the photos and calibration. Nothing of the pipeline is recomputed;
the one exception is the optional re-render of a saved ``cloud.ply`` for the
rendered seed patches (reading a result, not making one).

Every number on the page comes from a CSV written beside ``index.html``
(inputs and results side by side), computed with :mod:`reports.stats`:

* ablation / noise means with 95 % Student-t CIs (:func:`~reports.stats.mean_ci`) over panicles;
* count fits: :func:`~reports.stats.linear_fit` (R²) and :func:`~reports.stats.split_rmse`
  (the paper's "10-fold RMSE using a 75/25 train/test split"); the response is the
  ground truth, so the RMSE is in seeds (or grams) of ground truth.

2D vs 3D (the paper's "Benefits of 3D Data over 2D"): only panicles whose
``count2d.json`` says ``all_fully_visible`` (the panicle lies wholly inside
all four 90° views). The single 2D view of each is one of its four views,
drawn by ``numpy.random.default_rng(view_seed).integers(4)`` once per panicle
in sorted panicle-id order; the pick is written to ``count2d_vs_3d.csv``.
The view-spread figure refits ground truth on all four views of every such
panicle and extrapolates each view's count with that line.
"""

from __future__ import annotations

import datetime as _dt
import html
import json
import logging
import math
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from metrics.score import TABLE_FIELDS
from reports import figures
from reports.stats import linear_fit, mean_ci, split_rmse

log = logging.getLogger(__name__)

PAPER_VARIANTS = ("ours", "no-shift", "no-final-opt", "full-cloud-icp", "arm-kinematics")
"""The five variants in the paper's order."""

VARIANT_FILES = ("run.json", "count.json", "score.json")
"""A sub-folder of a panicle folder holding one of these is a variant's result."""


@dataclass(frozen=True)
class ReportConfig:
    """Settings of the report's own statistics and pictures (recorded on the page)."""

    n_splits: int = 10
    """Random train/test splits of :func:`reports.stats.split_rmse`."""
    test_fraction: float = 0.25
    """Test share of each split (the paper's 75/25)."""
    split_seed: int = 0
    """Seed of the splits."""
    view_seed: int = 0
    """Seed of the pick of the single 2D view per panicle (one of the four 90° views)."""
    n_seed_patches: int = 3
    """Best and worst seeds (by patch SSIM) shown each in the qualitative figure."""
    max_cloud_points: int = 80_000
    """Points drawn in the cloud picture (a seeded random subset above this)."""
    render_patches: bool = True
    """Re-render the saved cloud.ply for the rendered seed patches (else photo patches only)."""

    def __post_init__(self):
        if self.n_splits < 1 or not 0 < self.test_fraction < 1:
            raise ValueError(
                f"n_splits must be >= 1 and 0 < test_fraction < 1; got {self.n_splits}, {self.test_fraction}"
            )


class ReportError(ValueError):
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


def _opt_json(path: Path) -> dict | None:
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
            meta = _opt_json(f / "run.json")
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
    run.synth = _opt_json(path / "synth.json")


# ------------------------------------------------------------------ HTML helpers


def _isnum(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


def fmt(v: Any, spec: str = ".4g") -> str:
    """Display text of a value (NaN / None -> "n/a")."""
    if v is None or (_isnum(v) and not math.isfinite(float(v))):
        return "n/a"
    if _isnum(v):
        if spec.endswith("d"):
            return format(int(round(float(v))), spec)
        return format(float(v), spec) if spec else str(v)
    return str(v)


def num(v: Any, key: str, spec: str = ".4g") -> str:
    """A number on the page, tagged with its key and exact value (``data-key``, ``data-value``)."""
    exact = repr(float(v)) if _isnum(v) else ""
    return f'<span class="num" data-key="{html.escape(key)}" data-value="{exact}">{html.escape(fmt(v, spec))}</span>'


def esc(v: Any) -> str:
    return html.escape(str(v))


def table_html(
    df: pd.DataFrame,
    specs: dict[str, str] | None = None,
    key: Callable[[dict, str], str | None] | None = None,
    labels: dict[str, str] | None = None,
) -> str:
    """An HTML table of ``df``; numeric cells carry ``data-value`` (and ``data-key`` when ``key`` names one)."""
    specs, labels = specs or {}, labels or {}
    head = "".join(f"<th>{esc(labels.get(c, c))}</th>" for c in df.columns)
    body = []
    for rec in df.to_dict("records"):
        cells = []
        for c in df.columns:
            v = rec[c]
            k = key(rec, c) if key else None
            if _isnum(v):
                attr = f' data-value="{float(v)!r}"' + (f' data-key="{esc(k)}"' if k else "")
                cells.append(f'<td class="n"{attr}>{esc(fmt(v, specs.get(c, ".4g")))}</td>')
            else:
                cells.append(f"<td>{esc('' if v is None or (isinstance(v, float) and v != v) else v)}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def figure_html(files: tuple[str, str], alt: str, caption: str) -> str:
    png, svg = files
    return (
        f'<figure><img src="{esc(png)}" alt="{esc(alt)}"><figcaption>{caption} '
        f'<a href="{esc(svg)}">SVG</a></figcaption></figure>'
    )


def note(text: str) -> str:
    return f'<p class="note">{text}</p>'


@dataclass
class Section:
    id: str
    title: str
    body: list[str] = field(default_factory=list)


class Writer:
    """Writes CSV tables and figures into the output folder and remembers them for the file list."""

    def __init__(self, out: Path):
        self.out = Path(out)
        self.files: list[tuple[str, str]] = []

    def csv(self, df: pd.DataFrame, name: str, what: str) -> str:
        df.to_csv(self.out / name, index=False, float_format="%.10g", lineterminator="\n")
        self.files.append((name, what))
        return name

    def copy(self, src: Path, name: str, what: str) -> str:
        shutil.copyfile(src, self.out / name)
        self.files.append((name, what))
        return name

    def figure(self, fig, stem: str, what: str) -> tuple[str, str]:
        files = figures.save(fig, self.out, stem)
        self.files.append((files[0], what + " (PNG)"))
        self.files.append((files[1], what + " (SVG)"))
        return files


def _link(name: str) -> str:
    return f'<a href="{esc(name)}"><code>{esc(name)}</code></a>'


# ------------------------------------------------------------------ per-panicle tables


SCORE_KEYS = TABLE_FIELDS  # the columns bench/harness.py writes into noise.csv and ablation.csv
ERROR_KEYS = ("trans_mm_median", "trans_mm_p90", "rot_deg_median", "rot_deg_p90", "chamfer_mm")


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
            c = _opt_json(f / "count.json")
            if c:
                row["count"], row["clusters"] = c.get("count"), c.get("clusters")
            s = _opt_json(f / "score.json")
            if s:
                row.update({k: s.get(k) for k in SCORE_KEYS})
            e = _opt_json(f / "pose_error.json")
            if e:
                row.update({k: e.get(k) for k in ERROR_KEYS})
            rows.append(row)
    df = pd.DataFrame(rows)
    for k in ("count",) + SCORE_KEYS + ERROR_KEYS:
        if k in df.columns:
            df[k] = pd.to_numeric(df[k], errors="coerce")
    return df, "<panicle>/<variant>/{count,score,pose_error}.json"


def _has(df: pd.DataFrame, col: str) -> bool:
    return col in df.columns and bool(np.isfinite(pd.to_numeric(df[col], errors="coerce")).any())


def ci_rows(df: pd.DataFrame, by: str, metrics: Sequence[str], order: Sequence) -> pd.DataFrame:
    """Mean and 95 % CI of each metric over the rows of each ``by`` group (:func:`mean_ci`)."""
    out = []
    for g in order:
        sel = df[df[by] == g]
        for m in metrics:
            ci = mean_ci(pd.to_numeric(sel[m], errors="coerce").to_numpy(float))
            out.append({by: g, "metric": m, "n": ci.n, "mean": ci.mean, "ci_low": ci.low, "ci_high": ci.high})
    return pd.DataFrame(out, columns=[by, "metric", "n", "mean", "ci_low", "ci_high"])


def _ci_wide(
    ci: pd.DataFrame, by: str, metrics: Sequence[str], order: Sequence, label: Callable[[Any], str]
) -> str:
    head = "".join(
        f"<th>{esc(figures.METRIC_LABELS.get(m, m))}<br><small>mean [95 % CI]</small></th>" for m in metrics
    )
    rows = []
    for g in order:
        cells = [f"<td>{esc(label(g))}</td>"]
        n = ci[(ci[by] == g)]["n"].max()
        cells.append(f'<td class="n">{fmt(n, "d") if _isnum(n) else "0"}</td>')
        for m in metrics:
            r = ci[(ci[by] == g) & (ci["metric"] == m)].iloc[0]
            k = f"{by}.{g:g}" if _isnum(g) else f"{by}.{g}"
            cells.append(
                f'<td class="n">{num(r["mean"], f"{k}.{m}.mean")} '
                f"<small>[{num(r['ci_low'], f'{k}.{m}.ci_low')}, {num(r['ci_high'], f'{k}.{m}.ci_high')}]</small></td>"
            )
        rows.append("<tr>" + "".join(cells) + "</tr>")
    return (
        f"<table><thead><tr><th>{esc(by)}</th><th>panicles</th>{head}</tr></thead>"
        f"<tbody>{''.join(rows)}</tbody></table>"
    )


# ------------------------------------------------------------------ sections


def section_ablation(run: Run, w: Writer) -> Section:
    sec = Section("ablation", "Reconstruction quality: ablation of the pipeline")
    if not run.variants and "ablation" not in run.tables:
        sec.body.append(
            note(
                "No ablation in this run (no <code>ablation.csv</code> and no <code>&lt;panicle&gt;/&lt;variant&gt;/</code> folders). "
                "Run <code>panicle ablate DATASET --out RUN</code>."
            )
        )
        return sec
    df, source = per_panicle_results(run)
    metrics = [m for m in ("ab_mse", "ab_ssim", "lovo_rel_ab_mse", "trans_mm_median") if _has(df, m)]
    have = set(df["variant"]) if "variant" in df.columns else set()
    variants = [v for v in PAPER_VARIANTS if v in have] + sorted(have - set(PAPER_VARIANTS))
    missing = [v for v in PAPER_VARIANTS if v not in have]
    cols = [
        c
        for c in ("panicle", "variant", "count", "gt_seed_count") + SCORE_KEYS + ERROR_KEYS
        if c in df.columns
    ]
    w.csv(
        df[cols],
        "ablation_per_panicle.csv",
        f"per panicle x variant scores and true errors (input; from {source})",
    )
    if not metrics:
        sec.body.append(
            note(
                "The variant folders hold no <code>score.json</code> or <code>pose_error.json</code>: nothing to compare "
                "(reconstruct without <code>--no-score</code>)."
            )
        )
        return sec
    ci = ci_rows(df, "variant", metrics, variants)
    w.csv(
        ci, "ablation_ci.csv", "mean and 95 % CI over panicles per variant and metric (reports.stats.mean_ci)"
    )
    files = w.figure(figures.ablation_bars(ci, variants, metrics), "ablation", "ablation bars")
    sec.body.append(
        "<p>Each pipeline variant's reconstruction scored against the photos without ground truth "
        "(αβ-MSE: lower is better; αβ-SSIM: higher is better"
        + (
            "; leave-one-view-out relative αβ-MSE, each seed's error over its photo patch's gradient energy and so "
            "comparable between captures: lower is better"
            if "lovo_rel_ab_mse" in metrics
            else ""
        )
        + ")"
        + (
            ", beside the <em>true</em> median camera-pose error that only synthetic data can give"
            if "trans_mm_median" in metrics
            else ""
        )
        + ". Bars: mean over panicles; whiskers: 95 % confidence interval of that mean (Student t).</p>"
    )
    sec.body.append(
        figure_html(
            files,
            "ablation bar charts",
            f"Ablation, {len(variants)} variants, inputs {_link('ablation_per_panicle.csv')}, "
            f"values {_link('ablation_ci.csv')}.",
        )
    )
    sec.body.append(_ci_wide(ci, "variant", metrics, variants, lambda v: figures.VARIANT_LABELS.get(v, v)))
    if missing:
        sec.body.append(
            note(
                f"Missing variants: {esc(', '.join(missing))} (run <code>panicle ablate</code> for all five)."
            )
        )
    if "trans_mm_median" not in metrics:
        sec.body.append(
            note(
                "No true pose error (<code>pose_error.json</code> is written only where the dataset has <code>gt/</code>)."
            )
        )
    return sec


def section_noise(run: Run, w: Writer) -> Section:
    sec = Section("noise", "Metric response to injected pose noise")
    if "noise" not in run.tables:
        sec.body.append(
            note("No <code>noise.csv</code> in this run. Run <code>panicle noise DATASET --out RUN</code>.")
        )
        return sec
    df = run.tables["noise"]
    need = [c for c in ("panicle", "scale") if c not in df.columns]
    if need:
        raise ReportError(f"{run.root / 'noise.csv'}: no column {need[0]!r}")
    metrics = [m for m in ("ab_mse", "ab_ssim", "lovo_rel_ab_mse", "trans_mm_median") if _has(df, m)]
    cols = [c for c in SCORE_KEYS + ERROR_KEYS if c != "n_seeds" and c in df.columns]
    per = df.groupby(["panicle", "scale"], sort=True)[cols].mean().reset_index()
    per.insert(2, "n_trials", df.groupby(["panicle", "scale"], sort=True).size().to_numpy())
    w.csv(per, "noise_per_panicle.csv", "per panicle x scale means over trials (input; from noise.csv)")
    scales = sorted(per["scale"].unique())
    ci = ci_rows(per, "scale", metrics, scales)
    w.csv(ci, "noise_ci.csv", "mean and 95 % CI over panicles per noise scale and metric")
    files = w.figure(figures.noise_response(ci, metrics), "noise_response", "noise response")
    sec.body.append(
        "<p>Every camera pose perturbed by Gaussian noise (translation σ = scale × 0.4 mm, rotation σ = scale × 0.0005 rad), "
        "the cloud re-fused and scored. A useful metric rises (MSE) or falls (SSIM) steadily with the noise. "
        f"{per['panicle'].nunique()} panicles, {len(scales)} scales, up to {int(per['n_trials'].max())} trial(s) each "
        "(trials averaged per panicle first); whiskers: 95 % CI over panicles.</p>"
    )
    sec.body.append(
        figure_html(
            files,
            "metric vs noise scale",
            f"Noise response; inputs {_link('noise_per_panicle.csv')}, values {_link('noise_ci.csv')}.",
        )
    )
    sec.body.append(_ci_wide(ci, "scale", metrics, scales, lambda s: f"{s:g}"))
    return sec


_EXPECTED_SIGN = {
    "ab_mse": 1,
    "lovo_ab_mse": 1,
    "ab_ssim": -1,
    "lovo_ab_ssim": -1,
    "psnr": -1,
    "rel_ab_mse": 1,
    "lovo_rel_ab_mse": 1,
}


def section_validation(run: Run, w: Writer) -> Section:
    sec = Section("validation", "How far to trust the metric: rank correlation with the true error")
    if "validation" not in run.tables:
        sec.body.append(
            note(
                "No <code>validation.csv</code> in this run. Run <code>panicle validate RUN</code> "
                "(needs noise.csv or ablation.csv on a dataset with ground truth)."
            )
        )
        return sec
    df = run.tables["validation"].copy()
    need = [c for c in ("source", "metric", "against", "n", "spearman") if c not in df.columns]
    if need:
        raise ReportError(f"{run.root / 'validation.csv'}: no column {need[0]!r}")
    w.copy(run.root / "validation.csv", "validation.csv", "Spearman correlations (copied from the run)")
    sign = df["metric"].map(_EXPECTED_SIGN)
    df["expected sign"] = sign.map({1: "+", -1: "−"}).fillna("")
    df["agrees"] = np.where(
        np.isfinite(df["spearman"]) & sign.notna(), np.where(np.sign(df["spearman"]) == sign, "yes", "no"), ""
    )
    sec.body.append(
        "<p>Spearman rank correlation between each ground-truth-free score and the known error "
        "(noise scale, true pose error, Chamfer distance to the true surface). Errors grow with MSE and shrink with "
        "SSIM/PSNR, so a trustworthy metric has the expected sign and |ρ| near 1. Rows <code>noise</code> and "
        "<code>ablation</code> pool every panicle (panicles differ in texture, so their scores differ even at equal "
        "error; <code>rel_ab_mse</code> and <code>lovo_rel_ab_mse</code> divide each seed's αβ-MSE by its photo "
        "patch's own gradient energy, which takes out most of that difference); rows <code>*-within</code> average "
        "each panicle's own correlation (n = panicles): how well the metric "
        "ranks reconstructions of the same capture, which is how it is used to compare pipelines. Rows "
        "<code>ablation-ceiling</code> are the pooled correlation a metric would reach if it ranked every "
        "panicle's variants perfectly with that panicle's own scores: how much of the pooled gap is the "
        "panicles' differing baselines rather than the metric.</p>"
    )
    sec.body.append(
        table_html(
            df[["source", "metric", "against", "n", "spearman", "expected sign", "agrees"]],
            {"n": "d", "spearman": "+.3f"},
            key=lambda r, c: (
                f"validation.{r['source']}.{r['metric']}.{r['against']}" if c == "spearman" else None
            ),
        )
    )
    return sec


# ---- counting


FIT_LABELS = {
    "count_3d_vs_gt": "ground-truth count on 3D count (ours)",
    "count_3d_vs_weight": "seed weight on 3D count (ours; completed with hidden seeds where the run has it)",
    "count_3d_total_vs_gt": "ground-truth count on 3D count completed with hidden seeds (ours)",
    "count_3d_total_vs_gt_2d_subset": "ground-truth count on completed 3D count, same panicles as the 2D fit",
    "count_2d_single_vs_gt": "ground-truth count on one 2D view's count",
    "count_3d_vs_gt_2d_subset": "ground-truth count on 3D count, same panicles as the 2D fit",
    "count_2d_all_views_vs_gt": "ground-truth count on 2D count, all four views per panicle",
}
"""What each fit in ``fits.csv`` is (response on predictor)."""


def _total_fit(df: pd.DataFrame, name: str, cfg: ReportConfig) -> tuple[dict | None, pd.Series]:
    """The GT count fitted on the completed count over the rows that have one (None below two), and those rows."""
    has_t = np.isfinite(df["count_3d_total"])
    if has_t.sum() < 2:
        return None, has_t
    return _fit_row(
        name,
        "count_3d_total",
        "gt_seed_count",
        df.loc[has_t, "count_3d_total"],
        df.loc[has_t, "gt_seed_count"],
        "seeds",
        cfg,
    ), has_t


def _fit_row(name: str, xname: str, yname: str, x, y, unit: str, cfg: ReportConfig) -> dict:
    x, y = np.asarray(x, float), np.asarray(y, float)
    row = {
        "fit": name,
        "what": FIT_LABELS.get(name, ""),
        "x": xname,
        "y": yname,
        "n": int(np.sum(np.isfinite(x) & np.isfinite(y))),
        "slope": math.nan,
        "intercept": math.nan,
        "r2": math.nan,
        "split_rmse": math.nan,
        "unit": unit,
        "n_splits": cfg.n_splits,
        "test_fraction": cfg.test_fraction,
        "split_seed": cfg.split_seed,
        "note": "",
    }
    try:
        f = linear_fit(x, y)
        row.update(slope=f.slope, intercept=f.intercept, r2=f.r2)
        row["split_rmse"] = split_rmse(
            x, y, n_splits=cfg.n_splits, test_fraction=cfg.test_fraction, seed=cfg.split_seed
        )
    except ValueError as exc:
        row["note"] = str(exc)
    return row


def _panel(row: dict, x, y, xlabel: str, ylabel: str, title: str, color: str = "#1f77b4") -> dict:
    return {
        "x": x,
        "y": y,
        "slope": row["slope"],
        "intercept": row["intercept"],
        "r2": row["r2"],
        "rmse": row["split_rmse"],
        "unit": row["unit"],
        "xlabel": xlabel,
        "ylabel": ylabel,
        "title": title,
        "color": color,
    }


def _gt_column(run: Run, col: str) -> dict[str, float]:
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


def counts_3d(run: Run, variant: str = "ours", key: str = "count") -> dict[str, float]:
    """Seed count per panicle of ``variant`` (count.json; ablation.csv where a folder lacks it).

    ``key="count"``: the visible seeds (local maxima); ``key="total"``: that count
    completed with the hidden seeds (count.json's ``total_estimate``, ablation's ``count_total``).
    """
    jkey, ckey = ("count", "count") if key == "count" else ("total_estimate", "count_total")
    out = {}
    for pid in run.panicles:
        f = run.folder(pid, variant)
        c = _opt_json(f / "count.json") if f else None
        if c and c.get(jkey) is not None:
            out[pid] = float(c[jkey])
    if "ablation" in run.tables and ckey in run.tables["ablation"].columns:
        t = run.tables["ablation"]
        for p, v in zip(t.loc[t["variant"] == variant, "panicle"], t.loc[t["variant"] == variant, ckey]):
            if p not in out and np.isfinite(v):
                out[str(p)] = float(v)
    return out


def _fits_table(rows: list[dict], keyprefix: str = "fit") -> str:
    df = pd.DataFrame(rows)[["fit", "what", "n", "slope", "intercept", "r2", "split_rmse", "unit"]]
    return table_html(
        df,
        {"n": "d", "slope": ".4g", "intercept": ".4g", "r2": ".3f", "split_rmse": ".4g"},
        key=lambda r, c: (
            f"{keyprefix}.{r['fit']}.{c}" if c in ("n", "slope", "intercept", "r2", "split_rmse") else None
        ),
        labels={"r2": "R²", "split_rmse": "10-split RMSE"},
    )


def section_counts(run: Run, w: Writer, cfg: ReportConfig, fits: list[dict]) -> Section:
    sec = Section("count", "Seed count vs ground truth and seed weight")
    c3 = counts_3d(run)
    gt, wt = _gt_column(run, "gt_seed_count"), _gt_column(run, "gt_seed_weight_g")
    if not c3:
        sec.body.append(
            note(
                "No 3D count of variant <code>ours</code> (<code>&lt;panicle&gt;/ours/count.json</code>). "
                "Run <code>panicle reconstruct DATASET --out RUN</code>."
            )
        )
        return sec
    if not gt:
        sec.body.append(
            note("No ground-truth count: " + esc(run.dataset_note or "panicles.csv has no gt_seed_count"))
        )
        return sec
    pids = [p for p in sorted(c3) if p in gt]
    tot = counts_3d(run, key="total")
    df = pd.DataFrame(
        {
            "panicle": pids,
            "variety": [
                str(run.gt.loc[p, "variety"])
                if run.gt is not None and "variety" in run.gt.columns and p in run.gt.index
                else ""
                for p in pids
            ],
            "count_3d": [c3[p] for p in pids],
            "count_3d_total": [tot.get(p, math.nan) for p in pids],
            "gt_seed_count": [gt[p] for p in pids],
            "gt_seed_weight_g": [wt.get(p, math.nan) for p in pids],
        }
    )
    w.csv(
        df,
        "count_fit.csv",
        "3D count (variant ours; visible seeds and completed with hidden seeds) with ground-truth "
        "count and seed weight per panicle (input)",
    )
    r_count = _fit_row(
        "count_3d_vs_gt", "count_3d", "gt_seed_count", df["count_3d"], df["gt_seed_count"], "seeds", cfg
    )
    panels = [
        _panel(
            r_count,
            df["count_3d"],
            df["gt_seed_count"],
            "3D count, visible seeds (ours)",
            "ground-truth count",
            "visible count → ground truth",
        )
    ]
    rows = [r_count]
    r_total, has_t = _total_fit(df, "count_3d_total_vs_gt", cfg)
    if r_total is not None:
        rows.append(r_total)
        panels.append(
            _panel(
                r_total,
                df.loc[has_t, "count_3d_total"],
                df.loc[has_t, "gt_seed_count"],
                "3D count with hidden seeds (ours)",
                "ground-truth count",
                "completed count → ground truth",
                "#ff7f0e",
            )
        )
    r_w = None
    if np.isfinite(df["gt_seed_weight_g"]).any():
        xw = df["count_3d_total"] if r_total is not None else df["count_3d"]
        r_w = _fit_row(
            "count_3d_vs_weight",
            "count_3d_total" if r_total is not None else "count_3d",
            "gt_seed_weight_g",
            xw,
            df["gt_seed_weight_g"],
            "g",
            cfg,
        )
        rows.append(r_w)
        panels.append(
            _panel(
                r_w,
                xw,
                df["gt_seed_weight_g"],
                "3D count (ours)",
                "seed weight, g",
                "count → seed weight",
                "#2ca02c",
            )
        )
    fits.extend(rows)
    files = w.figure(figures.fit_panels(panels), "count_fit", "count fits")
    text = (
        f"<p>Least-squares line of the ground truth on our method's 3D count over {len(pids)} panicles. "
        f"Visible seeds (the paper's count: local maxima of the seed density): R² = {num(r_count['r2'], 'count.r2', '.3f')}; "
        f"predicting the ground-truth count from it misses by {num(r_count['split_rmse'], 'count.split_rmse', '.4g')} seeds "
        f"on average (RMSE on held-out panicles, {cfg.n_splits} random {1 - cfg.test_fraction:.0%}/{cfg.test_fraction:.0%} splits). "
        "Hidden interior seeds are never seen, and their share varies with the panicle's size and compactness, so the "
        "visible count tracks the total only loosely. "
    )
    if r_total is not None:
        text += (
            f"Completed with the hidden seeds (the counted seeds as the outer layer, the envelope inside it filled "
            "at one seed per spacing cubed, "
            f"<code>reconstruct.count.estimate_total</code>): R² = {num(r_total['r2'], 'count.total.r2', '.3f')}, RMSE "
            f"{num(r_total['split_rmse'], 'count.total.split_rmse', '.4g')} seeds. "
        )
    text += (
        f"For seed weight: R² = {num(r_w['r2'], 'weight.r2', '.3f')}, RMSE "
        f"{num(r_w['split_rmse'], 'weight.split_rmse', '.3g')} g per panicle.</p>"
        if r_w is not None
        else "No seed weight in panicles.csv.</p>"
    )
    sec.body.append(text)
    sec.body.append(
        figure_html(
            files,
            "count vs ground truth scatter",
            f"Count fits; inputs {_link('count_fit.csv')}, fit values {_link('fits.csv')}.",
        )
    )
    sec.body.append(_fits_table(rows))
    for r in rows:
        if r["note"]:
            sec.body.append(note(f"{esc(r['fit'])}: {esc(r['note'])}"))
    missing = sorted(set(c3) - set(gt))
    if missing:
        sec.body.append(note(f"No ground truth for {esc(', '.join(missing))}: left out."))
    return sec


def section_2d3d(run: Run, w: Writer, cfg: ReportConfig, fits: list[dict]) -> Section:
    sec = Section("count2d", "2D single-view counts vs 3D counts")
    if not run.count2d:
        sec.body.append(
            note(
                "No <code>&lt;panicle&gt;/count2d.json</code> in this run (written by <code>panicle reconstruct</code>)."
            )
        )
        return sec
    gt, c3, ct = _gt_column(run, "gt_seed_count"), counts_3d(run), counts_3d(run, key="total")
    if not gt:
        sec.body.append(
            note("No ground-truth count: " + esc(run.dataset_note or "panicles.csv has no gt_seed_count"))
        )
        return sec
    visible = sorted(p for p, d in run.count2d.items() if d.get("all_fully_visible"))
    cut = sorted(p for p in run.count2d if p not in visible)
    elig = [p for p in visible if p in gt and len(run.count2d[p].get("counts_90", [])) == 4]
    if len(elig) < len(visible):
        sec.body.append(
            note(
                f"Left out (no ground truth or not four views): {esc(', '.join(sorted(set(visible) - set(elig))))}."
            )
        )
    sec.body.append(
        f"<p>Following the paper, only panicles lying wholly inside all four views 90° apart are used: "
        f"{len(elig)} of {len(run.count2d)}"
        + (f" (cut by the frame: {esc(', '.join(cut))})" if cut else "")
        + ". "
        f"For each, one of its four views is drawn at random (numpy <code>default_rng({cfg.view_seed})</code>, one draw per "
        "panicle in sorted id order) as the single 2D image; its count is the number of segmented seed instances.</p>"
    )
    if len(elig) < 2:
        sec.body.append(note("Fewer than two eligible panicles: no 2D/3D comparison."))
        return sec
    rng = np.random.default_rng(cfg.view_seed)
    rows, views = [], []
    for p in elig:
        d = run.count2d[p]
        k = int(rng.integers(4))
        ids, az = d.get("views_90", [""] * 4), d.get("azimuth_deg", [math.nan] * 4)
        rows.append(
            {
                "panicle": p,
                "gt_seed_count": gt[p],
                "count_3d": c3.get(p, math.nan),
                "count_3d_total": ct.get(p, math.nan),
                "view_pick": k,
                "frame_id": str(ids[k]),
                "azimuth_deg": az[k],
                "count_2d": float(d["counts_90"][k]),
            }
        )
        for j in range(4):
            views.append(
                {
                    "panicle": p,
                    "gt_seed_count": gt[p],
                    "view": j,
                    "frame_id": str(ids[j]),
                    "azimuth_deg": az[j],
                    "count_2d": float(d["counts_90"][j]),
                }
            )
    df, vw = pd.DataFrame(rows), pd.DataFrame(views)
    r2d = _fit_row(
        "count_2d_single_vs_gt",
        "count_2d",
        "gt_seed_count",
        df["count_2d"],
        df["gt_seed_count"],
        "seeds",
        cfg,
    )
    has3 = np.isfinite(df["count_3d"])
    r3d = _fit_row(
        "count_3d_vs_gt_2d_subset",
        "count_3d",
        "gt_seed_count",
        df.loc[has3, "count_3d"],
        df.loc[has3, "gt_seed_count"],
        "seeds",
        cfg,
    )
    rtot, has_t = _total_fit(df, "count_3d_total_vs_gt_2d_subset", cfg)
    rall = _fit_row(
        "count_2d_all_views_vs_gt",
        "count_2d",
        "gt_seed_count",
        vw["count_2d"],
        vw["gt_seed_count"],
        "seeds",
        cfg,
    )
    fits.extend([r2d, r3d] + ([rtot] if rtot else []) + [rall])
    # the 3D prediction marked in the spread figure: the completed count where there is one
    best, bx = (rtot, "count_3d_total") if rtot else (r3d, "count_3d")
    df["count_3d_predicted"] = best["slope"] * df[bx] + best["intercept"]
    df["count_3d_predicted_pct_of_gt"] = 100.0 * df["count_3d_predicted"] / df["gt_seed_count"]
    vw["extrapolated"] = rall["slope"] * vw["count_2d"] + rall["intercept"]
    vw["extrapolated_pct_of_gt"] = 100.0 * vw["extrapolated"] / vw["gt_seed_count"]
    spread = (
        vw.groupby("panicle", sort=True)
        .agg(
            gt_seed_count=("gt_seed_count", "first"),
            min_pct_of_gt=("extrapolated_pct_of_gt", "min"),
            max_pct_of_gt=("extrapolated_pct_of_gt", "max"),
        )
        .reset_index()
    )
    spread["range_pct_of_gt"] = spread["max_pct_of_gt"] - spread["min_pct_of_gt"]
    w.csv(
        df,
        "count2d_vs_3d.csv",
        "eligible panicles: GT, 3D counts (visible, completed), the picked 2D view and its count "
        "(input), 3D prediction",
    )
    w.csv(
        vw,
        "count2d_views.csv",
        "all four 90° views per eligible panicle: 2D count and its extrapolation (fit on all views)",
    )
    w.csv(spread, "count2d_spread.csv", "per panicle range of the four extrapolated counts, % of GT")
    panels = [
        _panel(
            r2d,
            df["count_2d"],
            df["gt_seed_count"],
            "2D count (one view)",
            "ground-truth count",
            "single 2D view → GT",
            "#9467bd",
        ),
        _panel(
            r3d,
            df["count_3d"],
            df["gt_seed_count"],
            "3D count, visible (ours)",
            "ground-truth count",
            "3D visible → GT",
        ),
    ]
    if rtot:
        panels.append(
            _panel(
                rtot,
                df.loc[has_t, "count_3d_total"],
                df.loc[has_t, "gt_seed_count"],
                "3D count with hidden (ours)",
                "ground-truth count",
                "3D completed → GT",
                "#ff7f0e",
            )
        )
    f1 = w.figure(figures.fit_panels(panels), "count2d_vs_3d", "2D vs 3D fits")
    text = (
        f"<p>Single 2D view: R² = {num(r2d['r2'], 'count2d.single.r2', '.3f')}, RMSE "
        f"{num(r2d['split_rmse'], 'count2d.single.split_rmse', '.4g')} seeds; 3D count of the visible seeds on the same panicles: "
        f"R² = {num(r3d['r2'], 'count2d.3d.r2', '.3f')}, RMSE {num(r3d['split_rmse'], 'count2d.3d.split_rmse', '.4g')} seeds"
    )
    if rtot:
        text += (
            f"; completed with the hidden seeds: R² = {num(rtot['r2'], 'count2d.3d_total.r2', '.3f')}, RMSE "
            f"{num(rtot['split_rmse'], 'count2d.3d_total.split_rmse', '.4g')} seeds"
        )
    sec.body.append(text + ".</p>")
    sec.body.append(
        figure_html(
            f1,
            "2D and 3D count fits",
            f"2D vs 3D; inputs {_link('count2d_vs_3d.csv')}, fits {_link('fits.csv')}.",
        )
    )
    sec.body.append(_fits_table([r2d, r3d] + ([rtot] if rtot else []) + [rall]))
    if not np.isfinite(rall["slope"]):
        sec.body.append(note(f"No view-spread figure: {esc(rall['note'])}"))
        return sec
    shown = has_t if rtot else has3  # panicles with the count the prediction came from
    f2 = w.figure(
        figures.view_spread(
            vw,
            df.loc[shown, ["panicle"]].assign(
                predicted_pct_of_gt=df.loc[shown, "count_3d_predicted_pct_of_gt"]
            ),
        ),
        "count2d_spread",
        "2D view spread",
    )
    rng_pct = spread["range_pct_of_gt"].to_numpy(float)
    sec.body.append(
        f"<p>How much the answer depends on which side of the panicle the camera sees: the line of GT on 2D count refitted on "
        f"all four views of every panicle (R² = {num(rall['r2'], 'count2d.all.r2', '.3f')}, {rall['n']} images) extrapolates each "
        f"view to a full count. The four views of one panicle span a median of {num(float(np.median(rng_pct)), 'count2d.spread.median_pct', '.3g')} % "
        f"of its ground truth (largest {num(float(np.max(rng_pct)), 'count2d.spread.max_pct', '.3g')} %).</p>"
    )
    sec.body.append(
        figure_html(
            f2,
            "per-panicle spread of 2D extrapolations",
            f"Per-panicle spread over the four 90° views (dots; cross: the 3D count's fitted value); "
            f"values {_link('count2d_views.csv')}, {_link('count2d_spread.csv')}.",
        )
    )
    return sec


# ---- qualitative


def _pick_panicle(run: Run, variant: str) -> str | None:
    """The panicle of ``variant`` with the median ab_ssim (first in id order on ties), else the first with seeds."""
    cand = []
    for pid in run.panicles:
        f = run.folder(pid, variant)
        if f and (f / "score_seeds.csv").is_file():
            s = _opt_json(f / "score.json") or {}
            v = s.get("ab_ssim")
            cand.append((pid, float(v) if _isnum(v) else math.nan))
    if not cand:
        return None
    ok = sorted([c for c in cand if math.isfinite(c[1])], key=lambda c: (c[1], c[0]))
    return ok[(len(ok) - 1) // 2][0] if ok else cand[0][0]


def _read_image(path: Path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


def _crop(img: np.ndarray, x: int, y: int, s: int) -> np.ndarray:
    """(2s+1)-square around pixel (x, y), zero-padded where it leaves the image."""
    pad = np.pad(img, ((s, s), (s, s)) + ((0, 0),) * (img.ndim - 2))
    return pad[y : y + 2 * s + 1, x : x + 2 * s + 1]


def _cloud_and_poses(run: Run, pid: str, variant: str):
    from metrics.cloud_io import read_cloud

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


def section_qualitative(run: Run, w: Writer, cfg: ReportConfig) -> Section:
    sec = Section("qualitative", "What the scores look at")
    variant = (
        "ours" if any("ours" in vs for vs in run.variants.values()) else (run.variant_names() or [None])[0]
    )
    pid = _pick_panicle(run, variant) if variant else None
    if pid is None:
        sec.body.append(note("No <code>score_seeds.csv</code> in any variant folder: no seed patches."))
    else:
        _seed_patch_block(run, w, cfg, pid, variant, sec)
    cpid = pid or next(
        (
            p
            for p in run.panicles
            if run.folder(p, variant or "") and (run.folder(p, variant) / "cloud.ply").is_file()
        ),
        None,
    )
    if cpid is None:
        sec.body.append(note("No <code>cloud.ply</code> in this run: no cloud picture."))
    else:
        _cloud_block(run, w, cfg, cpid, variant, sec)
    return sec


def _seed_patch_block(run: Run, w: Writer, cfg: ReportConfig, pid: str, variant: str, sec: Section) -> None:
    from metrics.patches import CONTEXT_PX, cut_patch, half_size

    f = run.folder(pid, variant)
    seeds = read_table(f / "score_seeds.csv")
    need = [c for c in ("frame_id", "u", "v", "radius", "mse", "ssim") if c not in seeds.columns]
    if need:
        raise ReportError(f"{f / 'score_seeds.csv'}: no column {need[0]!r}")
    seeds = seeds[np.isfinite(seeds["ssim"])].sort_values(
        ["ssim", "frame_id", "u"], ascending=[False, True, True], kind="stable"
    )
    k = min(cfg.n_seed_patches, len(seeds) // 2) or min(1, len(seeds))
    pick = (
        pd.concat([seeds.head(k).assign(which="best"), seeds.tail(k).iloc[::-1].assign(which="worst")])
        if len(seeds) > 1
        else seeds.assign(which="only")
    )
    pick.insert(0, "panicle", pid)
    pick.insert(1, "variant", variant)
    w.csv(pick, "seed_patches.csv", f"the seeds shown (rows of {pid}/{variant}/score_seeds.csv)")
    left = run.dataset / pid / "left" if run.dataset else None
    if left is None or not left.is_dir():
        sec.body.append(
            note(
                f"Photos not available ({esc(run.dataset_note or 'no left/ folder')}): the seeds' scores are in "
                f"{_link('seed_patches.csv')}, without patches."
            )
        )
        return
    renders, why = {}, None
    score = _opt_json(f / "score.json") or {}
    if cfg.render_patches:
        try:
            renders = _render_frames(run, pid, variant, sorted(set(pick["frame_id"])), score)
        except (ImportError, OSError, RuntimeError, ValueError) as exc:
            why = f"{type(exc).__name__}: {exc}"
            log.warning("rendered patches skipped: %s", why)
    rows = []
    for r in pick.to_dict("records"):
        img = _read_image(left / f"{r['frame_id']}.png")
        x, y = int(math.floor(r["u"] + 0.5)), int(math.floor(r["v"] + 0.5))
        s = half_size(r["radius"])
        ren = renders.get(r["frame_id"])
        try:
            a = cut_patch(img, (r["u"], r["v"]), r["radius"]).gray
            b = cut_patch(ren, (r["u"], r["v"]), r["radius"]).gray if ren is not None else None
        except ValueError:
            a = b = None
        rows.append(
            {
                "title": f"{r['which']}  frame {r['frame_id']}\nSSIM {r['ssim']:.3f}  MSE {r['mse']:.4f}",
                "photo": _crop(img, x, y, s),
                "render": _crop(ren, x, y, s) if ren is not None else None,
                "alpha": a,
                "beta": b,
                "radius": float(r["radius"]),
                "centre": (s, s),
            }
        )
    files = w.figure(figures.seed_patches(rows), "seed_patches", "seed patches")
    sec.body.append(
        f"<p>The score compares small circles around seeds in each photo (α) with the same circles in the reconstruction rendered "
        f"into that camera (β). Shown: the {k} best and {k} worst seeds of panicle <code>{esc(pid)}</code> (variant "
        f"<code>{esc(variant)}</code>, the panicle with the median αβ-SSIM) by patch SSIM; yellow circle = the compared pixels "
        f"(±{CONTEXT_PX} px context).</p>"
    )
    if renders:
        sec.body.append(
            f"<p><small>β re-rendered from the saved <code>cloud.ply</code> with its <code>poses.json</code> "
            f"(renderer <code>{esc(score.get('renderer', 'splat'))}</code>, point size {esc(score.get('point_size', 1))}); "
            "the scores are those of <code>score_seeds.csv</code>.</small></p>"
        )
    else:
        sec.body.append(
            note(
                "Rendered patches not shown"
                + (f" ({esc(why)})" if why else "")
                + "; the scores are those of score_seeds.csv."
            )
        )
    sec.body.append(
        figure_html(
            files, "photo and rendered seed patches", f"Seed patches; rows {_link('seed_patches.csv')}."
        )
    )


def _render_frames(
    run: Run, pid: str, variant: str, frame_ids: Sequence[str], score: dict
) -> dict[str, np.ndarray]:
    from metrics.render import get_renderer

    calib = read_json(run.dataset / pid / "calib.json")
    cloud, poses = _cloud_and_poses(run, pid, variant)
    missing = [fid for fid in frame_ids if fid not in poses]
    if missing:
        raise ValueError(f"no pose for frame {missing[0]}")
    rend = get_renderer(str(score.get("renderer", "splat")), point_size=int(score.get("point_size", 1) or 1))
    prepared = rend.prepare(cloud.points, cloud.colors)
    return {
        fid: rend.render(prepared, None, calib["K_left"], poses[fid], calib["width"], calib["height"]).rgb
        for fid in frame_ids
    }


def _cloud_block(run: Run, w: Writer, cfg: ReportConfig, pid: str, variant: str, sec: Section) -> None:
    from metrics.cloud_io import read_cloud

    f = run.folder(pid, variant)
    cloud, poses = _cloud_and_poses(run, pid, variant)
    pts, cols = cloud.points, cloud.colors
    n_all = len(pts)
    if n_all > cfg.max_cloud_points:
        sel = np.sort(np.random.default_rng(0).choice(n_all, cfg.max_cloud_points, replace=False))
        pts, cols = pts[sel], cols[sel]
    sites = None
    if (f / "seed_sites.ply").is_file():
        sites = read_cloud(f / "seed_sites.ply", require_colors=False, allow_empty=True).points
    centre = np.median(cloud.points, axis=0)
    T = np.stack(list(poses.values())) if poses else None
    if T is not None:
        up = -T[:, :3, 1].mean(axis=0)
        toward = T[0, :3, 3] - centre
    else:  # no poses: the cloud's principal axis is the panicle axis
        _, _, vt = np.linalg.svd(cloud.points - centre, full_matrices=False)
        up, toward = vt[0], vt[2]
    up = up / np.linalg.norm(up)
    toward = toward - up * (toward @ up)
    toward = toward / np.linalg.norm(toward)
    right = np.cross(up, toward)

    def proj(p, d, r):
        q = p - centre
        return np.stack([q @ r, q @ up], axis=1), q @ d

    views = []
    for title, d, r in (
        ("side view (first camera's direction)", toward, right),
        ("side view, 90° around the axis", right, -toward),
    ):
        xy, depth = proj(pts, d, r)
        views.append({"xy": xy, "depth": depth, "colors": cols, "sites": None, "title": title})
    if sites is not None:
        xy, depth = proj(pts, toward, right)
        sxy, _ = proj(sites, toward, right)
        views.append(
            {
                "xy": xy,
                "depth": depth,
                "colors": None,
                "sites": sxy,
                "title": "counted seed sites (first view)",
            }
        )
    files = w.figure(figures.cloud_views(views), "cloud", "fused cloud")
    n_sites = len(sites) if sites is not None else None
    sec.body.append(
        f"<p>The fused cloud of panicle <code>{esc(pid)}</code> (variant <code>{esc(variant)}</code>, {n_all:,} points"
        + (f", {cfg.max_cloud_points:,} drawn" if n_all > cfg.max_cloud_points else "")
        + "), orthographic side views"
        + (
            f", and the {n_sites} seed sites the 3D count found (<code>seed_sites.ply</code>) as red circles."
            if n_sites is not None
            else ". No <code>seed_sites.ply</code>: seed sites not shown."
        )
        + "</p>"
    )
    sec.body.append(
        figure_html(
            files, "fused point cloud with seed sites", f"<code>{esc(pid)}/{esc(variant)}/cloud.ply</code>."
        )
    )


# ---- timing


def section_timing(run: Run, w: Writer) -> Section:
    sec = Section("timing", "Run time per stage")
    rows = []
    for pid, vs in sorted(run.variants.items()):
        for v, f in vs.items():
            t = _opt_json(f / "timing.json") or {}
            rows += [
                {"panicle": pid, "variant": v, "stage": k, "seconds": float(s)}
                for k, s in t.items()
                if _isnum(s)
            ]
    if not rows:
        sec.body.append(note("No <code>timing.json</code> in this run."))
        return sec
    df = pd.DataFrame(rows)
    w.csv(df, "timing.csv", "seconds per stage per panicle x variant (from timing.json)")
    stages = list(dict.fromkeys(df["stage"]))
    order = [v for v in PAPER_VARIANTS if v in set(df["variant"])] + sorted(
        set(df["variant"]) - set(PAPER_VARIANTS)
    )
    wide = (
        df.pivot_table(index="variant", columns="stage", values="seconds", aggfunc="mean")
        .reindex(order)[stages]
        .reset_index()
    )
    sec.body.append(
        f"<p>Mean seconds per panicle ({df['panicle'].nunique()} panicles); per-panicle values in {_link('timing.csv')}.</p>"
    )
    sec.body.append(table_html(wide, {s: ".3g" for s in stages}))
    return sec


# ------------------------------------------------------------------ header


def _flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(d, dict):
        out = {}
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: d}


def header(run: Run, cfg: ReportConfig) -> str:
    metas = {}
    for pid, vs in sorted(run.variants.items()):
        for v, f in vs.items():
            m = _opt_json(f / "run.json")
            if m:
                metas[(pid, v)] = m
    ref = next((m for (p, v), m in metas.items() if v == "ours"), next(iter(metas.values()), None))
    score = None
    for pid, vs in sorted(run.variants.items()):
        for f in vs.values():
            score = score or _opt_json(f / "score.json")
    tier = (run.synth or {}).get("config", {}).get("tier", {}).get("name") if run.synth else None
    items = [
        ("run", f"<code>{esc(run.root.resolve())}</code>"),
        (
            "dataset",
            f"<code>{esc(run.dataset)}</code>" if run.dataset else esc(run.dataset_note or "unknown"),
        ),
        (
            "tier",
            esc(tier) if tier else ("not a synthetic dataset (no synth.json)" if run.dataset else "unknown"),
        ),
        (
            "panicles",
            f"{len(run.panicles)} with result folders"
            + (f"; {len(run.gt)} in panicles.csv" if run.gt is not None else ""),
        ),
        ("variants", esc(", ".join(run.variant_names())) or "none"),
    ]
    if run.synth:
        sc = run.synth.get("config", {})
        items.append(
            (
                "synthesis",
                esc(
                    f"seed {sc.get('seed')}, {sc.get('n_panicles')} panicles, "
                    f"{sc.get('tier', {}).get('n_views')} views of {sc.get('tier', {}).get('width')}×{sc.get('tier', {}).get('height')} px"
                ),
            )
        )
    if ref:
        commits = sorted({m.get("git_commit", "unknown") for m in metas.values()})
        dates = sorted(m["date"] for m in metas.values() if m.get("date"))
        items += [
            ("git commit", esc(", ".join(commits))),
            ("package version", esc(ref.get("version"))),
            (
                "run date",
                esc(dates[0] if len(dates) == 1 or not dates else f"{dates[0]} … {dates[-1]}")
                if dates
                else "not recorded",
            ),
            ("versions", esc(", ".join(f"{k} {v}" for k, v in (ref.get("versions") or {}).items()))),
        ]
    else:
        items.append(("provenance", "no run.json in this run: commit, versions and config unknown"))
    seeds = [
        (f"pipeline seed {ref['seed']}" if ref.get("seed") is not None else "pipeline seed not recorded")
        if ref
        else None
    ]
    if score:
        samp = (score.get("config") or {}).get("sampler") or {}
        seeds.append(
            f"seed sampler seed {score.get('seed', samp.get('seed'))} (K = {samp.get('k', '?')} seeds per image, "
            f"renderer {score.get('renderer')})"
        )
    seeds.append(f"report: {cfg.n_splits} splits seed {cfg.split_seed}, 2D view pick seed {cfg.view_seed}")
    items.append(("seeds", esc("; ".join(s for s in seeds if s))))
    items.append(("report written", esc(_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"))))
    dl = "".join(f"<dt>{k}</dt><dd>{v}</dd>" for k, v in items)
    cfg_html = ""
    if ref and ref.get("config") is not None:
        base = _flatten(ref["config"])
        diffs = []
        for v in run.variant_names():
            m = next((mm for (p, vv), mm in metas.items() if vv == v), None)
            if m is None or m is ref:
                continue
            fl = _flatten(m.get("config"))
            ch = [
                f"{k} = {json.dumps(fl.get(k))}"
                for k in sorted(set(base) | set(fl))
                if fl.get(k) != base.get(k) and k != "variant"
            ]
            diffs.append(f"<li><b>{esc(v)}</b>: {esc('; '.join(ch) or 'same as ours')}</li>")
        cfg_html = (
            f"<details><summary>pipeline configuration of <code>{esc(ref.get('variant'))}</code> (run.json)</summary>"
            f"<pre>{esc(json.dumps(ref['config'], indent=1))}</pre></details>"
            + (
                f"<details><summary>how the other variants differ</summary><ul>{''.join(diffs)}</ul></details>"
                if diffs
                else ""
            )
        )
    return f"<dl class=meta>{dl}</dl>{cfg_html}"


# ------------------------------------------------------------------ page

_CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222;line-height:1.45}
h1{font-size:1.6em;margin-bottom:.2em}h2{font-size:1.25em;border-bottom:1px solid #ddd;padding-bottom:.2em;margin-top:2em}
dl.meta{display:grid;grid-template-columns:max-content 1fr;gap:.15em 1em;font-size:.9em}dl.meta dt{font-weight:600;color:#555}dl.meta dd{margin:0}
table{border-collapse:collapse;font-size:.88em;margin:.6em 0}th,td{border:1px solid #ddd;padding:.25em .55em;vertical-align:top}
th{background:#f5f5f5;text-align:left}td.n{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}
figure{margin:1em 0}figure img{max-width:100%;height:auto;border:1px solid #eee}figcaption{font-size:.85em;color:#555}
.note{background:#fff8e1;border-left:4px solid #f0b400;padding:.4em .8em;font-size:.9em}
pre{font-size:.75em;max-height:24em;overflow:auto;background:#fafafa;padding:.5em}nav ol{columns:2;font-size:.9em}
code{font-size:.92em}small{color:#666}
"""


def build_report(
    run_dir: Path, out_dir: Path, *, dataset: Path | None = None, config: ReportConfig | None = None
) -> Path:
    """Write ``out_dir/index.html`` with its figures (PNG + SVG) and CSV tables; returns the page's path."""
    cfg = config or ReportConfig()
    run = scan_run(Path(run_dir), dataset)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ReportError(f"{out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    w = Writer(out)
    fits: list[dict] = []
    sections = [
        section_ablation(run, w),
        section_noise(run, w),
        section_validation(run, w),
        section_counts(run, w, cfg, fits),
        section_2d3d(run, w, cfg, fits),
        section_qualitative(run, w, cfg),
        section_timing(run, w),
    ]
    if fits:
        w.csv(
            pd.DataFrame(fits),
            "fits.csv",
            "every linear fit on the page: slope, intercept, R², split RMSE (reports.stats)",
        )
    missing = [s.title for s in sections if s.body and all(b.startswith('<p class="note">') for b in s.body)]
    nav = "".join(f'<li><a href="#{s.id}">{esc(s.title)}</a></li>' for s in sections)
    body = "".join(
        f'<section id="{s.id}"><h2>{esc(s.title)}</h2>{"".join(s.body)}</section>' for s in sections
    )
    files = "".join(f"<li>{_link(n)} — {esc(d)}</li>" for n, d in w.files)
    top_notes = note("Not in this run: " + esc("; ".join(missing)) + ". See each section.") if missing else ""
    if run.dataset_note:
        top_notes += note(esc(run.dataset_note))
    page = (
        f"<!DOCTYPE html><html lang=en><head><meta charset=utf-8><title>panicle-bench report: {esc(run.root.name)}</title>"
        f'<meta name=viewport content="width=device-width,initial-scale=1"><style>{_CSS}</style></head><body>'
        f"<h1>panicle-bench report: <code>{esc(run.root.name)}</code></h1>"
        "<p>3D reconstruction, seed counting and ground-truth-free scoring of sorghum panicles. Every number below is "
        "reproducible from the CSV files beside this page (listed at the end).</p>"
        f"{header(run, cfg)}{top_notes}<nav><ol>{nav}</ol></nav>{body}"
        f'<section id="files"><h2>Files</h2><ul>{files}</ul></section></body></html>\n'
    )
    (out / "index.html").write_text(page, encoding="utf-8")
    return out / "index.html"
