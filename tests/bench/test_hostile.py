"""Hostile and careless input, class by class (issue 20): one line naming the file or option, the right
exit code, nothing written.  Each case failed on the code before it (a traceback, a silent exit 0, a
library's own line on stderr, or a score that should not exist)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zlib

import numpy as np
import pytest

from bench.cli import main
from reconstruct.io import write_ply


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.fixture
def panicle_copy(tiny_dataset, tmp_path):
    """A private copy of the tiny tier's p000 (in a dataset folder of its own)."""
    data = tmp_path / "data"
    data.mkdir()
    shutil.copytree(tiny_dataset / "p000", data / "p000")
    return data / "p000"


# ---------------------------------------------------------------- numeric options


@pytest.mark.parametrize(
    "option",
    [
        ["--smooth", "-1"],
        ["--smooth", "nan"],
        ["--smooth", "inf"],
        ["--jobs", "0"],
        ["--jobs", "-2"],
        ["--k", "0"],
        ["--point-size", "0"],
        ["--trials", "0"],
        ["--seed", "-1"],
        ["--scales", "0,inf"],
        ["--scales", "0,-1"],
    ],
)
def test_bad_numeric_options_are_one_line_and_write_nothing(tiny_dataset, tmp_path, capsys, option):
    out = tmp_path / "run"
    assert main(["noise", str(tiny_dataset), "--out", str(out), *option]) == 2
    line = _one_line(capsys)
    assert option[0] in line and line.startswith("panicle noise: error:")
    assert not out.exists()


def test_out_naming_a_file_is_bad_input(tiny_dataset, tmp_path, capsys):
    target = tmp_path / "a-file"
    target.write_text("not a folder")
    assert main(["reconstruct", str(tiny_dataset), "--out", str(target), "--panicle", "p000"]) == 2
    assert str(target) in _one_line(capsys)
    assert target.read_text() == "not a folder"


# ---------------------------------------------------------------- implausible captures


def test_identical_poses_are_refused(panicle_copy, capsys):
    poses = json.loads((panicle_copy / "poses.json").read_text())
    for f in poses["frames"]:
        f["T_world_cam"] = poses["frames"][0]["T_world_cam"]
    (panicle_copy / "poses.json").write_text(json.dumps(poses))
    assert main(["reconstruct", str(panicle_copy.parent), "--out", str(panicle_copy.parent / "run")]) == 2
    line = _one_line(capsys)
    assert "poses.json" in line and "poses are the same matrix" in line


def _ply(path, points):
    n = len(points)
    write_ply(path, points, np.full((n, 3), 128, np.uint8), np.zeros(n, np.int64))
    return path


def test_a_cloud_outside_every_view_is_refused_not_scored(panicle_copy, tmp_path, capsys):
    """Issue 20: a cloud 100 m from every camera rendered nothing and scored better than the real one.
    Out of every view (far along the ring's axis): refused.  In a view but covering nothing (100 m
    away, a few pixels): scored, flagged low_coverage in score.json, with a warning."""
    from reconstruct import camera as cam
    from reconstruct.io import load_panicle

    poses = load_panicle(panicle_copy).poses
    centre = poses[:, :3, 3].mean(axis=0)
    rng = np.random.default_rng(0)
    blob = rng.normal(0, 0.01, (2000, 3))
    out = tmp_path / "score.json"
    above = _ply(tmp_path / "above.ply", blob + centre + 100.0 * cam.ring_axis(poses)[1])
    assert main(["score", "--cloud", str(above), "--panicle", str(panicle_copy), "--out", str(out)]) == 2
    line = _one_line(capsys)
    assert "no point of the cloud lies in any camera's view" in line and "m from the nearest camera" in line
    assert not out.exists()
    far = _ply(tmp_path / "far.ply", blob + centre + [100.0, 0, 0])
    assert main(["score", "--cloud", str(far), "--panicle", str(panicle_copy), "--out", str(out)]) == 0
    s = json.loads(out.read_text())
    assert s["low_coverage"] is True and s["mean_coverage"] < 0.5
    assert "LOW COVERAGE" in capsys.readouterr().out


