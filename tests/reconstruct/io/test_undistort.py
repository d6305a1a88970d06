"""Undistortion of COLMAP cameras (`reconstruct.io.undistort`) and distorted / pycolmap-written imports.

The reference is pycolmap's own camera model (``Camera.img_from_cam``): every undistorted
pixel must sample the photo where COLMAP projects that pixel's ray.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pycolmap
import pytest

from reconstruct import camera as cam
from reconstruct.io import load_panicle
from reconstruct.io.cloud import read_cloud
from reconstruct.io.colmap_model import ColmapCamera
from reconstruct.io.undistort import undistortion

REALDATA = Path(__file__).resolve().parents[3] / ".." / "shared" / "realdata" / "alexander"

W, H = 320, 240
CAMERAS = {
    "SIMPLE_RADIAL": [300.0, 161.0, 119.5, -0.08],
    "RADIAL": [300.0, 161.0, 119.5, -0.08, 0.02],
    "OPENCV": [300.0, 305.0, 158.5, 121.0, -0.1, 0.03, 0.002, -0.001],
    "FULL_OPENCV": [300.0, 305.0, 158.5, 121.0, -0.1, 0.03, 0.002, -0.001, 0.005, 0.01, 0.0, 0.002],
}


def _colmap_projection(model: str, params, K_new: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(m, 2) photo pixels (dataset convention) where pycolmap projects the rays of pixels (u, v) of K_new."""
    c = pycolmap.Camera(model=model, width=W, height=H, params=list(params), camera_id=1)
    rays = np.linalg.solve(K_new, np.stack([u, v, np.ones_like(u)]).reshape(3, -1)).T
    return c.img_from_cam(np.ascontiguousarray(rays)) - 0.5


@pytest.mark.parametrize("fov", ["full", "crop"])
@pytest.mark.parametrize("model", sorted(CAMERAS))
def test_maps_follow_pycolmap_projection(model, fov):
    und = undistortion(ColmapCamera(1, model, W, H, tuple(CAMERAS[model])), "cams", field_of_view=fov)
    assert und.resamples and und.size == (H, W)
    v, u = np.mgrid[0:H:7, 0:W:9].astype(np.float64)
    want = _colmap_projection(model, CAMERAS[model], und.K, u.ravel(), v.ravel())
    mx, my = und.maps
    got = np.stack([mx[v.astype(int), u.astype(int)].ravel(), my[v.astype(int), u.astype(int)].ravel()], 1)
    np.testing.assert_allclose(got, want, atol=0.02)


@pytest.mark.parametrize("model", sorted(CAMERAS))
def test_crop_samples_only_photo_pixels_and_full_keeps_every_photo_pixel(model):
    cam_ = ColmapCamera(1, model, W, H, tuple(CAMERAS[model]))
    crop = undistortion(cam_, "cams", field_of_view="crop")
    mx, my = crop.maps
    assert mx.min() >= -1.0 and mx.max() <= W and my.min() >= -1.0 and my.max() <= H
    full = undistortion(cam_, "cams", field_of_view="full")
    # the photo's border, undistorted by pycolmap, lands inside the full-field image
    c = pycolmap.Camera(model=model, width=W, height=H, params=CAMERAS[model], camera_id=1)
    t = np.linspace(0, 1, 50)
    border = np.concatenate(
        [
            np.stack([t * W, np.zeros_like(t)], 1),
            np.stack([t * W, np.full_like(t, H)], 1),
            np.stack([np.zeros_like(t), t * H], 1),
            np.stack([np.full_like(t, W), t * H], 1),
        ]
    )
    xy = c.cam_from_img(border)
    pix = (full.K @ np.c_[xy, np.ones(len(xy))].T).T
    assert (
        pix[:, 0].min() >= -1.0 and pix[:, 0].max() <= W and pix[:, 1].min() >= -1.0 and pix[:, 1].max() <= H
    )
    assert full.K[0, 0] < crop.K[0, 0]  # the full field needs a shorter focal length


def test_pinhole_is_not_resampled():
    und = undistortion(ColmapCamera(1, "PINHOLE", W, H, (300.0, 310.0, 160.5, 120.5)), "cams")
    assert not und.resamples
    np.testing.assert_array_equal(und.K, [[300, 0, 160], [0, 310, 120], [0, 0, 1]])
    img = np.arange(H * W, dtype=np.uint8).reshape(H, W)
    assert und.image(img) is img and und.mask(img) is img


# ------------------------------------------------------------------ distorted imports end to end


