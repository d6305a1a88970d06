"""Cloud files (`reconstruct.io.cloud`): the one PLY writer read back by `read_cloud` in both encodings,
PLY / NPZ / PCD reading, the seed-sites file, and one-line errors that name the file."""

from __future__ import annotations

import os

import numpy as np
import open3d as o3d
import pytest

from reconstruct.io import CloudError, read_cloud, write_ply, write_seed_sites_ply


@pytest.mark.parametrize("ascii", [False, True])
def test_write_ply_round_trip(tmp_path, ascii):
    rng = np.random.default_rng(4)
    pts = rng.normal(size=(50, 3)).astype(np.float32)
    cols = rng.integers(0, 256, (50, 3), dtype=np.uint8)
    frame = rng.integers(0, 40, 50)
    path = write_ply(tmp_path / "c.ply", pts, cols, frame, ascii=ascii, comment="a test cloud")
    head = path.read_bytes()[:80].decode("ascii", errors="replace")
    assert ("format ascii 1.0" in head) == ascii and "comment a test cloud\n" in head
    c = read_cloud(path)
    np.testing.assert_array_equal(c.points.astype(np.float32), pts)  # %.9g round-trips float32
    np.testing.assert_array_equal(c.colors, cols)
    np.testing.assert_array_equal(c.frame, frame)


@pytest.mark.parametrize("ascii", [False, True])
def test_write_ply_without_colours(tmp_path, ascii):
    pts = np.arange(12, dtype=np.float64).reshape(4, 3) / 7
    with pytest.raises(CloudError, match="no colours"):
        write_ply(tmp_path / "c.ply", pts, ascii=ascii)
    path = write_ply(tmp_path / "c.ply", pts, ascii=ascii, require_colors=False)
    assert b"red" not in path.read_bytes()[:200]
    with pytest.raises(CloudError, match="no colours"):
        read_cloud(path)
    got = read_cloud(path, require_colors=False).points
    np.testing.assert_array_equal(got.astype(np.float32), pts.astype(np.float32))


def test_ply_roundtrip_binary(tmp_path):
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(100, 3))
    cols = rng.integers(0, 256, (100, 3), dtype=np.uint8)
    frame = rng.integers(0, 85, 100)
    write_ply(tmp_path / "c.ply", pts, cols, frame)
    c = read_cloud(tmp_path / "c.ply")
    assert (
        np.allclose(c.points, pts, atol=1e-6)
        and np.array_equal(c.colors, cols)
        and np.array_equal(c.frame, frame)
    )
    write_ply(tmp_path / "d.ply", pts, cols)
    assert read_cloud(tmp_path / "d.ply").frame is None
    write_ply(
        tmp_path / "e.ply", np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8), np.zeros(0, np.int32)
    )
    e = read_cloud(tmp_path / "e.ply", allow_empty=True)
    assert e.points.shape == (0, 3) and e.frame.shape == (0,)
    with pytest.raises(CloudError, match="no points"):
        read_cloud(tmp_path / "e.ply")
    assert not list(tmp_path.glob(".*tmp*"))  # atomic: no temporary left behind


