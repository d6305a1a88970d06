"""The fused cloud in an interactive 3D viewer, and each camera's true pose error around the ring.

The viewer (:mod:`reports.viewer`) shows the panicle the qualitative section
shows (median αβ-SSIM of ``ours``): every variant's ``cloud.ply``, each mapped
onto the reference variant's frame by the rigid Umeyama alignment of its camera
centres onto the reference's (so that a variant's cloud differs only by how it
was registered, not by where its world frame happens to sit), and the counted
seed sites of the reference. The pose-error panel compares each variant's
``poses.json`` with the dataset's ``gt/poses_true.json`` per camera
(:func:`reconstruct.evaluate.camera_errors`, the errors behind
``pose_error.json``) and plots them by the camera's azimuth around the panicle.
"""

from __future__ import annotations

import logging

import numpy as np
import pandas as pd

from reconstruct import camera as cam
from reconstruct.check import InputError
from reconstruct.evaluate import camera_errors
from reconstruct.io import read_poses
from reports import figures
from reports.analysis import median_panicle, side_view_axes
from reports.config import ReportConfig
from reports.html import Section, Writer, esc, figure_html, file_link, note
from reports.run import Run, panicle_ssims, read_cloud_and_poses, read_seed_sites
from reports.viewer import ViewerCloud, viewer_html, viewer_payload

log = logging.getLogger(__name__)


def _reference_variant(run: Run) -> str | None:
    """``ours`` where the run has it, else its first variant (None without any)."""
    names = run.variant_names()
    return "ours" if "ours" in names else (names[0] if names else None)


def aligned_to(points: np.ndarray, poses: dict[str, np.ndarray], ref: dict[str, np.ndarray]) -> np.ndarray:
    """``points`` mapped by the rigid alignment of the cameras ``poses`` onto ``ref`` (Umeyama on the
    centres of the frames both have); unchanged with fewer than three common frames."""
    common = [f for f in ref if f in poses]
    if len(common) < 3:
        return points
    A = cam.umeyama(np.stack([poses[f][:3, 3] for f in common]), np.stack([ref[f][:3, 3] for f in common]))
    return cam.transform(A, np.asarray(points, dtype=np.float64))


def section_viewer(run: Run, w: Writer, cfg: ReportConfig) -> Section:
    """The interactive viewer of one panicle's fused clouds (every variant) and its counted seed sites.

    Parameters
    ----------
    run : Run, the scanned run folder; the variants' ``cloud.ply``, ``poses.json`` and the reference
        variant's ``seed_sites.ply``.
    w : Writer, unused (the viewer's data is inlined in the page).
    cfg : ReportConfig, ``viewer_points`` (points kept per cloud).

    Returns
    -------
    Section, the viewer and what it shows (a note where the run has no cloud).
    """
    sec = Section("viewer", "The fused cloud in 3D")
    ref = _reference_variant(run)
    pids = [
        p for p in run.panicles if ref and run.folder(p, ref) and (run.folder(p, ref) / "cloud.ply").is_file()
    ]
    if not pids:
        sec.body.append(note("No <code>cloud.ply</code> in this run: no 3D view."))
        return sec
    pid = median_panicle([c for c in panicle_ssims(run, ref) if c[0] in pids]) or pids[0]
    cloud, ref_poses = read_cloud_and_poses(run, pid, ref)
    axes = side_view_axes(cloud.points, ref_poses)
    clouds = [ViewerCloud(ref, cloud.points, cloud.colors)]
    for v in run.variant_names():
        f = run.folder(pid, v)
        if v == ref or f is None or not (f / "cloud.ply").is_file():
            continue
        try:
            c, poses = read_cloud_and_poses(run, pid, v)
        except InputError as exc:
            log.warning("viewer: %s/%s left out (%s)", pid, v, exc)
            continue
        clouds.append(ViewerCloud(v, aligned_to(c.points, poses, ref_poses), c.colors))
    sites = read_seed_sites(run.folder(pid, ref))
    payload = viewer_payload(clouds, sites, axes, max_points=cfg.viewer_points, seed=cfg.view_seed, title="")
    sec.body.append(
        f"<p>Panicle <code>{esc(pid)}</code> (the median αβ-SSIM of <code>{esc(ref)}</code>): drag to "
        "turn, wheel to zoom, shift-drag to move; the boxes switch each variant's cloud "
        f"(up to {cfg.viewer_points:,} points each, a seeded subset) and the counted seed sites "
        "(<code>seed_sites.ply</code>) on and off. Every variant's cloud is placed by the rigid alignment of "
        f"its cameras onto <code>{esc(ref)}</code>'s, so that where two clouds differ, registration differs. "
        "Drawn in the page (no WebGL, no network).</p>"
    )
    sec.body.append(viewer_html(payload))
    return sec


