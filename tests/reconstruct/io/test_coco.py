"""`panicle import coco` (`reconstruct.io.coco`): COCO instances into a panicle's masks and scores.

COCO instances (compressed and uncompressed RLE, polygons) written by ``conftest.py``'s writer
round trip into a panicle's masks and scores, the imported panicle scores as the original does,
random polygons and RLEs give the masks of pycocotools' full-frame ``annToMask``, and bad input is
refused in one line.
"""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest
from pycocotools.coco import COCO

from bench.cli import main
from reconstruct import camera as cam
from reconstruct.io import import_coco, load_panicle, write_ply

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


# ------------------------------------------------------------------ against pycocotools' annToMask


def random_polygon(rng, cx: float, cy: float, radius: float) -> list[float]:
    """A star-shaped polygon of 3 to 24 vertices around (cx, cy), flattened ``[x0, y0, x1, y1, ...]``."""
    n = int(rng.integers(3, 25))
    angle = np.sort(rng.uniform(0.0, 2 * np.pi, n))
    r = radius * rng.uniform(0.3, 1.0, n)
    return np.stack([cx + r * np.cos(angle), cy + r * np.sin(angle)], axis=1).ravel().tolist()


def random_segmentations(rng, h: int, w: int, n: int, compressed_rle, uncompressed_rle) -> list:
    """``n`` segmentations over an (h, w) image, the ones that cover most of it first.

    Polygons (one or several parts; inside the image, across its borders, sub-pixel, larger than the
    image) and RLEs, compressed and not: random noise (many short runs), bands of whole columns (runs
    that go on into the next column), masks holding pixel (0, 0) or the last pixel.
    """
    segs: list = [[random_polygon(rng, w / 2, h / 2, 2.5 * max(h, w))]]  # over all four borders
    for dense in (compressed_rle, uncompressed_rle):
        segs.append(dense(rng.random((h, w)) < 0.5))
    for k in range(3, n):
        kind = k % 5
        if kind in (0, 1):  # seeds, some across a border
            cx, cy = rng.uniform(-8, w + 8), rng.uniform(-8, h + 8)
            segs.append([random_polygon(rng, cx, cy, rng.uniform(2, 25))])
        elif kind == 2:  # two parts, the second maybe sub-pixel
            cx, cy = rng.uniform(0, w), rng.uniform(0, h)
            segs.append(
                [random_polygon(rng, cx, cy, 12), random_polygon(rng, cx + 15, cy, rng.uniform(0.2, 6))]
            )
        else:
            m = rng.random((h, w)) < 0.01
            c0 = int(rng.integers(0, w - 3))
            m[int(rng.integers(0, h)) :, c0] = m[:, c0 + 1] = True
            m[: int(rng.integers(1, h)), c0 + 2] = True
            m[0, 0], m[-1, -1] = k % 4 == 0, k % 4 == 2
            segs.append(compressed_rle(m) if kind == 3 else uncompressed_rle(m))
    return segs


@pytest.mark.filterwarnings("ignore:__array__ implementation:DeprecationWarning")
def test_masks_equal_pycocotools_full_frame_masks(
    roundtrip, tmp_path, compressed_rle, uncompressed_rle, capsys
):
    """Each frame's mask is what pycocotools' full-frame ``annToMask`` gives, later drawn over earlier.

    Polygons (inside the image, across its borders, several parts) and RLEs, compressed and not.
    """
    dest = tmp_path / "rand" / "p000"
    shutil.copytree(roundtrip["bin"], dest)
    p = load_panicle(dest, require_right=False)
    h, w = p.calib.height, p.calib.width
    rng = np.random.default_rng(18)
    images, anns = [], []
    for k, fid in enumerate(p.frame_ids[:3]):
        images.append({"id": k, "file_name": f"{fid}.png", "width": w, "height": h})
        for seg in random_segmentations(rng, h, w, 60, compressed_rle, uncompressed_rle):
            anns.append({"id": len(anns) + 1, "image_id": k, "category_id": 1, "segmentation": seg})
    obj = {"images": images, "annotations": anns, "categories": [{"id": 1, "name": "seed"}]}
    (tmp_path / "rand.json").write_text(json.dumps(obj))
    res = import_coco(tmp_path / "rand.json", dest)
    assert res.n_instances == len(anns)
    api = COCO()
    api.dataset = json.loads((tmp_path / "rand.json").read_text())
    api.createIndex()
    capsys.readouterr()
    for k, fid in enumerate(p.frame_ids[:3]):
        want = np.zeros((h, w), dtype=np.uint16)
        for i, ann in enumerate(api.imgToAnns[k], start=1):
            want[api.annToMask(ann) > 0] = i
        got = cv2.imread(str(dest / "masks" / f"{fid}.png"), cv2.IMREAD_UNCHANGED)
        assert got.dtype == np.uint16
        np.testing.assert_array_equal(got, want)
        assert len(np.unique(want)) > 50  # most instances keep some pixels after the overlaps
    assert not load_panicle(dest, require_right=False).load_mask(p.frame_ids[3]).any()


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


