"""TODO: module docstring."""

from __future__ import annotations

import datetime as _dt
import json
from typing import Any

import pandas as pd

from reports.config import ReportConfig
from reports.html import Section, Writer, esc, link, note, table_html
from reports.run import PAPER_VARIANTS, Run, is_number, optional_json

# ---- timing


def section_timing(run: Run, w: Writer) -> Section:
    sec = Section("timing", "Run time per stage")
    rows = []
    for pid, vs in sorted(run.variants.items()):
        for v, f in vs.items():
            t = optional_json(f / "timing.json") or {}
            rows += [
                {"panicle": pid, "variant": v, "stage": k, "seconds": float(s)}
                for k, s in t.items()
                if is_number(s)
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
        f"<p>Mean seconds per panicle ({df['panicle'].nunique()} panicles); per-panicle values in {link('timing.csv')}.</p>"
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
            m = optional_json(f / "run.json")
            if m:
                metas[(pid, v)] = m
    ref = next((m for (p, v), m in metas.items() if v == "ours"), next(iter(metas.values()), None))
    score = None
    for pid, vs in sorted(run.variants.items()):
        for f in vs.values():
            score = score or optional_json(f / "score.json")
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
