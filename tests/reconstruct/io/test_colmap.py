"""`panicle import colmap` (`reconstruct.io.colmap`): COLMAP models into panicle folders.

Round trips of COLMAP text and binary models written by the spec-following writers of
``conftest.py``, the pose and pixel convention in closed form, stereo rigs and scale, and
one-line refusals that leave nothing behind.
"""

from __future__ import annotations

import json
import shutil
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest

from bench.cli import main
from reconstruct import camera as cam
from reconstruct.check import DatasetError
from reconstruct.io import import_colmap, load_panicle, read_calib, read_poses

# ------------------------------------------------------------------ round trips


@pytest.mark.parametrize("key", ["txt", "bin"])
def test_colmap_round_trip_poses_calib_images(roundtrip, key):
    src = load_panicle(roundtrip["source"])
    got = load_panicle(roundtrip[key], require_right=False)
    assert got.frame_ids == src.frame_ids
    np.testing.assert_allclose(got.poses, src.poses, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got.calib.K_left, src.calib.K_left, rtol=0, atol=1e-12)
    assert (got.calib.width, got.calib.height) == (src.calib.width, src.calib.height)
    assert got.calib.monocular and got.calib.K_right is None and got.calib.baseline == 0.0
    raw = json.loads((roundtrip[key] / "calib.json").read_text())
    assert raw["T_left_right"] is None and raw["K_right"] is None
    for fid in src.frame_ids[:3]:  # PNGs are copied byte for byte
        assert got.left_path(fid).read_bytes() == src.left_path(fid).read_bytes()


def test_jpeg_images_become_png(source, tmp_path, colmap_entries, write_colmap_binary):
    p = load_panicle(source)
    ids = p.frame_ids[:3]
    jpg = tmp_path / "jpg"
    jpg.mkdir()
    for fid in ids:
        cv2.imwrite(
            str(jpg / f"{fid}.jpg"), cv2.imread(str(p.left_path(fid))), [cv2.IMWRITE_JPEG_QUALITY, 98]
        )
    params, images = colmap_entries(p.calib, ids, p.poses[:3], ext=".jpg", model="SIMPLE_PINHOLE")
    model = write_colmap_binary(
        tmp_path / "m", p.calib.width, p.calib.height, "SIMPLE_PINHOLE", params, images
    )
    (jpg / "not_registered.jpg").write_bytes((jpg / f"{ids[0]}.jpg").read_bytes())
    assert main(["import", "colmap", str(model), str(jpg), "--out", str(tmp_path / "ds" / "x")]) == 0
    got = load_panicle(tmp_path / "ds" / "x", require_right=False)
    assert got.frame_ids == ids
    img = got.load_left(ids[0])
    assert img.shape == (p.calib.height, p.calib.width, 3)
    assert np.abs(img.astype(int) - p.load_left(ids[0]).astype(int)).mean() < 3.0  # JPEG, not lossless


