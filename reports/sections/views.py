"""TODO: module docstring."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from reconstruct.check import InputError
from reports import figures
from reports.analysis import pick_panicle
from reports.config import ReportConfig
from reports.html import Section, Writer, esc, figure_html, link, note
from reports.run import ReportError, Run, optional_json, read_json, read_table

log = logging.getLogger(__name__)


def _read_image(path: Path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


def _crop(img: np.ndarray, x: int, y: int, s: int) -> np.ndarray:
    """(2s+1)-square around pixel (x, y), zero-padded where it leaves the image."""
    pad = np.pad(img, ((s, s), (s, s)) + ((0, 0),) * (img.ndim - 2))
    return pad[y : y + 2 * s + 1, x : x + 2 * s + 1]


def _cloud_and_poses(run: Run, pid: str, variant: str):
    from reconstruct.io import read_cloud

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
    pid = pick_panicle(run, variant) if variant else None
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
                f"{link('seed_patches.csv')}, without patches."
            )
        )
        return
    renders, why = {}, None
    score = optional_json(f / "score.json") or {}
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
            files, "photo and rendered seed patches", f"Seed patches; rows {link('seed_patches.csv')}."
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
        raise InputError(f"no pose for frame {missing[0]}")
    rend = get_renderer(str(score.get("renderer", "splat")), point_size=int(score.get("point_size", 1) or 1))
    prepared = rend.prepare(cloud.points, cloud.colors)
    return {
        fid: rend.render(prepared, None, calib["K_left"], poses[fid], calib["width"], calib["height"]).rgb
        for fid in frame_ids
    }


def _cloud_block(run: Run, w: Writer, cfg: ReportConfig, pid: str, variant: str, sec: Section) -> None:
    from reconstruct.io import read_cloud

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