def _azimuths(true: np.ndarray) -> np.ndarray:
    """(n,) degrees in [0, 360) of each camera centre around the panicle axis, from the first camera.

    The axis is the cameras' mean up direction (minus their y axis, OpenCV) through the mean centre,
    counted right-handed about it.
    """
    c = true[:, :3, 3]
    up = -true[:, :3, 1].mean(axis=0)
    up /= np.linalg.norm(up)
    q = c - c.mean(axis=0)
    q -= np.outer(q @ up, up)
    e1 = q[0] / np.linalg.norm(q[0])
    e2 = np.cross(up, e1)
    return np.degrees(np.arctan2(q @ e2, q @ e1)) % 360.0


def camera_error_rows(run: Run) -> pd.DataFrame:
    """One row per panicle x variant x camera: ``panicle, variant, frame_id, azimuth_deg, trans_mm,
    rot_deg`` for every variant folder with ``poses.json`` of a panicle with ``gt/poses_true.json``."""
    rows = []
    if run.dataset is None:
        return pd.DataFrame(rows)
    for pid in run.panicles:
        gt_file = run.dataset / pid / "gt" / "poses_true.json"
        if not gt_file.is_file():
            continue
        truth = {f.id: f.T_world_cam for f in read_poses(gt_file)}
        for v in run.variant_names():
            f = run.folder(pid, v)
            if f is None or not (f / "poses.json").is_file():
                continue
            est = {fr.id: fr.T_world_cam for fr in read_poses(f / "poses.json")}
            ids = [i for i in truth if i in est]
            if len(ids) < 3:
                continue
            true = np.stack([truth[i] for i in ids])
            t_mm, r_deg = camera_errors(np.stack([est[i] for i in ids]), true)
            az = _azimuths(true)
            rows += [
                {"panicle": pid, "variant": v, "frame_id": i, "azimuth_deg": a, "trans_mm": t, "rot_deg": r}
                for i, a, t, r in zip(ids, az, t_mm, r_deg)
            ]
    return pd.DataFrame(rows)


def _ring_lines(df: pd.DataFrame, variants: list[str]) -> list[dict]:
    """Per variant: the mean over panicles of each frame's errors, by its (circular) mean azimuth."""
    lines = []
    for v in variants:
        sel = df[df["variant"] == v]
        if sel.empty:
            continue
        rad = np.radians(sel["azimuth_deg"].to_numpy(float))
        sel = sel.assign(_c=np.cos(rad), _s=np.sin(rad))
        m = sel.groupby("frame_id", sort=False)[["_c", "_s", "trans_mm", "rot_deg"]].mean()
        az = np.degrees(np.arctan2(m["_s"], m["_c"])) % 360.0
        order = np.argsort(az.to_numpy(), kind="stable")
        lines.append(
            {
                "variant": v,
                "azimuth": az.to_numpy()[order],
                "trans_mm": m["trans_mm"].to_numpy()[order],
                "rot_deg": m["rot_deg"].to_numpy()[order],
            }
        )
    return lines


def section_pose_ring(run: Run, w: Writer) -> Section:
    """Each variant's true pose error per camera around the ring (synthetic data with ``gt/``).

    Parameters
    ----------
    run : Run, the scanned run folder; the variants' ``poses.json`` and the dataset's
        ``gt/poses_true.json``.
    w : Writer, writes ``pose_error_per_camera.csv`` and the ``pose_error_ring`` figure.

    Returns
    -------
    Section, the figure and a sentence on where each variant errs most (a note without ground truth).
    """
    sec = Section("pose-ring", "Where registration fails: true pose error per camera")
    df = camera_error_rows(run)
    if df.empty:
        sec.body.append(
            note(
                "No per-camera pose error: it needs the variants' <code>poses.json</code> and the dataset's "
                "<code>gt/poses_true.json</code> (synthetic data)."
            )
        )
        return sec
    w.csv(df, "pose_error_per_camera.csv", "true pose error of every camera of every panicle and variant")
    variants = [v for v in run.variant_names() if v in set(df["variant"])]
    lines = _ring_lines(df, variants)
    n = df["panicle"].nunique()
    files = w.figure(figures.pose_error_ring(lines, n), "pose_error_ring", "pose error per camera")
    worst = []
    for line in lines:
        k = int(np.argmax(line["trans_mm"]))
        worst.append(
            f"<code>{esc(line['variant'])}</code> {line['trans_mm'][k]:.3g} mm at {line['azimuth'][k]:.0f}°"
            f" (median {float(np.median(line['trans_mm'])):.3g} mm)"
        )
    sec.body.append(
        "<p>Each camera's true error after the best rigid alignment of the variant's poses onto the true "
        f"ones (the errors whose median is in <code>pose_error.json</code>), mean over {n} panicle"
        f"{'s' if n != 1 else ''}, by the camera's azimuth around the panicle. Largest per variant: "
        + "; ".join(worst)
        + ".</p>"
    )
    sec.body.append(
        figure_html(
            files,
            "true pose error per camera around the ring, one line per variant",
            f"Pose error per camera; values {file_link('pose_error_per_camera.csv')}.",
        )
    )
    return sec