def test_a_baseline_of_a_thousand_metres_is_refused_before_stereo(panicle_copy, capsys):
    calib = json.loads((panicle_copy / "calib.json").read_text())
    calib["T_left_right"][0][3] *= 1e5  # a 1000 m rig: millimetres written as metres, or worse
    (panicle_copy / "calib.json").write_text(json.dumps(calib))
    assert main(["reconstruct", str(panicle_copy.parent), "--out", str(panicle_copy.parent / "run")]) == 2
    line = _one_line(capsys)
    assert "calib.json" in line and "disparities" in line


def test_a_focal_length_of_1e30_is_refused(panicle_copy, capsys):
    calib = json.loads((panicle_copy / "calib.json").read_text())
    calib["K_left"][0][0] = 1e30
    (panicle_copy / "calib.json").write_text(json.dumps(calib))
    assert main(["reconstruct", str(panicle_copy.parent), "--out", str(panicle_copy.parent / "run")]) == 2
    assert "calib.json: K_left has a focal length" in _one_line(capsys)


# ---------------------------------------------------------------- files


def _png_chunk(kind: bytes, body: bytes) -> bytes:
    return len(body).to_bytes(4, "big") + kind + body + zlib.crc32(kind + body).to_bytes(4, "big")


def test_a_png_header_claiming_60000_squared_pixels_is_refused_before_decoding(panicle_copy, capsys):
    ihdr = (60000).to_bytes(4, "big") * 2 + bytes([8, 2, 0, 0, 0])
    png = b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", ihdr) + _png_chunk(b"IEND", b"")
    (panicle_copy / "left" / "000.png").write_bytes(png)
    assert main(["reconstruct", str(panicle_copy.parent), "--out", str(panicle_copy.parent / "run")]) == 2
    line = _one_line(capsys)
    assert "000.png" in line and "60000x60000" in line


