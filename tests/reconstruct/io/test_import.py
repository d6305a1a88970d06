"""`panicle import colmap` / `panicle import coco`: round trips through writers that follow the formats'
specs.

The COLMAP writers below follow COLMAP's documented model format (cameras /
images, text and binary: ``src/colmap/scene/reconstruction_io.cc``): world-to-
camera quaternion (w, x, y, z) with w >= 0 and translation, principal point
with the top-left pixel centre at (0.5, 0.5).  The COCO writer emits
compressed RLE (pycocotools), uncompressed RLE (column-major run lengths,
starting with a background run) and polygons (OpenCV contours).
"""

from __future__ import annotations

import json
import shutil
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest
from pycocotools import mask as mask_utils

from bench.cli import main
from reconstruct import camera as cam
from reconstruct.check import DatasetError
from reconstruct.io import Calibration, load_panicle, read_calib, read_poses, write_ply

# ------------------------------------------------------------------ writers (the tests' oracles)


def rotation_to_qvec(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method)."""
    m = np.asarray(R, dtype=np.float64)
    tr = np.trace(m)
    if tr > 0:
        s = 2.0 * np.sqrt(1.0 + tr)
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def colmap_entries(calib: Calibration, frame_ids, poses, *, ext=".png", model="PINHOLE"):
    """(camera params in COLMAP's convention, [(image_id, qvec, tvec, name)]) from dataset calib + poses."""
    K = calib.K_left
    if model == "SIMPLE_PINHOLE":
        params = [K[0, 0], K[0, 2] + 0.5, K[1, 2] + 0.5]
    elif model == "PINHOLE":
        params = [K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5]
    else:  # a distortion model, parameters made up: the importer must refuse it
        params = [K[0, 0], K[0, 2] + 0.5, K[1, 2] + 0.5, 0.01]
    images = []
    for k, (fid, T) in enumerate(zip(frame_ids, poses)):
        T_cw = cam.invert(np.asarray(T))
        images.append((k + 1, rotation_to_qvec(T_cw[:3, :3]), T_cw[:3, 3], f"{fid}{ext}"))
    return params, images


def write_colmap_text(folder: Path, width, height, model, params, images) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "cameras.txt").write_text(
        "# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
        f"1 {model} {width} {height} " + " ".join(repr(float(p)) for p in params) + "\n"
    )
    lines = [
        "# Image list with two lines of data per image:",
        "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
        "#   POINTS2D[] as (X, Y, POINT3D_ID)",
    ]
    for k, (iid, q, t, name) in enumerate(images):
        lines.append(
            " ".join([str(iid), *(repr(float(v)) for v in q), *(repr(float(v)) for v in t), "1", name])
        )
        lines.append("12.5 7.25 -1 3.0 4.0 17" if k % 2 else "")  # some images with keypoints, some without
    (folder / "images.txt").write_text("\n".join(lines) + "\n")
    (folder / "points3D.txt").write_text("# 3D point list\n")
    return folder


COLMAP_MODEL_IDS = {"SIMPLE_PINHOLE": 0, "PINHOLE": 1, "SIMPLE_RADIAL": 2}


def write_colmap_binary(folder: Path, width, height, model, params, images) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    buf = struct.pack("<Q", 1) + struct.pack("<iiQQ", 1, COLMAP_MODEL_IDS[model], width, height)
    buf += struct.pack(f"<{len(params)}d", *params)
    (folder / "cameras.bin").write_bytes(buf)
    buf = struct.pack("<Q", len(images))
    for k, (iid, q, t, name) in enumerate(images):
        buf += struct.pack("<idddddddi", iid, *q, *t, 1) + name.encode() + b"\x00"
        pts = [(12.5, 7.25, -1), (3.0, 4.0, 17)] if k % 2 else []
        buf += struct.pack("<Q", len(pts)) + b"".join(struct.pack("<ddq", *p) for p in pts)
    (folder / "images.bin").write_bytes(buf)
    (folder / "points3D.bin").write_bytes(struct.pack("<Q", 0))
    return folder


def uncompressed_rle(m: np.ndarray) -> dict:
    """COCO uncompressed RLE: run lengths of the column-major flattened mask, background run first."""
    flat = np.asarray(m, dtype=np.uint8).ravel(order="F")
    change = np.flatnonzero(np.diff(flat)) + 1
    bounds = np.concatenate([[0], change, [flat.size]])
    counts = np.diff(bounds).tolist()
    if flat[0] == 1:
        counts = [0] + counts
    return {"size": list(m.shape), "counts": counts}


def compressed_rle(m: np.ndarray) -> dict:
    rle = mask_utils.encode(np.asfortranarray(m.astype(np.uint8)))
    return {"size": rle["size"], "counts": rle["counts"].decode("ascii")}


