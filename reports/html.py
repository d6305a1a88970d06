"""HTML of the report: number formatting, tables, figures, sections, and the files beside the page.

Every number on the page is written by :func:`num` or :func:`table_html` with
its exact value (``data-value``) and, where a test or a reader should find it,
a stable key (``data-key``), so that the page can be checked against the CSV
files it links. :class:`Writer` writes those CSV files and the figures into the
output folder and keeps the list shown at the end of the page.
"""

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

PAGE_CSS = (
    "\n"
    'body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;'
    "max-width:1100px;margin:2em auto;padding:0 1em;color:#222;line-height:1.45}\n"
    "h1{font-size:1.6em;margin-bottom:.2em}"
    "h2{font-size:1.25em;border-bottom:1px solid #ddd;padding-bottom:.2em;margin-top:2em}\n"
    "dl.meta{display:grid;grid-template-columns:max-content 1fr;gap:.15em 1em;font-size:.9em}"
    "dl.meta dt{font-weight:600;color:#555}dl.meta dd{margin:0}\n"
    "table{border-collapse:collapse;font-size:.88em;margin:.6em 0}"
    "th,td{border:1px solid #ddd;padding:.25em .55em;vertical-align:top}\n"
    "th{background:#f5f5f5;text-align:left}"
    "td.n{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}\n"
    "figure{margin:1em 0}figure img{max-width:100%;height:auto;border:1px solid #eee}"
    "figcaption{font-size:.85em;color:#555}\n"
    ".note{background:#fff8e1;border-left:4px solid #f0b400;padding:.4em .8em;font-size:.9em}\n"
    "pre{font-size:.75em;max-height:24em;overflow:auto;background:#fafafa;padding:.5em}"
    "nav ol{columns:2;font-size:.9em}\n"
    "code{font-size:.92em}small{color:#666}\n"
    "table.verdict td:last-child{text-align:center}details>summary{cursor:pointer;color:#245}\n"
    ".viewer-controls{font-size:.9em;margin:.3em 0}.viewer-controls label{margin-right:.8em}\n"
)
"""The page's style sheet, inlined in ``<style>`` so that index.html needs no other file to display."""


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
    return (
        f'<span class="num" data-key="{html.escape(key)}" '
        f'data-value="{exact}">{html.escape(fmt(v, spec))}</span>'
    )


def esc(v: Any) -> str:
    """``str(v)`` escaped for HTML text and attribute values."""
    return html.escape(str(v))


def table_html(
    df: pd.DataFrame,
    specs: dict[str, str] | None = None,
    key: Callable[[dict, str], str | None] | None = None,
    labels: dict[str, str] | None = None,
) -> str:
    """An HTML table of ``df``; numeric cells carry ``data-value`` (and ``data-key`` where ``key`` gives one).

    Parameters
    ----------
    df : pandas.DataFrame, the table's rows and columns, in order.
    specs : dict of str to str, or None, the format spec per column (default ``.4g``; one ending in ``d``
        rounds to an integer first).
    key : callable or None, ``key(row, column)`` gives the cell's key (str) or None; ``row`` is a
        dict of the row's values.
    labels : dict of str to str, or None, the header text per column (default the column name).

    Returns
    -------
    str, the ``<table>`` element: a numeric cell shows :func:`fmt`'s text (``n/a`` for NaN), any
    other value its escaped text (empty for None).
    """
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
    """A ``<figure>`` of the PNG with ``alt`` text and a ``caption`` (HTML) ending in a link to the SVG.

    ``files`` are the (png, svg) names that :meth:`Writer.figure` returned.
    """
    png, svg = files
    return (
        f'<figure><img src="{esc(png)}" alt="{esc(alt)}"><figcaption>{caption} '
        f'<a href="{esc(svg)}">SVG</a></figcaption></figure>'
    )


def note(text: str) -> str:
    """A highlighted paragraph of ``text`` (HTML) saying what is missing and how to get it.

    A section whose body is only notes is listed as "Not in this run" at the top of the page.
    """
    return f'<p class="note">{text}</p>'


@dataclass
class Section:
    """One ``<section>`` of the page."""

    id: str
    """The anchor of the section (``#id`` in the contents)."""
    title: str
    """Its heading."""
    body: list[str] = field(default_factory=list)
    """Its HTML fragments, in page order."""


class Writer:
    """Writes CSV tables and figures into the output folder and remembers them for the file list."""

    def __init__(self, out: Path):
        """Write into the existing folder ``out``."""
        self.out = Path(out)
        self.files: list[tuple[str, str]] = []

    def csv(self, df: pd.DataFrame, name: str, what: str) -> str:
        """Write ``df`` as ``name`` (no index, 10 significant digits, LF line ends); returns ``name``.

        ``what`` describes the file in the page's file list.
        """
        df.to_csv(self.out / name, index=False, float_format="%.10g", lineterminator="\n")
        self.files.append((name, what))
        return name

    def copy(self, src: Path, name: str, what: str) -> str:
        """Copy the run's file ``src`` unchanged as ``name``; ``what`` describes it. Returns ``name``."""
        shutil.copyfile(src, self.out / name)
        self.files.append((name, what))
        return name

    def figure(self, fig, stem: str, what: str) -> tuple[str, str]:
        """Save the figure ``fig`` as ``stem.png`` and ``stem.svg`` and close it (:func:`figures.save`).

        Returns the two file names for :func:`figure_html`.
        """
        files = figures.save(fig, self.out, stem)
        self.files.append((files[0], what + " (PNG)"))
        self.files.append((files[1], what + " (SVG)"))
        return files


def file_link(name: str) -> str:
    """A link to the file ``name`` beside the page, its name in code type."""
    return f'<a href="{esc(name)}"><code>{esc(name)}</code></a>'