def _dot_capture(tmp_path: Path, write_colmap_pycolmap, model="SIMPLE_RADIAL", fmt="bin"):
    """Two photos of dots at pycolmap's distorted projections of known 3D points, their masks, the model."""
    params = CAMERAS[model]
    c = pycolmap.Camera(model=model, width=W, height=H, params=params, camera_id=1)
    rng = np.random.default_rng(4)
    X = np.c_[rng.uniform(-0.6, 0.6, 12), rng.uniform(-0.45, 0.45, 12), rng.uniform(1.8, 2.2, 12)]
    poses = [np.eye(4), cam.invert(np.array([[1, 0, 0, 0.05], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]]))]
    images, masks = tmp_path / "img", tmp_path / "masks"
    images.mkdir()
    masks.mkdir()
    entries = []
    for k, T_cw in enumerate(poses):
        Xc = (T_cw[:3, :3] @ X.T).T + T_cw[:3, 3]
        uv = c.img_from_cam(Xc) - 0.5
        photo = np.zeros((H, W, 3), np.float32)
        yy, xx = np.mgrid[0:H, 0:W]
        for x, y in uv:
            photo += 255.0 * np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * 1.2**2))[..., None]
        cv2.imwrite(str(images / f"f{k}.png"), np.clip(photo, 0, 255).astype(np.uint8))
        mask = np.zeros((H, W), np.uint8)
        for x, y in uv:
            cv2.circle(mask, (int(round(x)), int(round(y))), 5, 255, -1)
        cv2.imwrite(str(masks / f"f{k}.png"), mask)
        entries.append((k + 1, (1.0, 0.0, 0.0, 0.0), T_cw[:3, 3], f"f{k}.png"))
    model_dir = write_colmap_pycolmap(tmp_path / "model", W, H, model, params, entries, fmt=fmt)
    return model_dir, images, masks, X, poses


@pytest.mark.parametrize("fmt", ["bin", "txt"])
def test_distorted_import_puts_points_at_pinhole_projections(tmp_path, write_colmap_pycolmap, fmt):
    from bench.cli import main

    model_dir, images, masks, X, poses = _dot_capture(tmp_path, write_colmap_pycolmap, fmt=fmt)
    out = tmp_path / "ds" / "p"
    args = ["import", "colmap", str(model_dir), str(images), "--out", str(out), "--masks", str(masks)]
    assert main(args) == 0
    p = load_panicle(out, require_right=False)
    K = p.calib.K_left
    for k, fid in enumerate(p.frame_ids):
        np.testing.assert_allclose(p.poses[k], cam.invert(poses[k]), atol=1e-12)
        img = p.load_left(fid)[..., 0].astype(np.float64)
        obj = cv2.imread(str(out / "object" / f"{fid}.png"), cv2.IMREAD_UNCHANGED)
        assert obj.dtype == np.uint8 and set(np.unique(obj)) <= {0, 255}
        Xc = (poses[k][:3, :3] @ X.T).T + poses[k][:3, 3]
        uv = (K @ Xc.T).T
        uv = uv[:, :2] / uv[:, 2:]
        for x, y in uv:  # the dot's intensity centroid within 3 px of the pinhole projection
            xi, yi = int(round(x)), int(round(y))
            win = img[yi - 3 : yi + 4, xi - 3 : xi + 4]
            yy, xx = np.mgrid[yi - 3 : yi + 4, xi - 3 : xi + 4]
            cx, cy = (win * xx).sum() / win.sum(), (win * yy).sum() / win.sum()
            assert abs(cx - x) < 0.15 and abs(cy - y) < 0.15
            assert obj[yi, xi] == 255


def test_crop_field_of_view_option(tmp_path, write_colmap_pycolmap):
    from bench.cli import main

    model_dir, images, _, _, _ = _dot_capture(tmp_path, write_colmap_pycolmap)
    full, crop = tmp_path / "ds" / "full", tmp_path / "ds" / "crop"
    assert main(["import", "colmap", str(model_dir), str(images), "--out", str(full)]) == 0
    assert (
        main(["import", "colmap", str(model_dir), str(images), "--out", str(crop), "--field-of-view", "crop"])
        == 0
    )
    kf = load_panicle(full, require_right=False).calib.K_left
    kc = load_panicle(crop, require_right=False).calib.K_left
    assert kf[0, 0] < kc[0, 0]  # keeping every photo pixel needs a shorter focal length than cropping


