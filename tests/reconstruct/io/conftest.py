"""What the importer tests (`test_colmap.py`, `test_coco.py`) share: spec writers, a panicle, its round trip.

Writers that follow the formats' specs, a source panicle, its round trip through both importers,
and a check of refused commands.

The COLMAP writers below follow COLMAP's documented model format (cameras /
images, text and binary: ``src/colmap/scene/reconstruction_io.cc``): world-to-
camera quaternion (w, x, y, z) with w >= 0 and translation, principal point
with the top-left pixel centre at (0.5, 0.5).  The COCO writer emits
compressed RLE (pycocotools), uncompressed RLE (column-major run lengths,
starting with a background run) and polygons (OpenCV contours).  The test
modules get the writers as fixtures of the same names.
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
from reconstruct.io import Calibration, load_panicle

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
        lines.append("12.5 7.25 -1 3.0 4.0 -1" if k % 2 else "")  # some images with keypoints, some without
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
        pts = [(12.5, 7.25, -1), (3.0, 4.0, -1)] if k % 2 else []
        buf += struct.pack("<Q", len(pts)) + b"".join(struct.pack("<ddq", *p) for p in pts)
    (folder / "images.bin").write_bytes(buf)
    (folder / "points3D.bin").write_bytes(struct.pack("<Q", 0))
    return folder


def write_colmap_pycolmap(
    folder: Path, width, height, model, params, images, *, fmt="bin", points=()
) -> Path:
    """The model written by pycolmap itself (COLMAP >= 3.12 layout: rigs and frames too).

    ``points``: ``[(xyz, rgb, [(image_id, keypoint xy), ...])]``; each observation adds a
    keypoint to its image.
    """
    import pycolmap

    folder.mkdir(parents=True, exist_ok=True)
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(
        pycolmap.Camera(model=model, width=width, height=height, params=list(params), camera_id=1)
    )
    keypoints: dict[int, list] = {iid: [] for iid, *_ in images}
    for k, (_, _, track) in enumerate(points):
        for iid, xy in track:
            keypoints[iid].append((np.asarray(xy, np.float64), k))
    for iid, q, t, name in images:
        w, x, y, z = q
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(np.array([x, y, z, w])), np.asarray(t, np.float64))
        image = pycolmap.Image(name=name, camera_id=1, image_id=iid)
        image.points2D = pycolmap.Point2DList([pycolmap.Point2D(xy) for xy, _ in keypoints[iid]])
        rec.add_image_with_trivial_frame(image, pose)
    for k, (xyz, rgb, track) in enumerate(points):
        tr = pycolmap.Track()
        for iid, _ in track:
            tr.add_element(iid, [j for _, j in keypoints[iid]].index(k))
        rec.add_point3D(np.asarray(xyz, np.float64), tr, np.asarray(rgb, np.uint8))
    (rec.write_binary if fmt == "bin" else rec.write_text)(str(folder))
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
    """Outer boundary polygons along the pixel edges (COCO: pixel (0, 0) spans [0, 1) x [0, 1)).

    Traced on a ``up``-times upsampled mask, so they lie within 0.5 / up px of the edges.
    """
    rows, cols = np.nonzero(m)
    r0, c0 = rows.min(), cols.min()
    crop = m[r0 : rows.max() + 1, c0 : cols.max() + 1].astype(np.uint8)
    big = np.pad(np.kron(crop, np.ones((up, up), np.uint8)), 1)
    contours, _ = cv2.findContours(big, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    offset = np.array([c0, r0], dtype=np.float64)
    return [((c.reshape(-1, 2) - 1 + 0.5) / up + offset).ravel().tolist() for c in contours if len(c) >= 3]


def write_coco(path: Path, panicle, *, style: str, skip_frames=(), omit_scores=False) -> dict:
    """COCO instances file of a panicle's masks + scores.

    Style "rle" (alternating compressed and uncompressed) or "poly" (polygons).  Instances in
    increasing id order per image; ``obj["_written"]`` maps frame id -> the original instance ids
    written, in order (not part of COCO).
    """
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


@pytest.fixture(name="colmap_entries", scope="session")
def colmap_entries_fixture():
    """:func:`colmap_entries`."""
    return colmap_entries


@pytest.fixture(name="write_colmap_text", scope="session")
def write_colmap_text_fixture():
    """:func:`write_colmap_text`."""
    return write_colmap_text


@pytest.fixture(name="write_colmap_binary", scope="session")
def write_colmap_binary_fixture():
    """:func:`write_colmap_binary`."""
    return write_colmap_binary


@pytest.fixture(name="write_colmap_pycolmap", scope="session")
def write_colmap_pycolmap_fixture():
    """:func:`write_colmap_pycolmap`."""
    return write_colmap_pycolmap


@pytest.fixture(name="compressed_rle", scope="session")
def compressed_rle_fixture():
    """:func:`compressed_rle`."""
    return compressed_rle


@pytest.fixture(name="uncompressed_rle", scope="session")
def uncompressed_rle_fixture():
    """:func:`uncompressed_rle`."""
    return uncompressed_rle


@pytest.fixture(name="write_coco", scope="session")
def write_coco_fixture():
    """:func:`write_coco`."""
    return write_coco


# ------------------------------------------------------------------ fixtures


@pytest.fixture(scope="session")
def source(tiny_dataset, tmp_path_factory) -> Path:
    """A copy of tiny p000 whose scores are varied (the synthetic ones are all 1.0).

    So that their round trip means something.
    """
    src = tmp_path_factory.mktemp("src") / "data" / "p000"
    shutil.copytree(tiny_dataset / "p000", src)
    rng = np.random.default_rng(9)
    for f in sorted((src / "scores").glob("*.json")):
        sc = json.loads(f.read_text())
        f.write_text(json.dumps({k: round(float(rng.uniform(0.3, 1.0)), 6) for k in sc}))
    return src


@pytest.fixture(scope="session")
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


@pytest.fixture()
def refused(capsys):
    """``refused(argv, match, gone)``: check that ``panicle ARGV`` is refused cleanly.

    It exits with 2 and one line on stderr holding ``match``, and leaves no ``gone`` behind.
    """

    def check(argv, match: str, gone: Path) -> None:
        capsys.readouterr()
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err, err
        assert match in err, err
        assert not gone.exists(), f"{gone} left behind"

    return check
