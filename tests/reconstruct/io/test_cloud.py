"""The one PLY writer (`reconstruct.io.write_ply`) read back by `read_cloud`, in both encodings."""

from __future__ import annotations

import numpy as np
import pytest

from reconstruct.io import CloudError, read_cloud, write_ply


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
