"""The seed sampler λ (metrics.sampler) and seed patches (metrics.patches)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from metrics.patches import CONTEXT_PX, circle_mask, cut_patch, half_size, luma, patch_fits, patch_from_crop
from metrics.sampler import (
    SamplerConfig,
    SeedSample,
    candidates,
    frame_rng,
    instance_stats,
    sample_seeds,
    seed_radius,
)


def disc_mask(h, w, discs):
    """uint16-style mask with discs (id, u, v, r)."""
    m = np.zeros((h, w), np.int64)
    yy, xx = np.mgrid[0:h, 0:w]
    for i, u, v, r in discs:
        m[(xx - u) ** 2 + (yy - v) ** 2 <= r * r] = i
    return m


@pytest.fixture
def field():
    """A 200 x 300 mask with a grid of 6 px discs, ids 1.., and confidences alternating 0.9 / 0.3."""
    discs, i = [], 1
    for v in range(30, 200, 28):
        for u in range(20, 300, 22):
            discs.append((i, u, v, 6))
            i += 1
    mask = disc_mask(200, 300, discs)
    scores = {d[0]: (0.9 if d[0] % 2 else 0.3) for d in discs}
    return mask, scores, discs


# ---------------------------------------------------------------- instance stats


def test_instance_stats_match_naive():
    rng = np.random.default_rng(0)
    mask = rng.integers(0, 6, (40, 50))
    mask[mask == 3] = 0
    ids, area, cu, cv = instance_stats(mask)
    assert ids.tolist() == [1, 2, 4, 5]
    for i, a, u, v in zip(ids, area, cu, cv):
        rows, cols = np.nonzero(mask == i)
        assert a == rows.size and u == pytest.approx(cols.mean()) and v == pytest.approx(rows.mean())


def test_instance_stats_sparse_large_ids():
    mask = np.zeros((10, 10), np.int64)
    mask[2:4, 2:4] = 60000
    mask[7, 7] = 65535
    ids, area, cu, cv = instance_stats(mask)
    assert ids.tolist() == [60000, 65535] and area.tolist() == [4, 1]
    assert (cu[0], cv[0]) == (2.5, 2.5)


def test_instance_stats_rejects_bad_masks():
    with pytest.raises(ValueError, match="integer array of instance ids"):
        instance_stats(np.zeros((4, 4), np.float32))
    with pytest.raises(ValueError, match="ids >= 0"):
        instance_stats(-np.ones((4, 4), np.int64))


# ---------------------------------------------------------------- λ


def test_candidates_apply_every_filter(field):
    mask, scores, discs = field
    cfg = SamplerConfig(k=1000)
    got = candidates(mask, scores, cfg)
    w, h = 300, 200
    r = seed_radius(np.count_nonzero(mask == 1), cfg)
    expect = [
        i
        for i, u, v, _ in discs
        if scores[i] >= 0.5 and abs(u - w / 2) <= 0.15 * w and patch_fits((u, v), r, w, h)
    ]
    assert [c.instance for c in got] == expect and expect
    for c in got:
        assert abs(c.u - w / 2) <= 0.15 * w and c.confidence >= 0.5
        assert c.area_px == np.count_nonzero(mask == c.instance)
        assert math.isclose(c.radius_px, 1.5 * math.sqrt(c.area_px / math.pi))


def test_slab_reading_matches_full_mask_and_skips_cut_instances():
    """Only the band +- 2 max_radius_px is read; normal seeds get exactly their full-mask statistics."""
    rng = np.random.default_rng(4)
    discs = [
        (i + 1, int(u), int(v), int(r))
        for i, (u, v, r) in enumerate(
            zip(rng.uniform(20, 980, 300), rng.uniform(30, 370, 300), rng.uniform(3, 8, 300))
        )
    ]
    mask = disc_mask(400, 1000, discs)
    mask[200:203, 560:736] = (
        999  # thin, centroid 647.5 inside the band, crosses the slab cut (last column read: 730)
    )
    scores = {i: 1.0 for i in np.unique(mask) if i}
    cfg = SamplerConfig(k=1000)
    got = candidates(mask, scores, cfg)
    ids, area, cu, cv = instance_stats(mask)  # the whole mask
    full = {int(i): (a, u, v) for i, a, u, v in zip(ids, area, cu, cv)}
    assert 999 not in [c.instance for c in got]
    assert len(got) > 20
    for c in got:
        a, u, v = full[c.instance]
        assert c.area_px == a and c.u == pytest.approx(u) and c.v == pytest.approx(v)
    expect = [
        int(i)
        for i, (a, u, v) in full.items()
        if i != 999
        and a >= cfg.min_area_px
        and abs(u - 500) <= 150
        and patch_fits((u, v), seed_radius(a, cfg), 1000, 400)
    ]
    assert sorted(c.instance for c in got) == sorted(expect)


def test_missing_score_means_excluded(field):
    mask, scores, _ = field
    assert candidates(mask, {}, SamplerConfig()) == []


def test_seeds_near_the_border_are_skipped():
    mask = disc_mask(60, 100, [(1, 50, 8, 4), (2, 50, 30, 4)])  # seed 1's patch would leave the image
    got = candidates(mask, {1: 1.0, 2: 1.0}, SamplerConfig(band_frac=0.5))
    assert [c.instance for c in got] == [2]


def test_small_crumbs_are_not_seeds():
    mask = disc_mask(80, 80, [(1, 40, 40, 1)])  # 5 pixels
    assert candidates(mask, {1: 1.0}, SamplerConfig(band_frac=0.5)) == []
    assert len(candidates(mask, {1: 1.0}, SamplerConfig(band_frac=0.5, min_area_px=5))) == 1


def test_radius_is_clamped():
    cfg = SamplerConfig(min_radius_px=6, max_radius_px=9)
    assert seed_radius(1.0, cfg) == 6 and seed_radius(10_000, cfg) == 9
    assert seed_radius(math.pi * 25, SamplerConfig()) == pytest.approx(7.5)


def test_sample_is_deterministic_and_frame_dependent(field):
    mask, scores, _ = field
    cfg = SamplerConfig(k=3, seed=7)
    a = sample_seeds(mask, scores, cfg, 4)
    b = sample_seeds(mask, scores, cfg, 4)
    assert a == b and len(a) == 3 and all(isinstance(s, SeedSample) for s in a)
    assert [s.instance for s in a] == sorted(s.instance for s in a)
    draws = {tuple(s.instance for s in sample_seeds(mask, scores, cfg, f)) for f in range(12)}
    assert len(draws) > 3  # frames draw different seeds
    other = {
        tuple(s.instance for s in sample_seeds(mask, scores, replace(cfg, seed=8), f)) for f in range(12)
    }
    assert other != draws
    # the stream is SeedSequence([seed, frame]) and nothing else (no Python hash, no global state)
    np.random.seed(123)
    cands = candidates(mask, scores, cfg)
    pick = np.sort(np.random.default_rng(np.random.SeedSequence([7, 4])).choice(len(cands), 3, replace=False))
    assert [s.instance for s in a] == [cands[j].instance for j in pick]
    assert frame_rng(cfg, 4).integers(1 << 30) == np.random.default_rng(
        np.random.SeedSequence([7, 4])
    ).integers(1 << 30)


def test_fewer_candidates_than_k_returns_all(field):
    mask, scores, _ = field
    cfg = SamplerConfig(k=1000)
    assert sample_seeds(mask, scores, cfg, 0) == candidates(mask, scores, cfg)
    assert sample_seeds(np.zeros((50, 50), np.int64), {}, cfg, 0) == []


def test_object_mask_drops_seeds_centred_on_the_background(field):
    """With an object mask the candidates are those without it whose rounded centroid is object; the
    draw of K then runs over those (the same stream), so K are still drawn where K are on the object."""
    mask, scores, _ = field
    cfg = SamplerConfig(k=4, seed=3)
    everything = candidates(mask, scores, cfg)
    obj = np.zeros(mask.shape, bool)
    obj[:, :150] = True  # the left half of the image is the object
    obj[60:100, 130:150] = False  # with a hole in it
    inside = candidates(mask, scores, cfg, object_mask=obj)
    expect = [c for c in everything if obj[int(math.floor(c.v + 0.5)), int(math.floor(c.u + 0.5))]]
    assert inside == expect and 0 < len(inside) < len(everything)
    got = sample_seeds(mask, scores, cfg, 2, object_mask=obj)
    pick = np.sort(
        np.random.default_rng(np.random.SeedSequence([3, 2])).choice(len(inside), 4, replace=False)
    )
    assert got == [inside[j] for j in pick]
    # an all-object mask changes nothing: the draw is the one without a mask
    full = np.ones(mask.shape, bool)
    assert sample_seeds(mask, scores, cfg, 2, object_mask=full) == sample_seeds(mask, scores, cfg, 2)
    assert sample_seeds(mask, scores, cfg, 2, object_mask=np.zeros(mask.shape, bool)) == []


def test_object_mask_must_be_a_bool_image_of_the_mask_size(field):
    mask, scores, _ = field
    with pytest.raises(ValueError, match=r"object_mask must be a \(200, 300\) bool array .*got uint8"):
        candidates(mask, scores, SamplerConfig(), object_mask=np.ones(mask.shape, np.uint8))
    with pytest.raises(ValueError, match=r"object_mask must be a \(200, 300\) bool array .*\(10, 10\)"):
        sample_seeds(mask, scores, SamplerConfig(), 0, object_mask=np.ones((10, 10), bool))


@pytest.mark.parametrize(
    "kwargs, msg",
    [
        ({"k": 0}, "k must be an integer >= 1"),
        ({"min_confidence": 1.5}, "min_confidence must be in"),
        ({"band_frac": 0.0}, "band_frac must be in"),
        ({"patch_radius_scale": -1.0}, "patch_radius_scale must be > 0"),
        ({"min_radius_px": 10.0, "max_radius_px": 5.0}, "min_radius_px <= max_radius_px"),
        ({"seed": -1}, "seed must be an integer >= 0"),
    ],
)
def test_config_validation(kwargs, msg):
    with pytest.raises(ValueError, match=msg):
        SamplerConfig(**kwargs)


def test_bad_frame_index():
    with pytest.raises(ValueError, match="frame index must be an integer >= 0"):
        sample_seeds(np.zeros((5, 5), np.int64), {}, SamplerConfig(), -1)


# ---------------------------------------------------------------- patches


def test_luma_weights():
    img = np.array([[[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 255]]], np.uint8)
    assert luma(img)[0].tolist() == pytest.approx([0.299, 0.587, 0.114, 1.0])
    with pytest.raises(ValueError, match="uint8"):
        luma(img.astype(np.float32))


def test_cut_patch_geometry_and_normalisation():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (80, 90, 3), dtype=np.uint8)
    p = cut_patch(img, (40.4, 30.6), 7.2)
    s = half_size(7.2)
    assert s == 8 + CONTEXT_PX
    assert p.gray.shape == (2 * s + 1, 2 * s + 1) and p.circle.shape == p.gray.shape
    assert p.origin == (40 - s, 31 - s)
    # circle: pixels within 7.2 px of the centre pixel
    yy, xx = np.mgrid[-s : s + 1, -s : s + 1]
    assert np.array_equal(p.circle, np.hypot(xx, yy) <= 7.2)
    g = luma(img)[31 - s : 31 + s + 1, 40 - s : 40 + s + 1]
    inside = g[p.circle]
    assert np.allclose(p.gray, (g - inside.min()) / (inside.max() - inside.min()))
    assert p.gray[p.circle].min() == 0.0 and p.gray[p.circle].max() == 1.0


def test_constant_patch_is_zero_and_empty_render_is_black():
    img = np.full((50, 50, 3), 77, np.uint8)
    assert not cut_patch(img, (25, 25), 5).gray.any()
    render = np.zeros((50, 50, 3), np.uint8)  # an empty render: all black
    render[25, 25] = 255
    p = cut_patch(render, (25, 25), 5)
    assert p.gray[p.circle].sum() == 1.0  # empty pixels are 0, the one rendered pixel is 1


def test_patch_outside_image_raises():
    img = np.zeros((40, 40, 3), np.uint8)
    with pytest.raises(ValueError, match="leaves the 40x40 image"):
        cut_patch(img, (5, 20), 4)
    assert not patch_fits((5, 20), 4, 40, 40) and patch_fits((20, 20), 4, 40, 40)


def test_patch_from_crop_equals_cut_patch():
    img = np.random.default_rng(1).integers(0, 256, (60, 60, 3), dtype=np.uint8)
    p = cut_patch(img, (30, 28), 6.0)
    s = half_size(6.0)
    q = patch_from_crop(img[28 - s : 28 + s + 1, 30 - s : 30 + s + 1], 6.0, p.origin)
    assert np.array_equal(p.gray, q.gray) and np.array_equal(p.circle, q.circle) and p.origin == q.origin
    assert np.array_equal(circle_mask(6.0), p.circle)
    with pytest.raises(ValueError, match="crop must be"):
        patch_from_crop(img[:5, :5], 6.0)