def polygons(m: np.ndarray, up: int = 4) -> list[list[float]]:
    """Outer boundary polygons along the pixel edges (COCO: pixel (0, 0) spans [0, 1) x [0, 1)),
    traced on a ``up``-times upsampled mask, so they lie within 0.5 / up px of the edges."""
    rows, cols = np.nonzero(m)
    r0, c0 = rows.min(), cols.min()
    crop = m[r0 : rows.max() + 1, c0 : cols.max() + 1].astype(np.uint8)
    big = np.pad(np.kron(crop, np.ones((up, up), np.uint8)), 1)
    contours, _ = cv2.findContours(big, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    offset = np.array([c0, r0], dtype=np.float64)
    return [((c.reshape(-1, 2) - 1 + 0.5) / up + offset).ravel().tolist() for c in contours if len(c) >= 3]


def write_coco(path: Path, panicle, *, style: str, skip_frames=(), omit_scores=False) -> dict:
    """COCO instances file of a panicle's masks + scores; style "rle" (alternating compressed and
    uncompressed) or "poly" (polygons).  Instances in increasing id order per image; ``obj["_written"]``
    maps frame id -> the original instance ids written, in order (not part of COCO)."""
    images, anns, written = [], [], {}
    for k, fid in enumerate(panicle.frame_ids):
        if fid in skip_frames:
            continue
        images.append(
            {
                "id": 100 + k,
                "file_name": f"frames/{fid}.jpg",
                "width": panicle.calib.width,
                "height": panicle.calib.height,
            }
        )
        mask, scores = panicle.load_mask(fid), panicle.load_scores(fid)
        for j, iid in enumerate(i for i in np.unique(mask) if i):
            m = mask == iid
            if style == "poly":
                seg = polygons(m)
                if not seg:
                    continue
            else:
                seg = compressed_rle(m) if j % 2 else uncompressed_rle(m)
            ann = {
                "id": len(anns) + 1,
                "image_id": 100 + k,
                "category_id": 7,
                "segmentation": seg,
                "iscrowd": 0,
                "area": int(m.sum()),
            }
            if not omit_scores:
                ann["score"] = scores[int(iid)]
            anns.append(ann)
            written.setdefault(fid, []).append(int(iid))
    obj = {
        "images": images,
        "annotations": anns,
        "categories": [{"id": 3, "name": "panicle"}, {"id": 7, "name": "seed"}],
    }
    path.write_text(json.dumps(obj))
    return dict(obj, _written=written)


# ------------------------------------------------------------------ fixtures


@pytest.fixture(scope="module")
def source(tiny_dataset, tmp_path_factory) -> Path:
    """A copy of tiny p000 whose scores are varied (the synthetic ones are all 1.0), so that their round
    trip means something."""
    src = tmp_path_factory.mktemp("src") / "data" / "p000"
    shutil.copytree(tiny_dataset / "p000", src)
    rng = np.random.default_rng(9)
    for f in sorted((src / "scores").glob("*.json")):
        sc = json.loads(f.read_text())
        f.write_text(json.dumps({k: round(float(rng.uniform(0.3, 1.0)), 6) for k in sc}))
    return src


@pytest.fixture(scope="module")
def roundtrip(source, tmp_path_factory) -> dict:
    """COLMAP text + binary models of ``source`` imported, and the text one given the COCO (RLE) masks."""
    base = tmp_path_factory.mktemp("rt")
    p = load_panicle(source)
    params, images = colmap_entries(p.calib, p.frame_ids, p.poses)
    w, h = p.calib.width, p.calib.height
    txt = write_colmap_text(base / "colmap_txt" / "sparse" / "0", w, h, "PINHOLE", params, images)
    binm = write_colmap_binary(base / "colmap_bin" / "sparse" / "0", w, h, "PINHOLE", params, images)
    out = {"base": base, "source": source}
    for key, model in (("txt", txt), ("bin", binm)):
        dest = base / f"imported_{key}" / "p000"
        assert main(["import", "colmap", str(model), str(source / "left"), "--out", str(dest)]) == 0
        out[key] = dest
    coco = base / "seeds_rle.json"
    write_coco(coco, p, style="rle")
    assert main(["import", "coco", str(coco), "--dataset", str(out["txt"]), "--category", "seed"]) == 0
    return out


# ------------------------------------------------------------------ COLMAP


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


def test_jpeg_images_become_png(source, tmp_path):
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
def test_closed_form_convention(tmp_path, fmt, model):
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


# ------------------------------------------------------------------ COCO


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


def test_coco_polygons_default_score_and_empty_frames(source, roundtrip, tmp_path):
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
    """A cloud back-projected from GT depth (true poses) scores identically on the original and the
    imported panicle."""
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


# ------------------------------------------------------------------ monocular calibration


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


@pytest.mark.parametrize("extra", [[], ["--disparity-dir", "DISP"]])
def test_reconstruct_refuses_monocular(roundtrip, tmp_path, capsys, extra):
    extra = [str(tmp_path) if a == "DISP" else a for a in extra]
    capsys.readouterr()
    code = main(
        ["reconstruct", str(roundtrip["bin"].parent), "--out", str(tmp_path / "run"), "--no-score", *extra]
    )
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err
    assert "monocular calibration" in err and "panicle score" in err


# ------------------------------------------------------------------ bad input


def _bad(capsys, argv, match: str, gone: Path) -> None:
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err, err
    assert match in err, err
    assert not gone.exists(), f"{gone} left behind"


def _tiny_model(tmp_path: Path, source: Path, model="PINHOLE", fmt="txt", n=2) -> Path:
    p = load_panicle(source)
    params, images = colmap_entries(p.calib, p.frame_ids[:n], p.poses[:n], model=model)
    writer = write_colmap_text if fmt == "txt" else write_colmap_binary
    return writer(tmp_path / f"model_{model}_{fmt}", p.calib.width, p.calib.height, model, params, images)


@pytest.mark.parametrize("fmt", ["txt", "bin"])
def test_radial_camera_model_refused(source, tmp_path, capsys, fmt):
    model = _tiny_model(tmp_path, source, model="SIMPLE_RADIAL", fmt=fmt)
    _bad(
        capsys,
        ["import", "colmap", str(model), str(source / "left"), "--out", str(tmp_path / "new" / "p")],
        "SIMPLE_RADIAL",
        tmp_path / "new",
    )
    _bad(
        capsys,
        ["import", "colmap", str(model), str(source / "left"), "--out", str(tmp_path / "new" / "p")],
        "colmap image_undistorter",
        tmp_path / "new",
    )


def test_unknown_camera_model(source, tmp_path, capsys):
    model = _tiny_model(tmp_path, source)
    text = (model / "cameras.txt").read_text().replace(" PINHOLE ", " FANCY_LENS ")
    (model / "cameras.txt").write_text(text)
    _bad(
        capsys,
        ["import", "colmap", str(model), str(source / "left"), "--out", str(tmp_path / "new" / "p")],
        "unknown camera model 'FANCY_LENS'",
        tmp_path / "new",
    )


def test_image_names_matching_no_file(source, tmp_path, capsys):
    model = _tiny_model(tmp_path, source)
    text = (model / "images.txt").read_text().replace("001.png", "IMG_0001.JPG")
    (model / "images.txt").write_text(text)
    _bad(
        capsys,
        ["import", "colmap", str(model), str(source / "left"), "--out", str(tmp_path / "new" / "p")],
        "IMG_0001.JPG",
        tmp_path / "new",
    )


@pytest.mark.parametrize("cut", [5, -3, "model_id", "trailing"])
def test_corrupt_cameras_bin(source, tmp_path, capsys, cut):
    model = _tiny_model(tmp_path, source, fmt="bin")
    raw = (model / "cameras.bin").read_bytes()
    if cut == "model_id":
        raw = raw[:12] + struct.pack("<i", 99) + raw[16:]
    elif cut == "trailing":
        raw = raw + b"\x01\x02"
    else:
        raw = raw[:cut]
    (model / "cameras.bin").write_bytes(raw)
    _bad(
        capsys,
        ["import", "colmap", str(model), str(source / "left"), "--out", str(tmp_path / "new" / "p")],
        "corrupt COLMAP binary file",
        tmp_path / "new",
    )


def test_failure_while_writing_leaves_nothing(source, tmp_path, capsys):
    """A corrupt second image is found only while copying: the half-built folder must go."""
    imgs = tmp_path / "imgs"
    shutil.copytree(source / "left", imgs)
    (imgs / "001.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 8 + b"garbage")
    model = _tiny_model(tmp_path, source, n=3)
    ds = tmp_path / "ds"
    ds.mkdir()
    _bad(capsys, ["import", "colmap", str(model), str(imgs), "--out", str(ds / "p")], "001.png", ds / "p")
    assert list(ds.iterdir()) == []


def test_existing_output_refused(source, tmp_path, capsys):
    model = _tiny_model(tmp_path, source)
    (tmp_path / "ds" / "p").mkdir(parents=True)
    capsys.readouterr()
    assert (
        main(["import", "colmap", str(model), str(source / "left"), "--out", str(tmp_path / "ds" / "p")]) == 2
    )
    assert "already exists" in capsys.readouterr().err


def test_coco_image_matching_no_frame(roundtrip, source, tmp_path, capsys):
    dest = tmp_path / "c" / "p000"
    shutil.copytree(roundtrip["bin"], dest)
    obj = write_coco(tmp_path / "a.json", load_panicle(source), style="rle")
    obj["images"][2]["file_name"] = "frames/IMG_9999.jpg"
    (tmp_path / "a.json").write_text(json.dumps(obj))
    _bad(
        capsys,
        ["import", "coco", str(tmp_path / "a.json"), "--dataset", str(dest), "--category", "seed"],
        "IMG_9999.jpg",
        dest / "masks",
    )
    assert sorted(q.name for q in dest.iterdir()) == ["calib.json", "left", "poses.json"]
    # several categories and none chosen: one line listing them
    _bad(
        capsys,
        ["import", "coco", str(tmp_path / "a.json"), "--dataset", str(dest)],
        "seed (7)",
        dest / "masks",
    )


def test_coco_refuses_to_overwrite_masks_without_replace(roundtrip, tmp_path, capsys):
    coco = roundtrip["base"] / "seeds_rle.json"
    capsys.readouterr()
    assert main(["import", "coco", str(coco), "--dataset", str(roundtrip["txt"]), "--category", "seed"]) == 2
    assert "--replace" in capsys.readouterr().err