# ------------------------------------------------------------------ box-only annotations


def box_only_coco(path, panicle, boxes: dict[str, list], polygons: dict[str, list] | None = None) -> dict:
    """A COCO file with a bbox and an empty ``segmentation`` per box (Roboflow's export), and polygons.

    ``boxes`` / ``polygons`` map frame ids to ``[x, y, width, height]`` boxes / flat polygons; per
    image the boxes come first.  Every other box has no ``segmentation`` key at all.
    """
    images, anns = [], []
    for k, fid in enumerate(panicle.frame_ids):
        images.append({"id": k, "file_name": f"{fid}.jpg", "width": panicle.calib.width})
        for box in boxes.get(fid, []):
            ann = {"id": len(anns) + 1, "image_id": k, "category_id": 1, "bbox": box, "area": box[2] * box[3]}
            if len(anns) % 2 == 0:
                ann["segmentation"] = []
            anns.append(ann)
        for poly in (polygons or {}).get(fid, []):
            anns.append({"id": len(anns) + 1, "image_id": k, "category_id": 1, "segmentation": [poly]})
    obj = {"images": images, "annotations": anns, "categories": [{"id": 1, "name": "seed"}]}
    path.write_text(json.dumps(obj))
    return obj


def test_box_only_file_is_refused_in_one_line(roundtrip, tmp_path, refused):
    """Boxes only: one line naming the file and how many, exit 2, nothing written."""
    dest = tmp_path / "boxes" / "p000"
    shutil.copytree(roundtrip["bin"], dest)
    p = load_panicle(dest, require_right=False)
    boxes = {fid: [[10.0 + 30 * j, 20.5, 18.0, 12.0] for j in range(4)] for fid in p.frame_ids[:3]}
    box_only_coco(tmp_path / "boxes.json", p, boxes)
    refused(
        ["import", "coco", str(tmp_path / "boxes.json"), "--dataset", str(dest)],
        f"{tmp_path / 'boxes.json'}: the file has boxes only: its 12 'seed' annotations have a 'bbox' "
        "and no 'segmentation'",
        dest / "masks",
    )
    assert sorted(q.name for q in dest.iterdir()) == ["calib.json", "left", "poses.json"]
    # polygons and boxes mixed: how many of them are boxes, and the first
    polys = {p.frame_ids[5]: [[50.0, 50.0, 70.0, 50.0, 60.0, 70.0]] * 3}
    box_only_coco(tmp_path / "mixed.json", p, {p.frame_ids[5]: [[1.0, 2.0, 3.0, 4.0]] * 2}, polys)
    refused(
        ["import", "coco", str(tmp_path / "mixed.json"), "--dataset", str(dest)],
        "2 of 5 'seed' annotations have boxes only: a 'bbox' and no 'segmentation' (first: annotations[0]); "
        "export instance masks (polygons or RLE), or give --boxes-as-ellipses",
        dest / "masks",
    )
    # neither a segmentation nor a box
    obj = box_only_coco(tmp_path / "none.json", p, boxes)
    del obj["annotations"][3]["bbox"]
    (tmp_path / "none.json").write_text(json.dumps(obj))
    refused(
        ["import", "coco", str(tmp_path / "none.json"), "--dataset", str(dest), "--boxes-as-ellipses"],
        "annotations[3] (id 4) has no 'segmentation' (missing or empty) and no 'bbox'",
        dest / "masks",
    )
    assert sorted(q.name for q in dest.iterdir()) == ["calib.json", "left", "poses.json"]


