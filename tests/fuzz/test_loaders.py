"""Fuzzing every loader and parser (hypothesis): a valid result or one line of bad input, nothing else.

Property, for each reader: on any bytes, and on valid files mutated (truncated, bytes flipped, JSON
values swapped for others), it either returns a result or raises :class:`InputError` (a
``DatasetError``, ``CloudError``, ...) whose message is one line; never another exception, never a
write outside its output.  The command line is fuzzed too: any mix of real options and odd values
returns an exit code (0, 1, 2) instead of raising.

Profiles (``HYPOTHESIS_PROFILE``): ``ci`` (the default, run by ``make test``: about 5,000 inputs in
all, well under two minutes on 2 cores) and ``nightly`` (ten times as many).  Example databases are
off, so a run depends on its seed only (``--hypothesis-seed``).
"""

from __future__ import annotations

import io
import json
import os
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from reconstruct.check import InputError, check_inside, name_problem  # noqa: E402

settings.register_profile(
    "ci", max_examples=500, deadline=None, database=None, derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)  # fmt: skip
settings.register_profile(
    "nightly", max_examples=4000, deadline=None, database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)  # fmt: skip
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**63) | st.floats() | st.text(max_size=12),
    lambda children: (
        st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=8), children, max_size=5)
    ),
    max_leaves=20,
)
"""Any JSON value (NaN and infinities included, as Python's json writes them)."""


def _one_line_error(fn, *args, **kwargs):
    """Call ``fn``; an InputError must be one non-empty line.  Returns the result or None."""
    try:
        return fn(*args, **kwargs)
    except InputError as exc:
        text = str(exc)
        assert text and "\n" not in text.strip(), repr(text)
        return None


@st.composite
def mutated_json(draw, value):
    """``value`` (a JSON document) with one to three leaves or branches replaced by any JSON value."""
    doc = json.loads(json.dumps(value))
    for _ in range(draw(st.integers(1, 3))):
        node, key = None, None
        cur = doc
        while isinstance(cur, (dict, list)) and cur and draw(st.booleans()):
            keys = list(cur) if isinstance(cur, dict) else list(range(len(cur)))
            key = draw(st.sampled_from(keys))
            node, cur = cur, cur[key]
        if node is None:
            doc = draw(JSON)
        elif draw(st.integers(0, 4)) == 0 and isinstance(node, dict):
            del node[key]
        else:
            node[key] = draw(JSON)
    return doc


@st.composite
def mutated_bytes(draw, data: bytes):
    """``data`` truncated, with bytes flipped or inserted, or replaced by random bytes."""
    kind = draw(st.sampled_from(["truncate", "flip", "insert", "random"]))
    if kind == "random":
        return draw(st.binary(max_size=400))
    out = bytearray(data)
    if kind == "truncate":
        return bytes(out[: draw(st.integers(0, max(0, len(out) - 1)))])
    for _ in range(draw(st.integers(1, 6))):
        pos = draw(st.integers(0, max(0, len(out) - 1)))
        if kind == "flip" and out:
            out[pos] ^= draw(st.integers(1, 255))
        else:
            out[pos:pos] = draw(st.binary(min_size=1, max_size=8))
    return bytes(out)


# ---------------------------------------------------------------- a minimal valid panicle


def _png(h: int, w: int) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", np.full((h, w, 3), 90, np.uint8))
    assert ok
    return buf.tobytes()


CALIB = {
    "width": 32,
    "height": 24,
    "K_left": [[30.0, 0, 15.5], [0, 30.0, 11.5], [0, 0, 1]],
    "K_right": [[30.0, 0, 15.5], [0, 30.0, 11.5], [0, 0, 1]],
    "T_left_right": [[1, 0, 0, 0.05], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
}
POSES = {
    "frames": [
        {"id": "000", "T_world_cam": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, -0.3], [0, 0, 0, 1]]},
        {"id": "001", "T_world_cam": [[1, 0, 0, 0.05], [0, 1, 0, 0], [0, 0, 1, -0.3], [0, 0, 0, 1]]},
    ]
}


