"""Dataset format v1 loader: the happy path and every error path, one line naming the file."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from bench.cli import main
from reconstruct.check import DatasetError
from reconstruct.io import (
    Calibration,
    load_dataset,
    load_panicle,
    read_calib,
    read_object_mask,
    read_poses,
    validate_panicle,
)


@pytest.fixture()
def panicle_copy(tiny_dataset, tmp_path):
    dst = tmp_path / "p000"
    shutil.copytree(tiny_dataset / "p000", dst)
    return dst


def test_loads_synthetic_panicle(tiny_panicle):
    p = tiny_panicle
    assert p.has_right and p.has_masks and p.has_scores and p.has_gt
    assert len(p.frames) == 16
    img = p.load_left(p.frame_ids[0])
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    mask = p.load_mask(p.frame_ids[0])
    assert mask.shape == (240, 320) and mask.max() > 0
    assert p.calib.baseline > 0


def test_dataset_lists_panicles(tiny_dataset):
    ds = load_dataset(tiny_dataset)
    assert ds.panicle_ids == ("p000", "p001", "p002")
    assert set(ds.table["p000"]) >= {"panicle_id", "variety", "gt_seed_count", "gt_seed_weight_g"}


def _one_problem(folder, match):
    with pytest.raises(DatasetError, match=match) as info:
        load_panicle(folder)
    line = str(info.value)
    assert "\n" not in line
    return line


def test_missing_image(panicle_copy):
    (panicle_copy / "left" / "003.png").unlink()
    line = _one_problem(panicle_copy, "003.png")
    assert "left" in line


def test_pose_count_differs_from_image_count(panicle_copy):
    poses = json.loads((panicle_copy / "poses.json").read_text())
    poses["frames"] = poses["frames"][:-1]
    (panicle_copy / "poses.json").write_text(json.dumps(poses))
    line = _one_problem(panicle_copy, "15 poses")
    assert "16 images" in line


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda T: T.__setitem__((0, 0), float("nan")), "NaN"),
        (lambda T: T.__setitem__((0, 0), 2.0), "not rigid"),
    ],
    ids=["nan", "non-rigid"],
)
def test_bad_pose(panicle_copy, edit, match):
    poses = json.loads((panicle_copy / "poses.json").read_text())
    T = np.array(poses["frames"][5]["T_world_cam"])
    edit(T)
    poses["frames"][5]["T_world_cam"] = T.tolist()
    (panicle_copy / "poses.json").write_text(json.dumps(poses))
    line = _one_problem(panicle_copy, match)
    assert "poses.json" in line and "frame 005" in line


def test_K_not_3x3(panicle_copy):
    calib = json.loads((panicle_copy / "calib.json").read_text())
    calib["K_left"] = calib["K_left"][:2]
    (panicle_copy / "calib.json").write_text(json.dumps(calib))
    _one_problem(panicle_copy, r"calib.json: K_left must be 3x3")


def test_zero_baseline(panicle_copy):
    calib = json.loads((panicle_copy / "calib.json").read_text())
    calib["T_left_right"] = np.eye(4).tolist()
    (panicle_copy / "calib.json").write_text(json.dumps(calib))
    _one_problem(panicle_copy, "zero baseline")


def test_mask_size_differs(panicle_copy):
    cv2.imwrite(str(panicle_copy / "masks" / "002.png"), np.zeros((10, 12), np.uint16))
    line = _one_problem(panicle_copy, "mask is 12x10")
    assert "002.png" in line


def test_corrupt_png(panicle_copy):
    (panicle_copy / "right" / "004.png").write_bytes(b"not a png at all, just text padding....")
    _one_problem(panicle_copy, r"004.png: not a PNG")


def test_truncated_png_fails_on_read(panicle_copy):
    path = panicle_copy / "left" / "001.png"
    path.write_bytes(path.read_bytes()[:200])
    p = load_panicle(panicle_copy)  # header is intact: validation passes
    with pytest.raises(DatasetError, match="001.png: corrupt PNG"):
        p.load_left("001")


def test_corrupt_json(panicle_copy):
    (panicle_copy / "calib.json").write_text("{ width: ")
    _one_problem(panicle_copy, "calib.json: corrupt JSON")


def test_validate_collects_every_problem(panicle_copy):
    (panicle_copy / "left" / "003.png").unlink()
    (panicle_copy / "right" / "004.png").write_bytes(b"xx")
    problems = validate_panicle(panicle_copy)
    assert any("003.png" in p for p in problems)
    assert any("004.png" in p for p in problems)


def test_duplicate_frame_id(tmp_path):
    path = tmp_path / "poses.json"
    T = np.eye(4).tolist()
    path.write_text(
        json.dumps({"frames": [{"id": "000", "T_world_cam": T}, {"id": "000", "T_world_cam": T}]})
    )
    with pytest.raises(DatasetError, match="appears twice"):
        read_poses(path)


def test_cli_bad_input_exit_code(tmp_path, capsys):
    code = main(["synth", str(tmp_path / "x"), "--panicles", "0"])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--panicles" in err[0]
    assert not (tmp_path / "x").exists()


def test_monocular_calib_round_trip_and_checks(tmp_path):
    K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
    c = Calibration(width=320, height=240, K_left=K, K_right=None, T_left_right=None)
    (tmp_path / "calib.json").write_text(json.dumps(c.to_json()))
    back = read_calib(tmp_path / "calib.json")
    assert back.monocular and back.K_right is None and back.baseline == 0.0
    np.testing.assert_array_equal(back.K_left, K)
    bad = dict(c.to_json(), T_left_right=np.eye(4).tolist())  # K_right null but a rig transform
    (tmp_path / "calib.json").write_text(json.dumps(bad))
    with pytest.raises(DatasetError, match="K_right is null"):
        read_calib(tmp_path / "calib.json")


# ---------------------------------------------------------------- object masks (v1 extension)


def _write_objects(folder, p, value=255):
    """One 8-bit object mask per frame of panicle ``p`` in ``folder/object``: where GT depth hit something."""
    (folder / "object").mkdir()
    for fid in p.frame_ids:
        obj = np.where(p.load_gt_depth(fid) > 0, value, 0).astype(np.uint8)
        cv2.imwrite(str(folder / "object" / f"{fid}.png"), obj)


def test_object_masks_are_optional_and_read_as_bool(panicle_copy, tiny_panicle):
    p = load_panicle(panicle_copy)
    assert not p.has_objects and p.load_object(p.frame_ids[0]) is None
    _write_objects(panicle_copy, tiny_panicle, value=7)  # any nonzero value is object
    p = load_panicle(panicle_copy)
    assert p.has_objects
    for fid in p.frame_ids[:3]:
        obj = p.load_object(fid)
        assert obj.dtype == bool and obj.shape == (240, 320)
        np.testing.assert_array_equal(obj, tiny_panicle.load_gt_depth(fid) > 0)
    assert read_object_mask(p.object_path(p.frame_ids[0])).any()


def test_object_mask_missing_for_a_frame(panicle_copy, tiny_panicle):
    _write_objects(panicle_copy, tiny_panicle)
    (panicle_copy / "object" / "005.png").unlink()
    line = _one_problem(panicle_copy, r"object/005.png: missing object mask for frame 005")
    assert "remove the folder" in line


@pytest.mark.parametrize(
    "image, match",
    [
        (np.zeros((10, 12), np.uint8), r"object mask is 12x10, its image is 320x240"),
        (np.zeros((240, 320), np.uint16), r"must be an 8-bit single-channel \(gray\) PNG.*got 16-bit gray"),
        (np.zeros((240, 320, 3), np.uint8), r"must be an 8-bit single-channel \(gray\) PNG.*got 8-bit RGB"),
    ],
)
def test_object_mask_of_the_wrong_size_or_kind(panicle_copy, tiny_panicle, image, match):
    _write_objects(panicle_copy, tiny_panicle)
    cv2.imwrite(str(panicle_copy / "object" / "002.png"), image)
    line = _one_problem(panicle_copy, match)
    assert "object/002.png" in line


def test_object_mask_not_a_png_or_corrupt(panicle_copy, tiny_panicle):
    _write_objects(panicle_copy, tiny_panicle)
    (panicle_copy / "object" / "003.png").write_bytes(b"not a png at all, just text padding....")
    _one_problem(panicle_copy, r"object/003.png: not a PNG")
    path = panicle_copy / "object" / "003.png"
    shutil.copyfile(panicle_copy / "object" / "004.png", path)
    path.write_bytes(path.read_bytes()[:60])  # header intact: found when read
    p = load_panicle(panicle_copy)
    with pytest.raises(DatasetError, match="003.png: corrupt PNG"):
        p.load_object("003")


def test_object_reader_refuses_what_validation_would(tmp_path):
    """read_object_mask on its own (no header check first) still names the file and the problem."""
    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((4, 5, 3), np.uint8))
    with pytest.raises(DatasetError, match=r"a.png: an object mask must be .*; got 3 channels"):
        read_object_mask(tmp_path / "a.png")
    cv2.imwrite(str(tmp_path / "b.png"), np.zeros((4, 5), np.uint16))
    with pytest.raises(DatasetError, match=r"b.png: an object mask must be .*; got 16-bit values"):
        read_object_mask(tmp_path / "b.png")
    cv2.imwrite(str(tmp_path / "c.png"), np.zeros((4, 5), np.uint8))
    with pytest.raises(DatasetError, match=r"c.png: object mask is 5x4, its image is 6x4"):
        read_object_mask(tmp_path / "c.png", expect=(4, 6))