def test_boxes_as_ellipses_draws_the_inscribed_ellipse(roundtrip, tmp_path, capsys):
    """``--boxes-as-ellipses``: the pixel centres inside each box's inscribed ellipse, clipped to the image;
    the area is the ellipse's pi * a * b; polygons beside them are imported as before; the same bytes
    on a second import."""
    dest = tmp_path / "ellipses" / "p000"
    shutil.copytree(roundtrip["bin"], dest)
    p = load_panicle(dest, require_right=False)
    h, w = p.calib.height, p.calib.width
    fid = p.frame_ids[2]
    inside = [[30.3, 40.7, 80.0, 48.0], [200.25, 100.5, 41.5, 63.0]]
    across = [[w - 10.0, h - 6.0, 20.0, 12.0]]  # the bottom-right quarter is outside the image
    poly = [150.0, 10.0, 190.0, 10.0, 170.0, 30.0]
    box_only_coco(tmp_path / "boxes.json", p, {fid: inside + across}, {fid: [poly]})
    argv = ["import", "coco", str(tmp_path / "boxes.json"), "--dataset", str(dest), "--boxes-as-ellipses"]
    assert main(argv) == 0
    assert "4 'seed' instances, 3 of them ellipses inscribed in their boxes" in capsys.readouterr().out
    mask = cv2.imread(str(dest / "masks" / f"{fid}.png"), cv2.IMREAD_UNCHANGED)
    for k, (x, y, bw, bh) in enumerate(inside, start=1):
        rows, cols = np.nonzero(mask == k)
        r, c = rows + 0.5, cols + 0.5  # pixel centres
        assert r.min() >= y and r.max() <= y + bh and c.min() >= x and c.max() <= x + bw
        assert abs(len(rows) / (np.pi * bw / 2 * bh / 2) - 1) < 0.01, k
        assert abs(c.mean() - (x + bw / 2)) < 0.1 and abs(r.mean() - (y + bh / 2)) < 0.1
    # a quarter of the ellipse is left in the image, around its corner
    assert abs((mask == 3).sum() / (np.pi * 10 * 6 / 4) - 1) < 0.1 and mask[-1, -1] == 3
    assert (mask == 4).sum() > 100 and set(np.unique(mask)) == {0, 1, 2, 3, 4}
    first = (dest / "masks" / f"{fid}.png").read_bytes()
    assert main([*argv, "--replace"]) == 0
    assert (dest / "masks" / f"{fid}.png").read_bytes() == first


def test_malformed_compressed_rle_is_refused(roundtrip, source, tmp_path, write_coco, refused):
    """Compressed counts that stop short of the image (pycocotools would fill the rest from uninitialised
    memory) or hold characters outside COCO's alphabet: one line naming the annotation, nothing written."""
    dest = tmp_path / "bad" / "p000"
    shutil.copytree(roundtrip["bin"], dest)
    obj = write_coco(tmp_path / "a.json", load_panicle(source), style="rle")
    n = next(k for k, a in enumerate(obj["annotations"]) if isinstance(a["segmentation"]["counts"], str))
    for counts, match in (
        ("52", "compressed RLE counts do not sum to 240x320"),
        ("5 2", "compressed RLE counts hold characters outside COCO's"),
    ):
        obj["annotations"][n]["segmentation"]["counts"] = counts
        (tmp_path / "a.json").write_text(json.dumps({k: v for k, v in obj.items() if k != "_written"}))
        refused(
            ["import", "coco", str(tmp_path / "a.json"), "--dataset", str(dest), "--category", "seed"],
            f"annotations[{n}] (id {n + 1}, image {obj['images'][0]['file_name']!r}): {match}",
            dest / "masks",
        )