@pytest.mark.parametrize("fmt,model", [("txt", "PINHOLE"), ("bin", "SIMPLE_PINHOLE")])
def test_closed_form_convention(tmp_path, fmt, model, write_colmap_text, write_colmap_binary):
    """World-to-camera R = Ry(90°) (qvec (cos 45°, 0, sin 45°, 0)), t = (0.1, -0.2, 0.5).

    X_world = (-1, 0.3, 0.2): R X = (0.2, 0.3, 1), X_cam = (0.3, 0.1, 1.5).  COLMAP pixel:
    u = f * 0.3 / 1.5 + 50.5, v = fy * 0.1 / 1.5 + 40.5; ours is 0.5 less on both axes.
    Camera centre C = -R^T t = (0.5, 0.2, -0.1); optical axis R^T e_z = (-1, 0, 0).
    """
    f, fy = (100.0, 120.0) if model == "PINHOLE" else (100.0, 100.0)
    params = [f, fy, 50.5, 40.5] if model == "PINHOLE" else [f, 50.5, 40.5]
    c = np.sqrt(0.5)
    images = [(5, (c, 0.0, c, 0.0), (0.1, -0.2, 0.5), "view.png")]
    writer = write_colmap_text if fmt == "txt" else write_colmap_binary
    writer(tmp_path / "model", 101, 81, model, params, images)
    (tmp_path / "img").mkdir()
    cv2.imwrite(str(tmp_path / "img" / "view.png"), np.zeros((81, 101, 3), np.uint8))
    assert (
        main(
            [
                "import",
                "colmap",
                str(tmp_path / "model"),
                str(tmp_path / "img"),
                "--out",
                str(tmp_path / "d" / "p"),
            ]
        )
        == 0
    )
    p = load_panicle(tmp_path / "d" / "p", require_right=False)
    assert p.frame_ids == ["view"]
    T = p.poses[0]
    np.testing.assert_allclose(T[:3, 3], [0.5, 0.2, -0.1], atol=1e-12)
    np.testing.assert_allclose(T[:3, 2], [-1.0, 0.0, 0.0], atol=1e-12)
    uv, z = cam.project_world(np.array([[-1.0, 0.3, 0.2]]), p.calib.K_left, T)
    np.testing.assert_allclose(uv[0], [f * 0.2 + 50.0, fy * 0.1 / 1.5 + 40.0], atol=1e-9)
    np.testing.assert_allclose(z, [1.5], atol=1e-12)


def test_stereo_import_with_rig(source, roundtrip, tmp_path):
    model = roundtrip["base"] / "colmap_txt" / "sparse" / "0"
    dest = tmp_path / "stereo" / "p000"
    assert (
        main(
            [
                "import",
                "colmap",
                str(model),
                str(source / "left"),
                "--out",
                str(dest),
                "--rig",
                str(source / "calib.json"),
                "--right-images",
                str(source / "right"),
            ]
        )
        == 0
    )
    got = load_panicle(dest)  # right images required
    src = read_calib(source / "calib.json")
    assert not got.calib.monocular and got.has_right
    np.testing.assert_array_equal(got.calib.T_left_right, src.T_left_right)
    np.testing.assert_array_equal(got.calib.K_right, src.K_right)


def test_scale_multiplies_camera_centres(roundtrip, tmp_path, source):
    model = roundtrip["base"] / "colmap_bin" / "sparse" / "0"
    assert (
        main(
            [
                "import",
                "colmap",
                str(model),
                str(source / "left"),
                "--out",
                str(tmp_path / "s" / "p"),
                "--scale",
                "0.5",
            ]
        )
        == 0
    )
    got = read_poses(tmp_path / "s" / "p" / "poses.json")
    src = load_panicle(source).poses
    np.testing.assert_allclose(
        np.stack([f.T_world_cam for f in got])[:, :3, 3], 0.5 * src[:, :3, 3], atol=1e-9
    )


@pytest.mark.parametrize("extra", [[], ["--disparity-dir", "DISP"]])
def test_reconstruct_of_a_monocular_import_without_pairs_refused(roundtrip, tmp_path, capsys, extra):
    extra = [str(tmp_path) if a == "DISP" else a for a in extra]
    capsys.readouterr()
    code = main(
        ["reconstruct", str(roundtrip["bin"].parent), "--out", str(tmp_path / "run"), "--no-score", *extra]
    )
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err
    if extra:  # precomputed disparities need a right camera
        assert "monocular calibration" in err and "panicle score" in err
    else:  # the tiny tier's views are 26 degrees apart, diagonally: no monocular stereo pair
        assert "no two frames make a stereo pair" in err


# ------------------------------------------------------------------ bad input


@pytest.fixture()
def tiny_model(tmp_path, source, colmap_entries, write_colmap_text, write_colmap_binary):
    """``tiny_model(model="PINHOLE", fmt="txt", n=2)``: a COLMAP model of the first n frames of ``source``."""

    def make(model="PINHOLE", fmt="txt", n=2) -> Path:
        p = load_panicle(source)
        params, images = colmap_entries(p.calib, p.frame_ids[:n], p.poses[:n], model=model)
        writer = write_colmap_text if fmt == "txt" else write_colmap_binary
        return writer(tmp_path / f"model_{model}_{fmt}", p.calib.width, p.calib.height, model, params, images)

    return make


