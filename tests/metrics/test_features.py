"""The texture-feature sampler (metrics.features), checked against independent references.

The region against scipy's binary erosion, the spacing against scipy's pairwise distances, the
draw against numpy's SeedSequence stream, and the centres against the known corners of drawn squares.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy import ndimage
from scipy.spatial.distance import pdist

from metrics.features import FeatureSample, FeatureSamplerConfig, corners, feature_region, sample_features
from metrics.patches import circle_mask, patch_fits

H, W = 180, 240


def texture(seed=0, h=H, w=W):
    """(h, w, 3) uint8: smoothed noise, corners everywhere."""
    rng = np.random.default_rng(seed)
    g = ndimage.gaussian_filter(rng.uniform(0, 255, (h, w)), 1.5)
    g = (g - g.min()) / (g.max() - g.min()) * 255
    return np.repeat(g.astype(np.uint8)[..., None], 3, axis=2)


def blob(h=H, w=W):
    """(h, w) bool object: an ellipse with a notch, off-centre."""
    yy, xx = np.mgrid[0:h, 0:w]
    obj = ((xx - 110) / 80.0) ** 2 + ((yy - 95) / 60.0) ** 2 <= 1
    obj[80:110, 150:200] = False
    return obj


def border_region(h, w, radius):
    """Reference: the pixels whose square patch (with context) fits, by metrics.patches.patch_fits."""
    out = np.zeros((h, w), bool)
    for y in range(h):
        for x in range(w):
            out[y, x] = patch_fits((x, y), radius, w, h)
    return out


def test_region_is_the_object_eroded_by_the_patch_circle_and_the_border():
    obj = blob()
    for r in (4.0, 7.5, 12.0):
        ref = ndimage.binary_erosion(obj, structure=circle_mask(r), border_value=0) & border_region(H, W, r)
        np.testing.assert_array_equal(feature_region((H, W), r, obj), ref)
    np.testing.assert_array_equal(feature_region((H, W), 5.0), border_region(H, W, 5.0))


def test_centres_lie_in_the_eroded_object_and_are_spread():
    obj = blob()
    cfg = FeatureSamplerConfig(k=1000, radius_px=6.0, min_distance_px=9.0)
    got = sample_features(texture(), cfg, 0, object_mask=obj)
    assert len(got) > 40 and all(isinstance(s, FeatureSample) for s in got)
    inside = ndimage.binary_erosion(obj, structure=circle_mask(6.0), border_value=0)
    uv = np.array([(s.u, s.v) for s in got])
    assert np.array_equal(uv, np.round(uv))  # whole pixels
    assert inside[uv[:, 1].astype(int), uv[:, 0].astype(int)].all()
    assert pdist(uv).min() >= 9.0
    assert {s.radius_px for s in got} == {6.0} and {s.instance for s in got} == {0}
    assert [s.rank for s in got] == list(range(len(got)))  # all of them, strongest first
    # the same image without the object mask: corners on the background too, never off the border
    free = sample_features(texture(), cfg, 0)
    fu = np.array([(s.u, s.v) for s in free]).astype(int)
    assert not obj[fu[:, 1], fu[:, 0]].all()
    assert all(patch_fits((s.u, s.v), s.radius_px, W, H) for s in free)


def test_known_corners_are_found_within_a_pixel():
    """Filled squares on black: Shi–Tomasi puts the centres on their corner pixels."""
    img = np.zeros((H, W), np.uint8)
    squares = [(30, 30, 70, 60, 200), (120, 40, 170, 100, 140), (60, 110, 110, 150, 255)]  # x0 y0 x1 y1 grey
    known = []
    for x0, y0, x1, y1, g in squares:
        img[y0 : y1 + 1, x0 : x1 + 1] = g
        known += [(x0, y0), (x1, y0), (x0, y1), (x1, y1)]
    known = np.array(known, float)
    got = sample_features(img, FeatureSamplerConfig(k=100, radius_px=4.0, min_distance_px=5.0), 0)
    uv = np.array([(s.u, s.v) for s in got])
    d = np.linalg.norm(uv[:, None] - known[None], axis=2)
    assert d.min(axis=1).max() <= 1.5  # every centre is at a known corner
    assert d.min(axis=0).max() <= 1.5  # every known corner is found
    assert len(got) == len(known)


def test_draw_is_deterministic_for_a_seed_and_the_numpy_stream():
    img, obj = texture(1), blob()
    cfg = FeatureSamplerConfig(k=5, radius_px=6.0, min_distance_px=10.0, seed=7)
    a = sample_features(img, cfg, 3, object_mask=obj)
    assert a == sample_features(img, cfg, 3, object_mask=obj) and len(a) == 5
    every = corners(img, cfg, obj)
    assert len(every) > 20
    pick = np.sort(np.random.default_rng(np.random.SeedSequence([7, 3])).choice(len(every), 5, replace=False))
    assert [(s.u, s.v) for s in a] == [tuple(every[j]) for j in pick]
    assert [s.rank for s in a] == pick.tolist()
    draws = {tuple(sample_features(img, replace(cfg, seed=s), 3, object_mask=obj)) for s in range(6)}
    assert len(draws) > 3  # another seed, another sample
    frames = {tuple(sample_features(img, cfg, f, object_mask=obj)) for f in range(6)}
    assert len(frames) > 3  # and each frame its own stream


def test_no_corner_no_sample():
    flat = np.full((H, W, 3), 90, np.uint8)
    assert sample_features(flat, FeatureSamplerConfig(), 0) == []
    assert sample_features(texture(), FeatureSamplerConfig(), 0, object_mask=np.zeros((H, W), bool)) == []
    tiny = texture(h=20, w=20)  # smaller than one patch
    assert sample_features(tiny, FeatureSamplerConfig(radius_px=10.0), 0) == []


def test_quality_level_drops_weak_corners():
    img = np.zeros((H, W), np.uint8)
    img[40:80, 40:80] = 255  # strong corners
    img[100:140, 150:190] = 3  # corners 85 times weaker in gradient, ~7000 times in the eigenvalue
    cfg = FeatureSamplerConfig(k=100, radius_px=4.0, min_distance_px=5.0)
    strong = sample_features(img, cfg, 0)
    assert len(strong) == 4 and all(s.u < 100 for s in strong)
    weak = sample_features(img, replace(cfg, quality_level=1e-5), 0)
    assert len(weak) == 8
    # the level is relative to the strongest corner of the region: on an object holding only the
    # weak square, its corners qualify
    obj = np.zeros((H, W), bool)
    obj[90:150, 140:200] = True
    only = sample_features(img, cfg, 0, object_mask=obj)
    assert sorted((s.u, s.v) for s in only) == [(150, 100), (150, 139), (189, 100), (189, 139)]


@pytest.mark.parametrize(
    "kwargs, msg",
    [
        ({"k": 0}, "k must be an integer >= 1"),
        ({"radius_px": 0.5}, "radius_px must be a patch radius >= 1"),
        ({"radius_px": math.inf}, "radius_px must be"),
        ({"min_distance_px": 0.0}, "min_distance_px must be >= 1"),
        ({"quality_level": 1.0}, r"quality_level must be in \(0, 1\)"),
        ({"block_size": 1}, "block_size must be an integer >= 2"),
        ({"seed": -1}, "seed must be an integer >= 0"),
    ],
)
def test_config_validation(kwargs, msg):
    with pytest.raises(ValueError, match=msg):
        FeatureSamplerConfig(**kwargs)


def test_bad_inputs():
    with pytest.raises(ValueError, match=r"object_mask must be a \(180, 240\) bool array"):
        sample_features(texture(), FeatureSamplerConfig(), 0, object_mask=np.ones((H, W), np.uint8))
    with pytest.raises(ValueError, match="image must be"):
        sample_features(np.zeros((H, W), np.float32), FeatureSamplerConfig(), 0)
    with pytest.raises(ValueError, match="frame index must be an integer >= 0"):
        sample_features(texture(), FeatureSamplerConfig(), -1)
