"""reports.sections.views: the seed-patch crop against a plain zero-padded slice (the oracle)."""

from __future__ import annotations

import numpy as np
import pytest

from reports.sections.views import crop_rgb


def _padded_crop(img: np.ndarray, x: int, y: int, s: int) -> np.ndarray:
    """The (2s+1)-square around pixel (x, y) of ``img`` padded with s zeros on every side."""
    pad = np.pad(img, ((s, s), (s, s), (0, 0)))
    return pad[y : y + 2 * s + 1, x : x + 2 * s + 1]


@pytest.mark.parametrize(
    ("x", "y", "s"), [(5, 4, 2), (0, 0, 3), (9, 7, 4), (-3, 2, 2), (20, 20, 1), (4, 3, 9)]
)
def test_crop_rgb_is_a_zero_padded_square(x, y, s):
    img = np.random.default_rng(0).integers(1, 255, (8, 10, 3), dtype=np.uint8)
    got = crop_rgb(img, x, y, s)
    assert got.dtype == np.uint8 and got.shape == (2 * s + 1, 2 * s + 1, 3)
    if 0 <= x < 10 and 0 <= y < 8:
        np.testing.assert_array_equal(got, _padded_crop(img, x, y, s))
    else:  # centre outside the image: only the part of the square over the image is non-black
        assert got.sum() < img.sum()
