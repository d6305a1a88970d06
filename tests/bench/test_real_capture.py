"""`bench.perf.real_capture` end to end on a capture exported as a COLMAP model (synthetic, so CI has it).

A synthetic panicle seen from 48 posed views is written as a distorted COLMAP project (images,
a SIMPLE_RADIAL model with pycolmap, points with tracks); the benchmark must import, reconstruct,
score and inject noise into it, and the noise must make the leave-one-view-out scores worse.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pycolmap
import pytest

from bench.perf import real_capture
from reconstruct import camera as cam
from reconstruct.io import load_panicle


def _colmap_project(src, out, k1=-0.02):
    """``out/images`` (the left photos distorted by k1), ``out/sparse/0`` and ``out/masks`` from a panicle."""
    p = load_panicle(src, require_right=False)
    K = p.calib.K_left
    w, h = p.calib.width, p.calib.height
    params = [K[0, 0], K[0, 2] + 0.5, K[1, 2] + 0.5, k1]
    camera = pycolmap.Camera(model="SIMPLE_RADIAL", width=w, height=h, params=params, camera_id=1)
    (out / "images").mkdir(parents=True)
    (out / "masks").mkdir()
    # a distorted photo: for each distorted pixel, the undistorted pixel it shows
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    xy = camera.cam_from_img(np.c_[u.ravel() + 0.5, v.ravel() + 0.5])
    mx = (K[0, 0] * xy[:, 0] + K[0, 2]).reshape(h, w).astype(np.float32)
    my = (K[1, 1] * xy[:, 1] + K[1, 2]).reshape(h, w).astype(np.float32)
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(camera)
    for k, fid in enumerate(p.frame_ids):
        img = cv2.remap(cv2.imread(str(p.left_path(fid))), mx, my, cv2.INTER_LINEAR)
        cv2.imwrite(str(out / "images" / f"{fid}.jpg"), img, [cv2.IMWRITE_JPEG_QUALITY, 95])
        gt = np.load(src / "gt" / "depth" / f"{fid}.npy")
        cv2.imwrite(str(out / "masks" / f"{fid}.png"), cv2.remap((gt > 0).astype(np.uint8) * 255, mx, my, 0))
        T_cw = cam.invert(p.poses[k])
        q = pycolmap.Rotation3d(T_cw[:3, :3])
        image = pycolmap.Image(name=f"{fid}.jpg", camera_id=1, image_id=k + 1)
        image.points2D = pycolmap.Point2DList([pycolmap.Point2D(np.array([1.0, 1.0]))])
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(q, T_cw[:3, 3]))
    track = pycolmap.Track()
    track.add_element(1, 0)
    track.add_element(2, 0)
    rec.add_point3D(cam.optical_axes_point(p.poses), track, np.array([200, 200, 200], np.uint8))
    (out / "sparse" / "0").mkdir(parents=True)
    rec.write_binary(str(out / "sparse" / "0"))
    return out


@pytest.mark.slow
def test_real_capture_benchmark_runs_and_noise_makes_scores_worse(tmp_path, ring_capture):
    proj = _colmap_project(ring_capture / "p000", tmp_path / "capture")
    out = tmp_path / "result.json"
    args = [str(proj), "--work", str(tmp_path / "work"), "--jobs", "1", "--k", "5"]
    args += ["--rot-deg", "0.5,2", "--trans-rel", "0.005,0.02", "--trials", "1", "--out", str(out)]
    assert real_capture.main(args) == 0
    res = json.loads(out.read_text())
    assert res["import"] == {"frames": 48, "camera_model": "SIMPLE_RADIAL", "points": 1}
    assert res["points"]["dense"] > 10000
    assert res["lovo_object_coverage"]["dense"]["median"] > 0.3
    for kind in ("rot", "trans"):
        assert res["spearman"][f"dense/{kind}/lovo_ab_mse"] > 0  # worse with more noise