@pytest.mark.parametrize("fmt", ["txt", "bin"])
@pytest.mark.parametrize("model", ["OPENCV_FISHEYE", "FOV"])
def test_fisheye_camera_model_refused(source, tmp_path, refused, fmt, model, write_colmap_pycolmap):
    p = load_panicle(source)
    params = (
        [200.0, 200.0, 160.0, 120.0, 0.01, 0.0, 0.0, 0.0]
        if model == "OPENCV_FISHEYE"
        else [200, 200, 160, 120, 0.5]
    )
    images = [(1, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 1.0), "000.png")]
    m = write_colmap_pycolmap(tmp_path / "m", p.calib.width, p.calib.height, model, params, images, fmt=fmt)
    refused(
        ["import", "colmap", str(m), str(source / "left"), "--out", str(tmp_path / "new" / "p")],
        f"uses the {model} model, which is not supported",
        tmp_path / "new",
    )


def test_unknown_camera_model(source, tmp_path, tiny_model, refused):
    model = tiny_model()
    text = (model / "cameras.txt").read_text().replace(" PINHOLE ", " FANCY_LENS ")
    (model / "cameras.txt").write_text(text)
    refused(
        ["import", "colmap", str(model), str(source / "left"), "--out", str(tmp_path / "new" / "p")],
        "Camera model does not exist",
        tmp_path / "new",
    )


def test_image_names_matching_no_file(source, tmp_path, tiny_model, refused):
    model = tiny_model()
    text = (model / "images.txt").read_text().replace("001.png", "IMG_0001.JPG")
    (model / "images.txt").write_text(text)
    refused(
        ["import", "colmap", str(model), str(source / "left"), "--out", str(tmp_path / "new" / "p")],
        "IMG_0001.JPG",
        tmp_path / "new",
    )


@pytest.mark.parametrize("cut", [5, -3, "model_id", "trailing"])
def test_corrupt_cameras_bin(source, tmp_path, tiny_model, refused, cut):
    model = tiny_model(fmt="bin")
    raw = (model / "cameras.bin").read_bytes()
    if cut == "model_id":
        raw = raw[:12] + struct.pack("<i", 99) + raw[16:]
    elif cut == "trailing":
        raw = raw + b"\x01\x02"
    else:
        raw = raw[:cut]
    (model / "cameras.bin").write_bytes(raw)
    refused(
        ["import", "colmap", str(model), str(source / "left"), "--out", str(tmp_path / "new" / "p")],
        "unknown camera model id 99" if cut == "model_id" else "corrupt COLMAP binary file",
        tmp_path / "new",
    )


def test_failure_while_writing_leaves_nothing(source, tmp_path, tiny_model, refused):
    """A corrupt second image is found only while copying: the half-built folder must go."""
    imgs = tmp_path / "imgs"
    shutil.copytree(source / "left", imgs)
    (imgs / "001.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 8 + b"garbage")
    model = tiny_model(n=3)
    ds = tmp_path / "ds"
    ds.mkdir()
    refused(["import", "colmap", str(model), str(imgs), "--out", str(ds / "p")], "001.png", ds / "p")
    assert list(ds.iterdir()) == []


def test_existing_output_refused(source, tmp_path, capsys, tiny_model):
    model = tiny_model()
    (tmp_path / "ds" / "p").mkdir(parents=True)
    capsys.readouterr()
    assert (
        main(["import", "colmap", str(model), str(source / "left"), "--out", str(tmp_path / "ds" / "p")]) == 2
    )
    assert "already exists" in capsys.readouterr().err
    bars = []
    with pytest.raises(DatasetError, match=r"p: already exists; import into a new folder"):
        import_colmap(model, source / "left", tmp_path / "ds" / "p", progress_factory=bars.append)
    assert bars == []  # refused before a progress bar is opened (none is left unclosed)
