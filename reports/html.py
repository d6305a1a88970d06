"""TODO: module docstring."""

from __future__ import annotations

import html
import math
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from reports import figures
from reports.run import is_number


def fmt(v: Any, spec: str = ".4g") -> str:
    """Display text of a value (NaN / None -> "n/a")."""
    if v is None or (is_number(v) and not math.isfinite(float(v))):
        return "n/a"
    if is_number(v):
        if spec.endswith("d"):
            return format(int(round(float(v))), spec)
        return format(float(v), spec) if spec else str(v)
    return str(v)


def num(v: Any, key: str, spec: str = ".4g") -> str:
    """A number on the page, tagged with its key and exact value (``data-key``, ``data-value``)."""
    exact = repr(float(v)) if is_number(v) else ""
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
            if is_number(v):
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


def link(name: str) -> str:
    return f'<a href="{esc(name)}"><code>{esc(name)}</code></a>'


# ------------------------------------------------------------------ page

CSS = """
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