def test_a_damaged_png_is_one_line_and_no_libpng_noise(panicle_copy, tmp_path):
    """libpng printed its own line on stderr before the suite's; the chunk CRCs are checked first."""
    png = panicle_copy / "left" / "003.png"
    data = bytearray(png.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one flipped byte inside the image data
    png.write_bytes(bytes(data))
    cloud = tmp_path / "c.ply"
    pts = np.random.default_rng(1).normal(0, 0.001, (500, 3))
    write_ply(cloud, pts, np.full((500, 3), 100, np.uint8), np.zeros(500, np.int64))
    env = {**os.environ, "PYOPENGL_PLATFORM": "osmesa"}
    proc = subprocess.run(
        [sys.executable, "-m", "bench.cli", "score", "--cloud", str(cloud), "--panicle", str(panicle_copy),
         "--out", str(tmp_path / "s.json")],
        capture_output=True, text=True, env=env,
    )  # fmt: skip
    lines = [ln for ln in proc.stderr.splitlines() if not ln.startswith(("INFO", "WARNING"))]
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert "003.png: corrupt PNG" in lines[0] and "libpng" not in proc.stderr


def test_a_panicle_table_with_a_byte_order_mark_loads(panicle_copy, capsys):
    """Issue 20: a panicles.csv saved by a spreadsheet (UTF-8 with BOM) had 'no panicle_id column'."""
    table = panicle_copy.parent / "panicles.csv"
    table.write_bytes("\ufeffpanicle_id,variety\np000,x\n".encode())
    from reconstruct.io import load_dataset

    assert load_dataset(panicle_copy.parent).panicle_ids == ("p000",)
    table.write_bytes("panicle_id,variety\np000,x\n".encode("utf-16"))
    assert main(["reconstruct", str(panicle_copy.parent), "--out", str(panicle_copy.parent / "run")]) == 2
    line = _one_line(capsys)
    assert "panicles.csv: the file is UTF-16" in line and "save it as UTF-8" in line


def test_an_empty_seeds_table_is_not_recounted_to_zero(tiny_dataset, tmp_path, capsys):
    unit = tmp_path / "run" / "p000" / "ours"
    unit.mkdir(parents=True)
    (unit / "seeds.csv").write_text("")
    (unit / "poses.json").write_text((tiny_dataset / "p000" / "poses.json").read_text())
    assert main(["count", str(tmp_path / "run")]) == 2
    assert "seeds.csv: is empty (no header line)" in _one_line(capsys)


@pytest.mark.parametrize(
    "content, problem",
    [
        ("[]", "not a panicle check baseline"),
        ("{broken", "corrupt baseline JSON"),
        ("nan-value", "value must be a finite number"),
        ("negative-tolerance", "tolerance must be >= 0"),
        ("unknown-variant", "must list known variants"),
    ],
)
def test_bad_gate_baselines_are_refused(tmp_path, capsys, content, problem):
    from pathlib import Path

    good = json.loads((Path(__file__).parents[2] / "bench" / "baselines" / "tiny.json").read_text())
    first = next(iter(good["figures"].values()))
    metric = next(iter(first))
    if content == "nan-value":
        first[metric]["value"] = float("nan")
    elif content == "negative-tolerance":
        first[metric]["tolerance"] = -0.1
    elif content == "unknown-variant":
        good["check"]["variants"] = ["ours", "bogus"]
    text = json.dumps(good) if content in ("nan-value", "negative-tolerance", "unknown-variant") else content
    path = tmp_path / "baseline.json"
    path.write_text(text)
    assert main(["check", "--baseline", str(path), "--work", str(tmp_path / "w")]) == 2
    line = _one_line(capsys)
    assert str(path) in line and problem in line
    assert not (tmp_path / "w").exists() or not any((tmp_path / "w").iterdir())


def test_an_unreachable_scheduler_is_one_line_and_exit_1(tiny_dataset, tmp_path, capsys):
    pytest.importorskip("dask.distributed")
    out = tmp_path / "run"
    code = main(["noise", str(tiny_dataset), "--out", str(out), "--scheduler", "tcp://127.0.0.1:9"])
    assert code == 1
    assert "no Dask scheduler answered" in _one_line(capsys)


# ---------------------------------------------------------------- imports


def test_a_colmap_images_txt_without_points2d_lines_is_refused(tmp_path):
    """Issue 20: COLMAP's reader took every second image line for the POINTS2D of the one before and
    imported half the frames with exit 0."""
    from reconstruct.check import DatasetError
    from reconstruct.io.colmap_model import read_colmap_model

    (tmp_path / "cameras.txt").write_text("1 PINHOLE 32 24 30 30 15.5 11.5\n")
    (tmp_path / "points3D.txt").write_text("")
    lines = [f"{k} 1 0 0 0 {0.01 * k} 0 0.3 1 {k:03d}.png" for k in range(1, 5)]
    (tmp_path / "images.txt").write_text("# Image list\n" + "\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=r"images.txt: line 3 should be the POINTS2D line .* '001.png'"):
        read_colmap_model(tmp_path)
    (tmp_path / "images.txt").write_text("".join(f"{ln}\n\n" for ln in lines))  # empty POINTS2D lines
    assert len(read_colmap_model(tmp_path).images) == 4


@pytest.mark.parametrize("bad", [float("nan"), 1e12])
def test_coco_polygons_with_nan_or_huge_coordinates_are_refused(tiny_dataset, tmp_path, capsys, bad):
    """Issue 20: a NaN polygon was accepted; coordinates of 1e12 crashed pycocotools (segfault)."""
    data = tmp_path / "data"
    shutil.copytree(tiny_dataset / "p000", data / "p000", ignore=shutil.ignore_patterns("masks", "scores"))
    coco = {
        "images": [{"id": 1, "file_name": "000.png", "width": 320, "height": 240}],
        "annotations": [
            {"id": 1, "image_id": 1, "category_id": 1, "segmentation": [[10, 10, 40, 10, bad, 40, 10, 40]]}
        ],
        "categories": [{"id": 1, "name": "seed"}],
    }
    path = tmp_path / "coco.json"
    path.write_text(json.dumps(coco))
    assert main(["import", "coco", str(path), "--dataset", str(data / "p000")]) == 2
    assert "polygon coordinates must be finite" in _one_line(capsys)
    assert not (data / "p000" / "masks").exists()


def test_truncated_images_are_found_before_decoding():
    import cv2

    from reconstruct.io.formats import encoded_image_problem

    img = np.random.default_rng(0).integers(0, 255, (40, 60, 3), dtype=np.uint8)
    for ext in (".png", ".jpg"):
        data = cv2.imencode(ext, img)[1].tobytes()
        assert encoded_image_problem(data) is None
        assert "truncated" in encoded_image_problem(data[: len(data) * 2 // 3])


def test_a_rig_with_the_right_camera_on_the_left_names_calib_json(panicle_copy, capsys):
    """Issue 20: 'rectify_pair: the right camera is left of the left camera' named no file."""
    calib = json.loads((panicle_copy / "calib.json").read_text())
    calib["T_left_right"][0][3] *= -1
    (panicle_copy / "calib.json").write_text(json.dumps(calib))
    assert main(["reconstruct", str(panicle_copy.parent), "--out", str(panicle_copy.parent / "run")]) == 2
    line = _one_line(capsys)
    assert "calib.json: rectify_pair: the right camera is left of the left camera" in line


def test_stereo_memory_is_checked_before_allocation(tiny_dataset, tmp_path, capsys, monkeypatch):
    """Full 8-path SGBM holds a width x height x disparities cost volume: more than the free memory
    is one line saying what to change (here the free memory is made small)."""
    import reconstruct.frames as frames

    real = os.sysconf
    monkeypatch.setattr(
        frames.os, "sysconf", lambda name: 1000 if name == "SC_AVPHYS_PAGES" else real(name)
    )  # 4 MB free
    argv = ["reconstruct", str(tiny_dataset), "--out", str(tmp_path / "run"), "--panicle", "p000"]
    assert main([*argv, "--set", "stereo.mode=hh"]) == 2
    line = _one_line(capsys)
    assert "stereo.mode=hh" in line and "GiB are free" in line and "sgbm_3way" in line


def test_cameras_that_all_look_away_name_poses_json(panicle_copy, capsys):
    poses = json.loads((panicle_copy / "poses.json").read_text())
    flip = np.diag([-1.0, 1.0, -1.0, 1.0])  # half a turn about each camera's y axis: looking outwards
    for f in poses["frames"]:
        f["T_world_cam"] = (np.array(f["T_world_cam"]) @ flip).tolist()
    (panicle_copy / "poses.json").write_text(json.dumps(poses))
    assert main(["reconstruct", str(panicle_copy.parent), "--out", str(panicle_copy.parent / "run")]) == 2
    line = _one_line(capsys)
    assert "poses.json: no camera looks towards the common scene centre" in line


def test_a_cloud_with_bad_frame_ids_names_its_file(panicle_copy, tmp_path, capsys):
    """Issue 20: a cloud's bad frame ids were reported without the cloud's file."""
    from reconstruct.io import load_panicle

    centre = load_panicle(panicle_copy).poses[:, :3, 3].mean(axis=0)
    pts = np.random.default_rng(2).normal(0, 0.005, (300, 3)) + centre
    cloud = tmp_path / "c.ply"
    write_ply(cloud, pts, np.full((300, 3), 100, np.uint8), np.full(300, 999, np.int64))  # no frame 999
    assert (
        main(
            [
                "score",
                "--cloud",
                str(cloud),
                "--panicle",
                str(panicle_copy),
                "--out",
                str(tmp_path / "s.json"),
            ]
        )
        == 2
    )
    line = _one_line(capsys)
    assert line.startswith(f"panicle score: error: {cloud}: ") and "999" in line


def test_collinear_cameras_get_one_warning(panicle_copy, caplog):
    import logging

    from reconstruct.io import load_panicle

    poses = json.loads((panicle_copy / "poses.json").read_text())
    for k, f in enumerate(poses["frames"]):  # every camera on the x axis, 1 cm apart
        T = np.eye(4)
        T[0, 3] = 0.01 * k
        f["T_world_cam"] = T.tolist()
    (panicle_copy / "poses.json").write_text(json.dumps(poses))
    with caplog.at_level(logging.WARNING):
        load_panicle(panicle_copy)
        load_panicle(panicle_copy)
    assert caplog.text.count("camera centres lie on a line") == 1