@pytest.fixture(scope="module")
def mini(tmp_path_factory) -> Path:
    """A valid two-frame panicle ``data/p000`` of 32x24 images (left, right)."""
    root = tmp_path_factory.mktemp("mini") / "data" / "p000"
    for sub in ("left", "right"):
        (root / sub).mkdir(parents=True)
        for fid in ("000", "001"):
            (root / sub / f"{fid}.png").write_bytes(_png(24, 32))
    (root / "calib.json").write_text(json.dumps(CALIB))
    (root / "poses.json").write_text(json.dumps(POSES))
    return root


# ---------------------------------------------------------------- the properties


@given(st.data())
def test_calib_json(tmp_path, data):
    from reconstruct.io.formats import read_calib

    doc = data.draw(mutated_json(CALIB) | JSON)
    path = tmp_path / "calib.json"
    path.write_text(json.dumps(doc))
    _one_line_error(read_calib, path)


@given(st.data())
def test_poses_json(tmp_path, data):
    from reconstruct.io.formats import read_poses

    doc = data.draw(mutated_json(POSES) | JSON)
    path = tmp_path / "poses.json"
    path.write_text(json.dumps(doc))
    frames = _one_line_error(read_poses, path)
    if frames is not None:
        assert all(name_problem(f.id) is None for f in frames)


@given(st.binary(max_size=300) | st.text(max_size=200).map(str.encode))
def test_panicle_table(mini, data):
    from reconstruct.io import load_dataset

    table = mini.parent / "panicles.csv"
    table.write_bytes(b"panicle_id,variety\n" + data if len(data) % 2 else data)
    ds = _one_line_error(load_dataset, mini.parent)
    if ds is not None:
        assert all(name_problem(p) is None for p in ds.panicle_ids)
        assert all((mini.parent / p).is_dir() for p in ds.panicle_ids)


@given(st.data())
def test_panicle_folder(mini, data):
    """The whole folder's validation, with one of its files mutated."""
    from reconstruct.io import load_panicle

    name = data.draw(st.sampled_from(["calib.json", "poses.json", "left/000.png", "right/001.png"]))
    path = mini / name
    original = path.read_bytes()
    try:
        path.write_bytes(data.draw(mutated_bytes(original)))
        p = _one_line_error(load_panicle, mini)
        if p is not None:
            _one_line_error(p.load_left, "000")
    finally:
        path.write_bytes(original)


@given(st.data())
def test_png(tmp_path, data):
    from reconstruct.io.formats import read_image, read_mask

    path = tmp_path / "x.png"
    path.write_bytes(data.draw(mutated_bytes(_png(6, 9))))
    _one_line_error(read_image, path)
    _one_line_error(read_mask, path)


def _clouds() -> dict[str, bytes]:
    """One small valid cloud file of each format, as bytes."""
    import tempfile

    from reconstruct.io import write_ply

    rng = np.random.default_rng(0)
    pts, col, fr = rng.normal(0, 1, (5, 3)), rng.integers(0, 255, (5, 3), dtype=np.uint8), np.arange(5)
    out = {}
    with tempfile.TemporaryDirectory() as d:
        write_ply(Path(d) / "a.ply", pts, col, fr)
        out[".ply"] = (Path(d) / "a.ply").read_bytes()
    buf = io.BytesIO()
    np.savez(buf, points=pts, colors=col, frame=fr)
    out[".npz"] = buf.getvalue()
    head = "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 1\n"
    head += "WIDTH 5\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 5\nDATA ascii\n"
    rows = "".join(f"{x:.3f} {y:.3f} {z:.3f} {(int(r) << 16) | (int(g) << 8) | int(b)}\n"
                   for (x, y, z), (r, g, b) in zip(pts, col))  # fmt: skip
    out[".pcd"] = (head + rows).encode()
    return out


CLOUDS = _clouds()


@given(st.sampled_from(sorted(CLOUDS)), st.data())
def test_cloud_files(tmp_path, suffix, data):
    from reconstruct.io import read_cloud

    path = tmp_path / f"c{suffix}"
    path.write_bytes(data.draw(mutated_bytes(CLOUDS[suffix])))
    cloud = _one_line_error(read_cloud, path, allow_empty=True)
    if cloud is not None:
        assert np.isfinite(cloud.points).all() and cloud.points.shape[1:] == (3,)


COLMAP_TEXT = {
    "cameras.txt": "# Camera list\n1 PINHOLE 32 24 30 30 15.5 11.5\n",
    "images.txt": "# Image list\n1 1 0 0 0 0 0 0.3 1 000.png\n10 12 -1\n"
    "2 1 0 0 0 -0.05 0 0.3 1 001.png\n11 12 -1\n",
    "points3D.txt": "# 3D point list\n",
}