def test_ply_ascii_and_big_endian(tmp_path):
    ascii_ply = (
        "ply\nformat ascii 1.0\ncomment made by hand\nelement vertex 2\nproperty float x\nproperty float y\n"
        "property float z\nproperty float nx\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n"
        "property int frame\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n"
        "0.1 0.2 0.3 0 10 20 30 4\n-1 -2 -3 0 255 0 1 7\n"
    )
    (tmp_path / "a.ply").write_text(ascii_ply)
    c = read_cloud(tmp_path / "a.ply")
    assert np.allclose(c.points, [[0.1, 0.2, 0.3], [-1, -2, -3]])
    assert c.colors.tolist() == [[10, 20, 30], [255, 0, 1]] and c.frame.tolist() == [4, 7]
    dt = np.dtype([("x", ">f8"), ("y", ">f8"), ("z", ">f8"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    arr = np.array([(1.5, 2.5, 3.5, 1, 2, 3)], dtype=dt)
    head = "ply\nformat binary_big_endian 1.0\nelement vertex 1\n"
    head += "property double x\nproperty double y\nproperty double z\n"
    head += "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    (tmp_path / "b.ply").write_bytes(head.encode() + arr.tobytes())
    c = read_cloud(tmp_path / "b.ply")
    assert c.points.tolist() == [[1.5, 2.5, 3.5]] and c.colors.tolist() == [[1, 2, 3]]


def test_npz_and_pcd(tmp_path):
    pts = np.random.default_rng(2).normal(size=(50, 3))
    cols = np.random.default_rng(3).integers(0, 256, (50, 3), dtype=np.uint8)
    np.savez(tmp_path / "c.npz", points=pts, colors=cols, frame=np.arange(50))
    c = read_cloud(tmp_path / "c.npz")
    assert np.array_equal(c.points, pts) and np.array_equal(c.frame, np.arange(50))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pcd.colors = o3d.utility.Vector3dVector(cols / 255.0)
    o3d.io.write_point_cloud(str(tmp_path / "c.pcd"), pcd)
    c = read_cloud(tmp_path / "c.pcd")
    assert np.allclose(c.points, pts, atol=1e-6) and np.array_equal(c.colors, cols) and c.frame is None


def test_cloud_errors_name_the_file(tmp_path):
    good = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
    rgb = "property uchar red\nproperty uchar green\nproperty uchar blue\n"
    truncated = "ply\nformat binary_little_endian 1.0\nelement vertex 9\n"
    truncated += "property float x\nproperty float y\nproperty float z\nend_header\n\x00\x00"
    cases = {
        "missing.ply": (None, "file not found"),
        "nocolor.ply": (good + "end_header\n1 2 3\n", "no colours"),
        "nan.ply": (good + rgb + "end_header\nnan 2 3 1 1 1\n", "NaN"),
        "empty.ply": (good.replace("vertex 1", "vertex 0") + "end_header\n", "no points"),
        "trunc.ply": (truncated, "truncated"),
        "junk.ply": ("hello", "not a PLY"),
        "c.xyz": ("1 2 3", "unknown cloud format"),
        "bad.npz": ("not a zip", "corrupt NPZ"),
        "bad.pcd": ("garbage", "corrupt PCD"),
    }  # fmt: skip
    for name, (text, msg) in cases.items():
        path = tmp_path / name
        if text is not None:
            path.write_text(text)
        with pytest.raises(CloudError, match=msg) as err:
            read_cloud(path)
        assert str(path) in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(ValueError, match="no colours"):
        write_ply(tmp_path / "x.ply", np.zeros((2, 3)), None)


def test_frame_property_is_one_index_per_point(tmp_path):
    pts, cols = np.zeros((3, 3)), np.zeros((3, 3), np.uint8)
    path = tmp_path / "x.ply"
    with pytest.raises(
        CloudError, match=r"x\.ply: frame must be \(n,\) = \(3,\) integers; got shape \(3,\), dtype float64"
    ):
        write_ply(path, pts, cols, np.zeros(3))
    with pytest.raises(
        CloudError, match=r"x\.ply: frame must be \(n,\) = \(3,\) integers; got shape \(2,\), dtype int64"
    ):
        write_ply(path, pts, cols, np.zeros(2, np.int64))
    with pytest.raises(CloudError, match=r"x\.ply: frame indices must be >= 0"):
        write_ply(path, pts, cols, np.array([0, -1, 2]))
    with pytest.raises(CloudError, match=r"x\.ply: frame indices exceed int32"):
        write_ply(path, pts, cols, np.array([0, 1 << 31, 2]))
    np.savez(tmp_path / "f.npz", points=pts, colors=cols, frame=np.array([0.5, 1.0, 2.0]))
    with pytest.raises(
        CloudError, match=r"f\.npz: frame must be \(n,\) = \(3,\) integers; got shape \(3,\), dtype"
    ):
        read_cloud(tmp_path / "f.npz")
    assert not path.exists()


def _read_ascii_ply(path):
    with open(path, encoding="ascii") as fh:
        lines = fh.read().splitlines()
    end = lines.index("end_header")
    header = lines[:end]
    assert header[0] == "ply" and "format ascii 1.0" in header
    n = int(next(h for h in header if h.startswith("element vertex")).split()[-1])
    assert [h for h in header if h.startswith("property")] == [
        "property float x",
        "property float y",
        "property float z",
    ]
    body = lines[end + 1 :]
    assert len(body) == n
    return np.array([[float(v) for v in row.split()] for row in body]).reshape(n, 3)


def test_write_seed_sites_ply_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    sites = rng.uniform(-0.1, 0.3, (17, 3))
    path = tmp_path / "sites.ply"
    (tmp_path / "sites.ply").write_text("old content")  # replaced atomically
    assert write_seed_sites_ply(path, sites) == path
    got = _read_ascii_ply(path)
    # %.9g is exact for float32
    np.testing.assert_array_equal(got.astype(np.float32), sites.astype(np.float32))
    cloud = o3d.io.read_point_cloud(str(path))
    np.testing.assert_allclose(np.asarray(cloud.points), sites, rtol=0, atol=1e-7)
    assert sorted(os.listdir(tmp_path)) == ["sites.ply"]  # no temp file left
    assert oct(path.stat().st_mode & 0o777) == "0o644"
    write_seed_sites_ply(str(path), np.empty((0, 3)))
    assert _read_ascii_ply(path).shape == (0, 3)


def test_write_seed_sites_ply_rejects_bad_input(tmp_path):
    with pytest.raises(ValueError, match="folder .* does not exist"):
        write_seed_sites_ply(tmp_path / "missing" / "s.ply", np.zeros((1, 3)))
    with pytest.raises(
        ValueError, match=r"sites must be finite; 1 of 1 rows contain NaN or inf \(first: row 0\)"
    ):
        write_seed_sites_ply(tmp_path / "s.ply", np.array([[0.0, np.nan, 0]]))
    with pytest.raises(ValueError, match=r"sites must be \(n, 3\) float; got shape \(2, 2\)"):
        write_seed_sites_ply(tmp_path / "s.ply", np.zeros((2, 2)))
    assert os.listdir(tmp_path) == []
