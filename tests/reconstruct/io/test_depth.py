"""Tests of reconstruct.io.depth: precomputed disparities (.npy and PFM) and their errors."""

from __future__ import annotations

import numpy as np
import pytest

from reconstruct.io import load_disparity, read_pfm


def test_load_disparity_reads_npy_and_pfm(tmp_path, precomputed_disparity):
    disp = precomputed_disparity
    h, w = disp.shape
    a = load_disparity(tmp_path, "000", (h, w))
    b = load_disparity(tmp_path, "001", (h, w))
    expect = np.where(disp > 0, disp, np.nan)
    np.testing.assert_array_equal(a, expect)
    np.testing.assert_array_equal(b, expect)
    assert read_pfm(tmp_path / "001.pfm").shape == (h, w)
    with pytest.raises(ValueError, match=r"007\.npy.*no precomputed disparity for frame 007"):
        load_disparity(tmp_path, "007", (h, w))
    with pytest.raises(ValueError, match=r"000\.npy: disparity is \(240, 320\), expected"):
        load_disparity(tmp_path, "000", (100, 100))
    (tmp_path / "bad.pfm").write_bytes(b"P6\n1 1\n255\n\x00\x00\x00")
    with pytest.raises(ValueError, match=r"bad\.pfm: not a PFM file"):
        load_disparity(tmp_path, "bad", (1, 1))
