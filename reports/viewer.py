"""The interactive 3D viewer of the report: fused clouds packed into the page, drawn by ``viewer.js``.

The viewer works offline and needs nothing beside ``index.html``: its script
(:data:`VIEWER_JS`, shipped with the package) and its data are inlined. Each
variant's cloud is subsampled (seeded), expressed in the panicle's side-view
frame (x right, y up the panicle axis, z toward the first camera, metres from
the cloud's median point) and quantised to 16 bits per coordinate over the
bounding box of everything shown (the step is the box size / 65535: a few
micrometres on a panicle), colours as 8-bit RGB, all base64-encoded
little-endian. The script orbits, zooms, toggles each variant's cloud and the
counted seed sites, and colours by RGB or by variant; it draws with a
software z-buffer on a 2D canvas, so it needs no WebGL.
"""

from __future__ import annotations

import base64
import json
from collections.abc import Mapping, Sequence
from importlib import resources
from typing import NamedTuple

import numpy as np

from reports.analysis import SideViewAxes

VIEWER_JS = resources.files("reports").joinpath("viewer.js").read_text(encoding="utf-8")
"""The viewer's script (``reports/viewer.js``), inlined into the page."""

QUANT = 65535
"""Largest quantised coordinate (16 bits)."""


class ViewerCloud(NamedTuple):
    """One cloud shown in the viewer."""

    name: str
    """Its toggle's label (a variant name)."""
    points: np.ndarray
    """(n, 3) float world points, metres."""
    colors: np.ndarray
    """(n, 3) uint8 RGB."""


def _b64(a: np.ndarray) -> str:
    """Base64 of the array's little-endian bytes."""
    return base64.b64encode(np.ascontiguousarray(a).astype(a.dtype.newbyteorder("<")).tobytes()).decode(
        "ascii"
    )


def to_view_frame(points: np.ndarray, axes: SideViewAxes) -> np.ndarray:
    """(n, 3) world points in the viewer's frame: (right, up, toward) from ``axes.centre``, metres."""
    q = np.asarray(points, dtype=np.float64) - axes.centre
    return np.stack([q @ axes.right, q @ axes.up, q @ axes.toward], axis=1)


def quantise(points: np.ndarray, lo: np.ndarray, step: np.ndarray) -> np.ndarray:
    """(n, 3) uint16 of ``round((points - lo) / step)``, clipped to [0, :data:`QUANT`]."""
    return np.clip(np.rint((points - lo) / step), 0, QUANT).astype(np.uint16)


def viewer_payload(
    clouds: Sequence[ViewerCloud],
    sites: np.ndarray | None,
    axes: SideViewAxes,
    *,
    max_points: int,
    seed: int = 0,
    title: str = "",
) -> dict:
    """The viewer's data: every cloud subsampled to ``max_points`` and quantised, and the seed sites.

    Parameters
    ----------
    clouds : sequence of ViewerCloud, the clouds, the first one shown at the start (all world frame).
    sites : (k, 3) float or None, the counted seed sites (world frame, metres) of the first cloud.
    axes : SideViewAxes, the panicle's frame (:func:`reports.analysis.side_view_axes`).
    max_points : int, points kept per cloud (a seeded random subset above it, in file order).
    seed : int, seed of the subsets (cloud ``k`` draws with ``seed + k``).
    title : str, shown above the canvas.

    Returns
    -------
    dict, JSON-ready: ``lo`` and ``step`` (3 floats each, metres: point = lo + step * q), ``clouds``
    (``name``, ``n``, ``n_all``, ``xyz`` base64 uint16 (n, 3), ``rgb`` base64 uint8 (n, 3)),
    ``sites`` (``n``, ``xyz``) or None, ``title``.
    """
    kept = []
    for k, c in enumerate(clouds):
        n_all = len(c.points)
        sel = (
            np.sort(np.random.default_rng(seed + k).choice(n_all, max_points, replace=False))
            if n_all > max_points
            else np.arange(n_all)
        )
        kept.append((c.name, to_view_frame(c.points[sel], axes), np.asarray(c.colors)[sel], n_all))
    s = to_view_frame(sites, axes) if sites is not None and len(sites) else None
    allp = np.concatenate([p for _, p, _, _ in kept] + ([s] if s is not None else []))
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    step = np.maximum(hi - lo, 1e-9) / QUANT
    return {
        "title": title,
        "lo": lo.tolist(),
        "step": step.tolist(),
        "clouds": [
            {
                "name": name,
                "n": len(p),
                "n_all": int(n_all),
                "xyz": _b64(quantise(p, lo, step)),
                "rgb": _b64(np.asarray(rgb, dtype=np.uint8)),
            }
            for name, p, rgb, n_all in kept
        ],
        "sites": {"n": len(s), "xyz": _b64(quantise(s, lo, step))} if s is not None else None,
    }


def decode_points(payload: Mapping, xyz: str) -> np.ndarray:
    """(n, 3) float64 points (viewer frame, metres) of one base64 ``xyz`` field of a payload."""
    q = np.frombuffer(base64.b64decode(xyz), dtype="<u2").reshape(-1, 3).astype(np.float64)
    return np.asarray(payload["lo"]) + q * np.asarray(payload["step"])


def viewer_html(payload: Mapping, element_id: str = "cloud-viewer") -> str:
    """The viewer's HTML: a container, its data as JSON in a ``<script type="application/json">`` and the
    inlined :data:`VIEWER_JS` that draws it (no request leaves the page)."""
    data = json.dumps(payload, separators=(",", ":")).replace("</", "<\\/")
    return (
        f'<div class="viewer3d" id="{element_id}"></div>'
        f'<script type="application/json" id="{element_id}-data">{data}</script>'
        f"<script>{VIEWER_JS}\npanicleViewer(document.getElementById({json.dumps(element_id)}), "
        f"JSON.parse(document.getElementById({json.dumps(element_id + '-data')}).textContent));</script>"
    )
