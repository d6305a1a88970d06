"""Where the results came from: the page's header (run, dataset, provenance, seeds, config) and timings.

The header lists what the run recorded about itself (``run.json``: git commit,
package and library versions, date, seed and pipeline configuration of each
variant; ``score.json``: the seed sampler) and the report's own seeds, so that
every number on the page can be traced to the code and settings that made it.
"""

from __future__ import annotations

import datetime as _dt
import json
from typing import Any

import pandas as pd

from reports.config import ReportConfig
from reports.html import Section, Writer, esc, file_link, note, table_html
from reports.run import Run, first_score, paper_order, run_metas, stage_seconds

# ------------------------------------------------------------------ timing


def section_timing(run: Run, w: Writer) -> Section:
    """Mean seconds per pipeline stage per variant (``timing.csv``, from the folders' timing.json).

    Parameters
    ----------
    run : Run, the scanned run folder; its variant folders' ``timing.json`` (seconds per stage).
    w : Writer, writes ``timing.csv``.

    Returns
    -------
    Section, the table of mean seconds, variants as rows, stages as columns (a note without timing.json).
    """
    sec = Section("timing", "Run time per stage")
    rows = stage_seconds(run)
    if not rows:
        sec.body.append(note("No <code>timing.json</code> in this run."))
        return sec
    df = pd.DataFrame(rows)
    w.csv(df, "timing.csv", "seconds per stage per panicle x variant (from timing.json)")
    stages = list(dict.fromkeys(df["stage"]))
    wide = (
        df.pivot_table(index="variant", columns="stage", values="seconds", aggfunc="mean")
        .reindex(paper_order(df["variant"]))[stages]
        .reset_index()
    )
    sec.body.append(
        f"<p>Mean seconds per panicle ({df['panicle'].nunique()} panicles); per-panicle values in "
        f"{file_link('timing.csv')}.</p>"
    )
    sec.body.append(table_html(wide, {s: ".3g" for s in stages}))
    return sec


# ------------------------------------------------------------------ header


def header(run: Run, cfg: ReportConfig) -> str:
    """The header of the page: a definition list of the run's facts, then its pipeline configuration.

    Parameters
    ----------
    run : Run, the scanned run folder; its run.json and score.json files, the dataset's synth.json and
        panicles.csv.
    cfg : ReportConfig, the report's own seeds, listed with the run's.

    Returns
    -------
    str, the ``<dl class=meta>`` list and the ``<details>`` of the configuration (HTML).
    """
    metas = run_metas(run)
    ref = next((m for (p, v), m in metas.items() if v == "ours"), next(iter(metas.values()), None))
    items = _run_items(run) + _provenance_items(metas, ref)
    items.append(("seeds", esc(_seeds_text(ref, first_score(run), cfg))))
    items.append(("report written", esc(_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"))))
    dl = "".join(f"<dt>{k}</dt><dd>{v}</dd>" for k, v in items)
    return f"<dl class=meta>{dl}</dl>{_config_html(run, metas, ref)}"


def _run_items(run: Run) -> list[tuple[str, str]]:
    """(term, HTML) pairs of the run folder, its dataset, tier, panicles, variants and synthesis settings."""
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
        tier_cfg = sc.get("tier", {})
        items.append(
            (
                "synthesis",
                esc(
                    f"seed {sc.get('seed')}, {sc.get('n_panicles')} panicles, "
                    f"{tier_cfg.get('n_views')} views of {tier_cfg.get('width')}×{tier_cfg.get('height')} px"
                ),
            )
        )
    return items


def _provenance_items(metas: dict[tuple[str, str], dict], ref: dict | None) -> list[tuple[str, str]]:
    """(term, HTML) pairs of the commits, version, dates and library versions of the run.json files."""
    if not ref:
        return [("provenance", "no run.json in this run: commit, versions and config unknown")]
    commits = sorted({m.get("git_commit", "unknown") for m in metas.values()})
    dates = sorted(m["date"] for m in metas.values() if m.get("date"))
    return [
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


def _seeds_text(ref: dict | None, score: dict | None, cfg: ReportConfig) -> str:
    """The seeds of the pipeline (run.json), the seed sampler (score.json) and the report itself, as text."""
    seeds = [
        (f"pipeline seed {ref['seed']}" if ref.get("seed") is not None else "pipeline seed not recorded")
        if ref
        else None
    ]
    if score:
        samp = (score.get("config") or {}).get("sampler") or {}
        features = score.get("sampler") == "features"  # score.json before the key: the seed sampler
        seeds.append(
            f"{'feature' if features else 'seed'} sampler seed {score.get('seed', samp.get('seed'))} "
            f"(K = {samp.get('k', '?')} {'texture features' if features else 'seeds'} per image, "
            f"renderer {score.get('renderer')})"
        )
    seeds.append(f"report: {cfg.n_splits} splits seed {cfg.split_seed}, 2D view pick seed {cfg.view_seed}")
    return "; ".join(s for s in seeds if s)


def _flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    """A nested dict as one level of dotted keys (``{"a": {"b": 1}}`` -> ``{"a.b": 1}``)."""
    if isinstance(d, dict):
        out = {}
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: d}


def _config_changes(base: dict[str, Any], config: Any) -> list[str]:
    """``key = value`` (JSON) of each flat setting of ``config`` that differs from ``base`` (bar variant)."""
    fl = _flatten(config)
    return [
        f"{k} = {json.dumps(fl.get(k))}"
        for k in sorted(set(base) | set(fl))
        if fl.get(k) != base.get(k) and k != "variant"
    ]


def _config_html(run: Run, metas: dict[tuple[str, str], dict], ref: dict | None) -> str:
    """The reference variant's configuration and how each other variant's differs ('' without one)."""
    if not (ref and ref.get("config") is not None):
        return ""
    base = _flatten(ref["config"])
    diffs = []
    for v in run.variant_names():
        m = next((mm for (p, vv), mm in metas.items() if vv == v), None)
        if m is None or m is ref:
            continue
        ch = _config_changes(base, m.get("config"))
        diffs.append(f"<li><b>{esc(v)}</b>: {esc('; '.join(ch) or 'same as ours')}</li>")
    return (
        f"<details><summary>pipeline configuration of <code>{esc(ref.get('variant'))}</code> "
        "(run.json)</summary>"
        f"<pre>{esc(json.dumps(ref['config'], indent=1))}</pre></details>"
        + (
            f"<details><summary>how the other variants differ</summary><ul>{''.join(diffs)}</ul></details>"
            if diffs
            else ""
        )
    )
