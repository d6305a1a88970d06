"""The 3D viewer's data and the per-camera pose errors, against the run's files and closed-form geometry."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from scipy.spatial.distance import pdist
from scipy.spatial.transform import Rotation

from reconstruct.evaluate import pose_errors
from reconstruct.io import read_cloud, read_poses
from reports.analysis import side_view_axes
from reports.run import scan_run
from reports.sections.cloud3d import _azimuths, aligned_to, camera_error_rows
from reports.viewer import ViewerCloud, decode_points, viewer_payload
from tests.reports.conftest import VARIANTS, _ring_poses


def _payload(out) -> dict:
    text = (out / "index.html").read_text()
    m = re.search(r'<script type="application/json" id="cloud-viewer-data">(.*?)</script>', text, re.S)
    assert m, "no viewer data on the page"
    return json.loads(m.group(1))


def test_the_viewer_holds_every_variant_cloud_rigidly_and_its_colours(full_report):
    tmp, _, _, out = full_report
    data = _payload(out)
    assert [c["name"] for c in data["clouds"]] == list(VARIANTS)
    pid = re.search(r"Panicle <code>(\w+)</code> \(the median", (out / "index.html").read_text()).group(1)
    step = np.linalg.norm(data["step"])
    for c in data["clouds"]:
        src = read_cloud(tmp / "run" / pid / c["name"] / "cloud.ply")
        assert c["n"] == c["n_all"] == len(src.points)  # 400 points: all kept, in file order
        got = decode_points(data, c["xyz"])
        # a rigid map of the file's points: every distance kept, to the quantisation step
        assert np.abs(pdist(got) - pdist(src.points)).max() < 2 * step
        rgb = np.frombuffer(__import__("base64").b64decode(c["rgb"]), np.uint8).reshape(-1, 3)
        assert np.array_equal(rgb, src.colors)
    sites = decode_points(data, data["sites"]["xyz"])  # the fixture's sites are the cloud's first 25 points
    ours = decode_points(data, data["clouds"][0]["xyz"])
    assert np.abs(sites - ours[:25]).max() < 2 * step
    assert len((out / "index.html").read_bytes()) < 20e6


def test_the_payload_subsamples_with_its_seed_and_stays_small():
    rng = np.random.default_rng(0)
    pts = rng.normal(0, 0.02, (200_000, 3))
    cols = rng.integers(0, 255, (200_000, 3), dtype=np.uint8)
    axes = side_view_axes(pts, {})
    clouds = [ViewerCloud(f"v{k}", pts + 0.001 * k, cols) for k in range(5)]
    a = viewer_payload(clouds, pts[:300], axes, max_points=40_000, seed=0)
    b = viewer_payload(clouds, pts[:300], axes, max_points=40_000, seed=0)
    assert json.dumps(a) == json.dumps(b)  # same seed, same bytes
    assert all(c["n"] == 40_000 and c["n_all"] == 200_000 for c in a["clouds"])
    assert len(json.dumps(a)) < 5e6  # five variants at the default: a few MB of the 20 MB budget
    got = decode_points(a, a["clouds"][0]["xyz"])
    assert got.shape == (40_000, 3)
    # the kept points are points of the cloud (in the viewer's frame: same norm about the centre)
    r_src = np.sort(np.linalg.norm(pts - axes.centre, axis=1))
    r_got = np.linalg.norm(got, axis=1)
    idx = np.clip(np.searchsorted(r_src, r_got), 1, len(r_src) - 1)
    near = np.minimum(np.abs(r_src[idx] - r_got), np.abs(r_src[idx - 1] - r_got))
    assert near.max() < 2 * np.linalg.norm(a["step"])


def test_alignment_undoes_a_rigid_motion_of_cameras_and_cloud():
    poses = {f"{k:03d}": T for k, T in enumerate(_ring_poses(6))}
    M = np.eye(4)
    M[:3, :3] = Rotation.from_rotvec([0.2, -0.4, 0.9]).as_matrix()
    M[:3, 3] = [0.05, -0.02, 0.3]
    pts = np.random.default_rng(1).normal(0, 0.01, (50, 3))
    moved = {k: M @ T for k, T in poses.items()}
    moved_pts = pts @ M[:3, :3].T + M[:3, 3]
    assert np.allclose(aligned_to(moved_pts, moved, poses), pts, atol=1e-9)
    assert np.array_equal(aligned_to(moved_pts, dict(list(moved.items())[:2]), poses), moved_pts)


def test_ring_azimuths_are_the_cameras_angles():
    T = np.stack(_ring_poses(8))
    assert np.allclose(_azimuths(T), np.arange(8) * 45.0)


def test_camera_errors_are_the_ones_behind_pose_error_json(full_report):
    tmp, _, _, out = full_report
    df = camera_error_rows(scan_run(tmp / "run"))
    n_pan = df["panicle"].nunique()
    assert len(df) == n_pan * len(VARIANTS) * 4
    for (pid, v), g in df.groupby(["panicle", "variant"]):
        est = np.stack([f.T_world_cam for f in read_poses(tmp / "run" / pid / v / "poses.json")])
        true = np.stack([f.T_world_cam for f in read_poses(tmp / "ds" / pid / "gt" / "poses_true.json")])
        e = pose_errors(est, true)
        assert np.median(g["trans_mm"]) == pytest.approx(e["trans_mm_median"])
        assert np.median(g["rot_deg"]) == pytest.approx(e["rot_deg_median"], abs=1e-9)
    ours = df[df.variant == "ours"]  # variant 0 of the fixture has the true poses: no error
    assert ours["trans_mm"].max() < 1e-9
    worst = df.groupby("variant")["trans_mm"].mean()
    assert worst.idxmax() == VARIANTS[-1]  # the fixture moves variant j's cameras by j mm
    assert (out / "pose_error_per_camera.csv").is_file() and (out / "pose_error_ring.png").is_file()
