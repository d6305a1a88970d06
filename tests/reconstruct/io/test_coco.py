"""`panicle import coco` (`reconstruct.io.coco`): COCO instances into a panicle's masks and scores.

COCO instances (compressed and uncompressed RLE, polygons) written by ``conftest.py``'s writer
round trip into a panicle's masks and scores, the imported panicle scores as the original does,
and bad input is refused in one line.
"""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np

from bench.cli import main
from reconstruct import camera as cam
from reconstruct.io import load_panicle, write_ply

# ------------------------------------------------------------------ round trips


def test_coco_rle_round_trip_masks_and_scores(roundtrip):
    src = load_panicle(roundtrip["source"])
    got = load_panicle(roundtrip["txt"], require_right=False)
    assert got.has_masks and got.has_scores
    for fid in src.frame_ids:
        m0, s0 = src.load_mask(fid), src.load_scores(fid)
        m1, s1 = got.load_mask(fid), got.load_scores(fid)
        ids = [int(i) for i in np.unique(m0) if i]
        lut = np.zeros(m0.max() + 1, dtype=np.int64)
        lut[ids] = np.arange(1, len(ids) + 1)  # 1..n in annotation (= increasing original id) order
        np.testing.assert_array_equal(m1, lut[m0])
        assert s1 == {k + 1: s0[i] for k, i in enumerate(ids)}
        assert cv2.imread(str(got.mask_path(fid)), cv2.IMREAD_UNCHANGED).dtype == np.uint16


def test_coco_polygons_default_score_and_empty_frames(source, roundtrip, tmp_path, write_coco):
    dest = tmp_path / "poly" / "p000"
    shutil.copytree(roundtrip["bin"], dest)
    p = load_panicle(source)
    skip = (p.frame_ids[0],)
    written = write_coco(tmp_path / "poly.json", p, style="poly", skip_frames=skip, omit_scores=True)[
        "_written"
    ]
    assert (
        main(["import", "coco", str(tmp_path / "poly.json"), "--dataset", str(dest), "--category", "7"]) == 0
    )
    got = load_panicle(dest, require_right=False)
    assert not got.load_mask(skip[0]).any() and got.load_scores(skip[0]) == {}
    ious = []
    for fid in p.frame_ids[1:4]:
        m0, m1 = p.load_mask(fid), got.load_mask(fid)
        assert set(got.load_scores(fid).values()) == {1.0}  # no "score" field: confidence 1.0
        for k, i in enumerate(written[fid], start=1):
            a, b = m0 == i, m1 == k
            ious.append((a & b).sum() / (a | b).sum())
    # measured: min 0.97, median 1.0 over 341 instances (pycocotools rasterises the edge polygons)
    assert len(ious) > 100 and min(ious) > 0.8, (len(ious), min(ious))


def test_same_score_as_original(roundtrip, tmp_path):
    """A cloud back-projected from GT depth (true poses) scores the same on original and import.

    The original panicle and the one imported through COLMAP and COCO.
    """
    src = load_panicle(roundtrip["source"])
    T_true = src.load_gt_poses()
    pts, cols, frame = [], [], []
    for i in (0, 5, 10):
        fid = src.frame_ids[i]
        P, pix = cam.backproject_depth(src.load_gt_depth(fid), src.calib.K_left)
        pts.append(cam.transform(T_true[i], P))
        cols.append(src.load_left(fid)[pix[:, 0], pix[:, 1]])
        frame.append(np.full(len(P), i))
    cloud = tmp_path / "cloud.ply"
    write_ply(cloud, np.concatenate(pts), np.concatenate(cols), np.concatenate(frame))
    scores = []
    for panicle, name in ((roundtrip["source"], "a.json"), (roundtrip["txt"], "b.json")):
        assert (
            main(["score", "--cloud", str(cloud), "--panicle", str(panicle), "--out", str(tmp_path / name)])
            == 0
        )
        scores.append(json.loads((tmp_path / name).read_text()))
    a, b = scores
    assert a["n_seeds"] > 0
    for key in ("ab_mse", "ab_ssim", "n_seeds", "n_images"):
        assert a[key] == b[key], key


# ------------------------------------------------------------------ bad input


def test_coco_image_matching_no_frame(roundtrip, source, tmp_path, write_coco, refused):
    dest = tmp_path / "c" / "p000"
    shutil.copytree(roundtrip["bin"], dest)
    obj = write_coco(tmp_path / "a.json", load_panicle(source), style="rle")
    obj["images"][2]["file_name"] = "frames/IMG_9999.jpg"
    (tmp_path / "a.json").write_text(json.dumps(obj))
    refused(
        ["import", "coco", str(tmp_path / "a.json"), "--dataset", str(dest), "--category", "seed"],
        "IMG_9999.jpg",
        dest / "masks",
    )
    assert sorted(q.name for q in dest.iterdir()) == ["calib.json", "left", "poses.json"]
    # several categories and none chosen: one line listing them
    refused(
        ["import", "coco", str(tmp_path / "a.json"), "--dataset", str(dest)],
        "seed (7)",
        dest / "masks",
    )


def test_coco_refuses_to_overwrite_masks_without_replace(roundtrip, tmp_path, capsys):
    coco = roundtrip["base"] / "seeds_rle.json"
    capsys.readouterr()
    assert main(["import", "coco", str(coco), "--dataset", str(roundtrip["txt"]), "--category", "seed"]) == 2
    assert "--replace" in capsys.readouterr().err
