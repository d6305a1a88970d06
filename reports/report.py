"""The HTML report of a run folder (``panicle report RUN --out DIR``).

Reads only what the run wrote (docs/design.md, "The run folder"): ``noise.csv``,
``ablation.csv``, ``validation.csv``, ``<panicle>/count2d.json`` and the
``<panicle>/<variant>/`` files, plus the dataset's ``panicles.csv`` (ground
truth count and weight), ``synth.json`` (tier) and, for the qualitative
figure, the photos and calibration. Nothing of the pipeline is recomputed;
the one exception is the optional re-render of a saved ``cloud.ply`` for the
rendered seed patches (reading a result, not making one).

Every number on the page comes from a CSV written beside ``index.html``
(inputs and results side by side). The work is split in three:
:mod:`reports.run` reads the run folder, :mod:`reports.analysis` computes the
confidence intervals, count fits and the 2D view pick (with
:mod:`reports.stats`), and :mod:`reports.sections` turns each result into one
section of HTML (:mod:`reports.html`) with its figures (:mod:`reports.figures`).
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from reports.config import ReportConfig
from reports.html import PAGE_CSS, Section, Writer, esc, file_link, note
from reports.run import ReportError, Run, scan_run
from reports.sections import (
    header,
    section_2d3d,
    section_ablation,
    section_counts,
    section_noise,
    section_pose_ring,
    section_qualitative,
    section_sweep,
    section_timing,
    section_validation,
    section_verdict,
    section_viewer,
)


def build_report(
    run_dir: Path, out_dir: Path, *, dataset: Path | None = None, config: ReportConfig | None = None
) -> Path:
    """Write ``out_dir/index.html`` with its figures (PNG + SVG) and CSV tables; returns the page's path.

    Parameters
    ----------
    run_dir : Path, the run folder (``panicle reconstruct``, ``noise``, ``ablate`` output).
    out_dir : Path, the report folder, created if needed; files of an earlier report are overwritten.
    dataset : Path or None, the dataset folder, where it is not (or no longer) where ``run.json`` says.
    config : ReportConfig or None, the report's own settings (:class:`ReportConfig` defaults).

    Raises :class:`ReportError` when the run folder holds no result or a file cannot be read.
    """
    cfg = config or ReportConfig()
    run = scan_run(Path(run_dir), dataset)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ReportError(f"{out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    w = Writer(out)
    fits: list[dict] = []
    sections = [
        section_verdict(run, w),
        section_ablation(run, w),
        section_pose_ring(run, w),
        section_viewer(run, w, cfg),
        section_noise(run, w),
        section_validation(run, w),
        section_sweep(run, w),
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
    page = _page(run, cfg, sections, w.files)
    (out / "index.html").write_text(page, encoding="utf-8")
    return out / "index.html"


def _page(run: Run, cfg: ReportConfig, sections: list[Section], files: list[tuple[str, str]]) -> str:
    """The whole index.html: the first section (the verdict, on the first screen), the run's header, notes
    on what is missing, contents, the other sections and the file list."""
    missing = [s.title for s in sections if s.body and all(b.startswith('<p class="note">') for b in s.body)]
    nav = "".join(f'<li><a href="#{s.id}">{esc(s.title)}</a></li>' for s in sections)
    first, rest = sections[0], sections[1:]
    verdict = f'<section id="{first.id}"><h2>{esc(first.title)}</h2>{"".join(first.body)}</section>'
    body = "".join(f'<section id="{s.id}"><h2>{esc(s.title)}</h2>{"".join(s.body)}</section>' for s in rest)
    file_list = "".join(f"<li>{file_link(n)} — {esc(d)}</li>" for n, d in files)
    top_notes = note("Not in this run: " + esc("; ".join(missing)) + ". See each section.") if missing else ""
    if run.dataset_note:
        top_notes += note(esc(run.dataset_note))
    return (
        "<!DOCTYPE html><html lang=en><head><meta charset=utf-8><title>panicle-bench report: "
        f"{esc(run.root.name)}</title>"
        "<meta name=viewport "
        f'content="width=device-width,initial-scale=1"><style>{PAGE_CSS}</style></head><body>'
        f"<h1>panicle-bench report: <code>{esc(run.root.name)}</code></h1>"
        "<p>3D reconstruction, seed counting and ground-truth-free scoring of sorghum panicles. Every number "
        "below is "
        "reproducible from the CSV files beside this page (listed at the end).</p>"
        f"{verdict}<h2>This run</h2>{header(run, cfg)}{top_notes}<nav><ol>{nav}</ol></nav>{body}"
        f'<section id="files"><h2>Files</h2><ul>{file_list}</ul></section></body></html>\n'
    )
