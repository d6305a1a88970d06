"""TODO: module docstring."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from reports.config import ReportConfig
from reports.html import CSS, Writer, esc, link, note
from reports.run import ReportError, scan_run
from reports.sections.counts import section_2d3d, section_counts
from reports.sections.run_info import header, section_timing
from reports.sections.scores import section_ablation, section_noise, section_validation
from reports.sections.views import section_qualitative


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
    files = "".join(f"<li>{link(n)} — {esc(d)}</li>" for n, d in w.files)
    top_notes = note("Not in this run: " + esc("; ".join(missing)) + ". See each section.") if missing else ""
    if run.dataset_note:
        top_notes += note(esc(run.dataset_note))
    page = (
        f"<!DOCTYPE html><html lang=en><head><meta charset=utf-8><title>panicle-bench report: {esc(run.root.name)}</title>"
        f'<meta name=viewport content="width=device-width,initial-scale=1"><style>{CSS}</style></head><body>'
        f"<h1>panicle-bench report: <code>{esc(run.root.name)}</code></h1>"
        "<p>3D reconstruction, seed counting and ground-truth-free scoring of sorghum panicles. Every number below is "
        "reproducible from the CSV files beside this page (listed at the end).</p>"
        f"{header(run, cfg)}{top_notes}<nav><ol>{nav}</ol></nav>{body}"
        f'<section id="files"><h2>Files</h2><ul>{files}</ul></section></body></html>\n'
    )
    (out / "index.html").write_text(page, encoding="utf-8")
    return out / "index.html"