@given(st.sampled_from(sorted(COLMAP_TEXT)), st.data())
def test_colmap_text_model(tmp_path, name, data):
    from reconstruct.io.colmap_model import read_colmap_model

    for n, text in COLMAP_TEXT.items():
        body = text.encode()
        (tmp_path / n).write_bytes(data.draw(mutated_bytes(body)) if n == name else body)
    model = _one_line_error(read_colmap_model, tmp_path)
    if model is not None:
        assert all(np.isfinite(im.R).all() and np.isfinite(im.t).all() for im in model.images)


def _coco() -> dict:
    return {
        "images": [{"id": 1, "file_name": "000.png", "width": 32, "height": 24}],
        "annotations": [
            {
                "id": 1,
                "image_id": 1,
                "category_id": 1,
                "segmentation": [[4, 4, 10, 4, 10, 10, 4, 10]],
                "bbox": [4, 4, 6, 6],
                "score": 0.9,
            },
        ],  # fmt: skip
        "categories": [{"id": 1, "name": "seed"}],
    }


@given(st.data())
def test_coco_annotations(mini, tmp_path_factory, data):
    from reconstruct.io.coco import import_coco

    path = tmp_path_factory.mktemp("coco") / "instances.json"
    path.write_text(json.dumps(data.draw(mutated_json(_coco()))))
    before = sorted(p.relative_to(mini.parent) for p in mini.parent.rglob("*"))
    result = _one_line_error(import_coco, path, mini, replace=True)
    after = sorted(p.relative_to(mini.parent) for p in mini.parent.rglob("*"))
    if result is None:  # refused: nothing was written
        assert set(after) <= set(before) | {Path("p000/masks"), Path("p000/scores")} or after == before


@given(st.data())
def test_gate_baseline(tmp_path, data):
    from bench.gate.check import load_baseline

    good = json.loads((Path(__file__).parents[2] / "bench" / "baselines" / "tiny.json").read_text())
    small = {
        "format": good["format"],
        "check": good["check"],
        "figures": dict(list(good["figures"].items())[:2]),
    }
    path = tmp_path / "b.json"
    path.write_text(json.dumps(data.draw(mutated_json(small) | JSON)))
    b = _one_line_error(load_baseline, path)
    if b is not None:
        for ms in b["figures"].values():
            assert all(np.isfinite(f["tolerance"]) and f["tolerance"] >= 0 for f in ms.values())


@given(st.text(max_size=40))
def test_names(text):
    problem = name_problem(text)
    if problem is None:
        assert "/" not in text and "\\" not in text and ".." not in text and text.isprintable()
        check_inside(Path("/r") / text, Path("/r"), what="x")


OPTIONS = [
    "--smooth", "--jobs", "--k", "--point-size", "--score-seed", "--trials", "--scales", "--seed",
    "--renderer", "--sampler", "--patch-radius", "--min-distance", "--panicle", "--no-lovo",
]  # fmt: skip
VALUES = st.sampled_from(
    ["0", "-1", "1", "2.5", "nan", "inf", "-inf", "1e308", "abc", "", "0,1", "splat", "../x"]
)


@given(
    st.sampled_from(["noise", "reconstruct", "ablate"]),
    st.lists(st.tuples(st.sampled_from(OPTIONS), VALUES), max_size=4),
)
def test_command_line(tmp_path, command, opts):
    """Any option mix on a missing dataset: an exit code, no exception, nothing written."""
    from bench.cli import main

    argv = [command, str(tmp_path / "missing"), "--out", str(tmp_path / "run")]
    for o, v in opts:
        argv += [o] if o == "--no-lovo" else [o, v]
    assert main(argv) in (0, 1, 2)
    assert not (tmp_path / "run").exists()


def test_crc_of_a_png_chunk_is_what_libpng_checks():
    """The chunk walk of the PNG check agrees with zlib's CRC on a valid file (a control for the fuzz)."""
    from reconstruct.io.formats import png_problem

    data = _png(5, 7)
    assert png_problem(data) is None
    n = struct.unpack(">I", data[8:12])[0]
    assert zlib.crc32(data[12 : 16 + n]) == struct.unpack(">I", data[16 + n : 20 + n])[0]
