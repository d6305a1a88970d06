"""reports.sections.views: the seed-patch crop against a plain zero-padded slice (the oracle)."""

from __future__ import annotations

import numpy as np
import pytest

from reports.sections.views import crop_rgb


def _padded_crop(img: np.ndarray, x: int, y: int, s: int) -> np.ndarray:
    """The (2s+1)-square around pixel (x, y) of ``img``, zero-padded wide enough for any centre.

    The padding ``p`` is at least ``s`` beyond the farthest of the centre and the image's
    edges, so that the slice lies inside the padded image even for a centre outside ``img``.
    """
    p = s + max(abs(x), abs(y), *img.shape[:2])
    pad = np.pad(img, ((p, p), (p, p), (0, 0)))
    return pad[y + p - s : y + p + s + 1, x + p - s : x + p + s + 1]


@pytest.mark.parametrize(
    ("x", "y", "s"),
    [
        (5, 4, 2),
        (0, 0, 3),
        (9, 7, 4),
        (4, 3, 9),
        (-3, 2, 2),  # centre left of the image, square wholly outside
        (20, 20, 1),  # centre below right, wholly outside
        (-1, 3, 2),  # centre left of the image, square partly over it
        (11, 6, 3),  # centre right of the image, partly over it
        (4, -2, 3),  # centre above the image, partly over it
        (-2, 9, 4),  # centre off a corner, partly over it
    ],
)
def test_crop_rgb_is_a_zero_padded_square(x, y, s):
    img = np.random.default_rng(0).integers(1, 255, (8, 10, 3), dtype=np.uint8)
    got = crop_rgb(img, x, y, s)
    assert got.dtype == np.uint8 and got.shape == (2 * s + 1, 2 * s + 1, 3)
    np.testing.assert_array_equal(got, _padded_crop(img, x, y, s))
    if not (0 <= x < 10 and 0 <= y < 8):  # centre outside the image: only the part over it is non-black
        assert got.sum() < img.sum()