@pytest.mark.parametrize(
    "break_it, expected",
    [
        ("missing_mask", "no object mask for image f1.png"),
        ("small_mask", "mask is 10x10"),
        ("corrupt_mask", "cannot decode the mask"),
        ("no_mask_dir", "masks folder not found"),
        ("missing_image", "f1.png of"),
    ],
)
def test_bad_masks_and_images_refused(tmp_path, write_colmap_pycolmap, refused, break_it, expected):
    model_dir, images, masks, _, _ = _dot_capture(tmp_path, write_colmap_pycolmap)
    if break_it == "missing_mask":
        (masks / "f1.png").unlink()
    elif break_it == "small_mask":
        cv2.imwrite(str(masks / "f1.png"), np.zeros((10, 10), np.uint8))
    elif break_it == "corrupt_mask":
        (masks / "f1.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    elif break_it == "no_mask_dir":
        masks = tmp_path / "nowhere"
    else:
        (images / "f1.png").unlink()
    out = tmp_path / "ds" / "p"
    refused(
        ["import", "colmap", str(model_dir), str(images), "--out", str(out), "--masks", str(masks)],
        expected,
        tmp_path / "ds",
    )


def test_distorted_model_with_rig_refused(tmp_path, write_colmap_pycolmap, refused, source):
    model_dir, images, _, _, _ = _dot_capture(tmp_path, write_colmap_pycolmap)
    args = ["import", "colmap", str(model_dir), str(images), "--out", str(tmp_path / "ds" / "p")]
    refused(
        [*args, "--rig", str(source / "calib.json"), "--right-images", str(images)],
        "needs an undistorted model",
        tmp_path / "ds",
    )


def test_cameras_of_different_sizes_refused(tmp_path, refused):
    rec = pycolmap.Reconstruction()
    for cid, (w, h) in enumerate([(W, H), (W // 2, H // 2)], start=1):
        rec.add_camera_with_trivial_rig(
            pycolmap.Camera(
                model="PINHOLE", width=w, height=h, params=[300, 300, w / 2, h / 2], camera_id=cid
            )
        )
        im = pycolmap.Image(name=f"f{cid}.png", camera_id=cid, image_id=cid)
        rec.add_image_with_trivial_frame(im, pycolmap.Rigid3d())
    (tmp_path / "m").mkdir()
    rec.write_binary(str(tmp_path / "m"))
    imgs = tmp_path / "img"
    imgs.mkdir()
    for cid in (1, 2):
        cv2.imwrite(str(imgs / f"f{cid}.png"), np.zeros((H, W), np.uint8))
    refused(
        ["import", "colmap", str(tmp_path / "m"), str(imgs), "--out", str(tmp_path / "ds" / "p")],
        "cameras that differ",
        tmp_path / "ds",
    )


@pytest.mark.skipif(
    not REALDATA.is_dir(), reason="needs ../shared/realdata/alexander (not in the repository)"
)
def test_real_capture_imports_from_its_distorted_model(tmp_path):
    from bench.cli import main

    out = tmp_path / "real" / "alexander"
    args = ["import", "colmap", str(REALDATA / "sparse" / "0"), str(REALDATA / "images"), "--out", str(out)]
    assert main([*args, "--masks", str(REALDATA / "masks")]) == 0
    p = load_panicle(out, require_right=False)
    assert len(p.frame_ids) == 53 and (p.calib.width, p.calib.height) == (1200, 1200)
    obj = cv2.imread(str(out / "object" / f"{p.frame_ids[0]}.png"), cv2.IMREAD_UNCHANGED)
    assert 0.05 < (obj > 0).mean() < 0.95


def test_points_written_with_their_tracks(tmp_path, write_colmap_pycolmap, source):
    """``--points``: the model's points (times --scale) with the frames that observed each."""
    from bench.cli import main

    p = load_panicle(source)
    images = [
        (k + 1, (1.0, 0.0, 0.0, 0.0), (0.01 * k, 0.0, 0.0), f"{fid}.png")
        for k, fid in enumerate(p.frame_ids[:4])
    ]
    # image ids 4, 2, 1 observe point 0; image 3 point 1; point 2 is seen by image 2 only
    points = [
        ((0.0, 0.0, 0.5), (10, 20, 30), [(4, (1.0, 2.0)), (2, (3.0, 4.0)), (1, (5.0, 6.0))]),
        ((0.1, 0.0, 0.6), (40, 50, 60), [(3, (7.0, 8.0))]),
        ((0.0, 0.1, 0.7), (70, 80, 90), [(2, (9.0, 1.0))]),
    ]
    m = write_colmap_pycolmap(
        tmp_path / "m",
        p.calib.width,
        p.calib.height,
        "PINHOLE",
        [300.0, 300.0, 160.5, 120.5],
        images,
        points=points,
    )
    out = tmp_path / "ds" / "p"
    assert (
        main(
            ["import", "colmap", str(m), str(source / "left"), "--out", str(out), "--points", "--scale", "2"]
        )
        == 0
    )
    c = read_cloud(out / "colmap_points.ply")
    np.testing.assert_allclose(c.points, 2 * np.array([xyz for xyz, _, _ in points]), atol=1e-6)
    np.testing.assert_array_equal(c.colors, [rgb for _, rgb, _ in points])
    got = [c.tracks.frames[c.tracks.offsets[k] : c.tracks.offsets[k + 1]].tolist() for k in range(3)]
    assert got == [[0, 1, 3], [2], [1]]  # frames are image ids - 1 here (names sorted like ids)
