"""The qualitative section: what the scores look at (seed patches) and the fused cloud with its seed sites.

The seed-patch figure shows, for the panicle with the median αβ-SSIM, the
best and worst seeds by patch SSIM: the photo patch (α), the same patch of the
saved ``cloud.ply`` re-rendered into that camera (β), and both as the
normalised luma that the score compares (:func:`metrics.patches.cut_patch`).
The re-render is the one place where the report runs part of the pipeline
(reading a result, not making one); where it fails the figure shows the photo
patches only. The cloud figure shows orthographic side views of the fused
cloud and the counted seed sites.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np

from metrics.patches import CONTEXT_PX, centre_pixel, cut_patch, half_size
from metrics.render import crop_image, get_renderer
from reconstruct.check import InputError
from reports import figures
from reports.analysis import (
    median_panicle,
    pick_seed_patches,
    project_side,
    side_view_axes,
    subsample_cloud,
)
from reports.config import ReportConfig
from reports.html import Section, Writer, esc, figure_html, file_link, note
from reports.run import (
    Run,
    optional_json,
    panicle_ssims,
    read_cloud_and_poses,
    read_json,
    read_rgb,
    read_score_seeds,
    read_seed_sites,
)

log = logging.getLogger(__name__)


def section_qualitative(run: Run, w: Writer, cfg: ReportConfig) -> Section:
    """Seed patches of the median panicle and side views of a fused cloud (variant ``ours`` if there).

    Parameters
    ----------
    run : Run, the scanned run folder; a variant's ``score_seeds.csv``, ``score.json``,
        ``cloud.ply``, ``poses.json`` and ``seed_sites.ply``, and the dataset's photos and calibration.
    w : Writer, writes ``seed_patches.csv`` and the ``seed_patches`` and ``cloud`` figures.
    cfg : ReportConfig, how many seeds to show, whether to re-render the cloud, how many points to draw.

    Returns
    -------
    Section, the two figures and their text (notes where the run has no scored seeds, no photos, no
    re-render or no cloud).
    """
    sec = Section("qualitative", "What the scores look at")
    variant = (
        "ours" if any("ours" in vs for vs in run.variants.values()) else (run.variant_names() or [None])[0]
    )
    pid = median_panicle(panicle_ssims(run, variant)) if variant else None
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


# ------------------------------------------------------------------ seed patches


def crop_rgb(img: np.ndarray, x: int, y: int, s: int) -> np.ndarray:
    """(2s+1, 2s+1, 3) uint8 square of an (h, w, 3) image around pixel (x, y), black outside the image.

    The crop that :func:`metrics.render.crop_window` makes of a render's colour and depth
    (:func:`metrics.render.crop_image`), here of a photo or a render's colour alone.
    """
    return crop_image(img, x, y, s)


def _seed_patch_block(run: Run, w: Writer, cfg: ReportConfig, pid: str, variant: str, sec: Section) -> None:
    """Append the seed-patch figure of ``pid`` / ``variant`` and its text to ``sec`` (``seed_patches.*``)."""
    f = run.folder(pid, variant)
    pick, k = pick_seed_patches(read_score_seeds(f), cfg.n_seed_patches)
    pick.insert(0, "panicle", pid)
    pick.insert(1, "variant", variant)
    w.csv(pick, "seed_patches.csv", f"the seeds shown (rows of {pid}/{variant}/score_seeds.csv)")
    left = run.dataset / pid / "left" if run.dataset else None
    if left is None or not left.is_dir():
        sec.body.append(
            note(
                f"Photos not available ({esc(run.dataset_note or 'no left/ folder')}): the seeds' scores are "
                "in "
                f"{file_link('seed_patches.csv')}, without patches."
            )
        )
        return
    score = optional_json(f / "score.json") or {}
    renders, why = _try_render(run, pid, variant, sorted(set(pick["frame_id"])), score, cfg)
    rows = [
        _patch_row(r, read_rgb(left / f"{r['frame_id']}.png"), renders.get(r["frame_id"]))
        for r in pick.to_dict("records")
    ]
    files = w.figure(figures.seed_patches(rows), "seed_patches", "seed patches")
    sec.body += _seed_patch_text(pid, variant, k, score, renders, why)
    sec.body.append(
        figure_html(
            files, "photo and rendered seed patches", f"Seed patches; rows {file_link('seed_patches.csv')}."
        )
    )


def _try_render(
    run: Run, pid: str, variant: str, frame_ids: Sequence[str], score: dict, cfg: ReportConfig
) -> tuple[dict[str, np.ndarray], str | None]:
    """:func:`_render_frames` where ``cfg.render_patches`` asks for it: the renders, or none and why not.

    A failed re-render (no renderer, no pose, a bad cloud) costs the figure its β
    column only, so it is logged and reported on the page rather than raised.
    """
    if not cfg.render_patches:
        return {}, None
    try:
        return _render_frames(run, pid, variant, frame_ids, score), None
    except (ImportError, OSError, RuntimeError, ValueError) as exc:
        why = f"{type(exc).__name__}: {exc}"
        log.warning("rendered patches skipped: %s", why)
        return {}, why


def _render_frames(
    run: Run, pid: str, variant: str, frame_ids: Sequence[str], score: dict
) -> dict[str, np.ndarray]:
    """frame id -> (h, w, 3) uint8 render of the saved cloud in that left camera (score.json's renderer)."""
    calib = read_json(run.dataset / pid / "calib.json")
    cloud, poses = read_cloud_and_poses(run, pid, variant)
    missing = [fid for fid in frame_ids if fid not in poses]
    if missing:
        raise InputError(f"no pose for frame {missing[0]}")
    rend = get_renderer(str(score.get("renderer", "splat")), point_size=int(score.get("point_size", 1) or 1))
    prepared = rend.prepare(cloud.points, cloud.colors)
    return {
        fid: rend.render(prepared, None, calib["K_left"], poses[fid], calib["width"], calib["height"]).rgb
        for fid in frame_ids
    }


def _patch_row(r: dict, img: np.ndarray, ren: np.ndarray | None) -> dict:
    """A row of :func:`reports.figures.seed_patches` for seed ``r`` (of score_seeds.csv) on photo ``img``."""
    x, y = centre_pixel((r["u"], r["v"]))
    s = half_size(r["radius"])
    try:
        a = cut_patch(img, (r["u"], r["v"]), r["radius"]).gray
        b = cut_patch(ren, (r["u"], r["v"]), r["radius"]).gray if ren is not None else None
    except ValueError:  # the square leaves the image: crops only, no normalised patches
        a = b = None
    return {
        "title": f"{r['which']}  frame {r['frame_id']}\nSSIM {r['ssim']:.3f}  MSE {r['mse']:.4f}",
        "photo": crop_rgb(img, x, y, s),
        "render": crop_rgb(ren, x, y, s) if ren is not None else None,
        "alpha": a,
        "beta": b,
        "radius": float(r["radius"]),
        "centre": (s, s),
    }


def _seed_patch_text(
    pid: str, variant: str, k: int, score: dict, renders: dict, why: str | None
) -> list[str]:
    """The paragraphs above the seed-patch figure: what is shown and how β was rendered (or why not)."""
    out = [
        "<p>The score compares small circles around seeds in each photo (α) with the same circles in the "
        "reconstruction rendered "
        f"into that camera (β). Shown: the {k} best and {k} worst seeds of panicle <code>{esc(pid)}</code> "
        "(variant "
        f"<code>{esc(variant)}</code>, the panicle with the median αβ-SSIM) by patch SSIM; yellow circle = "
        "the compared pixels "
        f"(±{CONTEXT_PX} px context).</p>"
    ]
    if renders:
        out.append(
            f"<p><small>β re-rendered from the saved <code>cloud.ply</code> with its <code>poses.json</code> "
            f"(renderer <code>{esc(score.get('renderer', 'splat'))}</code>, point size "
            f"{esc(score.get('point_size', 1))}); "
            "the scores are those of <code>score_seeds.csv</code>.</small></p>"
        )
    else:
        out.append(
            note(
                "Rendered patches not shown"
                + (f" ({esc(why)})" if why else "")
                + "; the scores are those of score_seeds.csv."
            )
        )
    return out


# ------------------------------------------------------------------ the fused cloud


def _cloud_block(run: Run, w: Writer, cfg: ReportConfig, pid: str, variant: str, sec: Section) -> None:
    """Append side views of the fused cloud of ``pid`` / ``variant`` with its seed sites (``cloud.*``)."""
    cloud, poses = read_cloud_and_poses(run, pid, variant)
    pts, cols = subsample_cloud(cloud.points, cloud.colors, cfg.max_cloud_points)
    sites = read_seed_sites(run.folder(pid, variant))
    axes = side_view_axes(cloud.points, poses)
    files = w.figure(figures.cloud_views(_cloud_views(pts, cols, sites, axes)), "cloud", "fused cloud")
    n_all = len(cloud.points)
    n_sites = len(sites) if sites is not None else None
    sec.body.append(
        f"<p>The fused cloud of panicle <code>{esc(pid)}</code> (variant <code>{esc(variant)}</code>, "
        f"{n_all:,} points"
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


def _cloud_views(pts: np.ndarray, cols: np.ndarray, sites: np.ndarray | None, axes) -> list[dict]:
    """The views of :func:`reports.figures.cloud_views`: two side views 90° apart, seed sites on the first."""
    views = []
    for title, d, r in (
        ("side view (first camera's direction)", axes.toward, axes.right),
        ("side view, 90° around the axis", axes.right, -axes.toward),
    ):
        xy, depth = project_side(pts, axes, d, r)
        views.append({"xy": xy, "depth": depth, "colors": cols, "sites": None, "title": title})
    if sites is not None:
        xy, depth = project_side(pts, axes, axes.toward, axes.right)
        sxy, _ = project_side(sites, axes, axes.toward, axes.right)
        views.append(
            {
                "xy": xy,
                "depth": depth,
                "colors": None,
                "sites": sxy,
                "title": "counted seed sites (first view)",
            }
        )
    return views
