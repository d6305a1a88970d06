"""Batched seed scoring (metrics.seed_scores.score_seeds and the ``*_stack`` measures of
metrics.similarity) against the per-seed reference it replaced (tests/metrics/seed_reference.py)
and the per-patch functions."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from metrics.panicle_score import ScoreConfig, score_panicle
from metrics.patches import circle_mask, half_size, luma, luma_stack, normalise, normalise_stack
from metrics.render import Render
from metrics.sampler import SeedSample
from metrics.seed_scores import photo_crops, score_seeds
from metrics.similarity import (
    gradient_energy,
    gradient_energy_stack,
    gradient_mse,
    gradient_mse_stack,
    laplacian_ssim,
    laplacian_ssim_stack,
    psnr,
    psnr_stack,
    relative_gradient_mse,
    relative_gradient_mse_stack,
)
from reconstruct.camera import backproject_depth, transform
from reconstruct.check import InputError
from tests.metrics.seed_reference import score_seed

TOL = {"rtol": 1e-9, "atol": 1e-12}
"""How close batched and per-seed values must be (the issue asks for 1e-9): only the order in which
the means over a circle are summed differs."""


def _photo(rng, w=160, h=120):
    """A textured photo: noise on a smooth gradient, and one flat grey square (a flat seed patch)."""
    base = 60 * np.sin(np.arange(w) / 5.0)[None, :, None] + 40 * np.cos(np.arange(h) / 7.0)[:, None, None]
    img = np.clip(120 + base + rng.normal(0, 30, (h, w, 3)), 0, 255).astype(np.uint8)
    img[10:40, 10:40] = 90
    return img


def _seeds(rng, n, w=160, h=120):
    """n seeds of radii 2-9 px whose patches fit the photo, the first one on the flat square."""
    out = [SeedSample(1, 25.2, 24.7, 3.0, 28, 1.0)]
    while len(out) < n:
        r = float(rng.uniform(2.0, 9.0))
        s = half_size(r)
        u, v = rng.uniform(s + 1, w - s - 2), rng.uniform(s + 1, h - s - 2)
        out.append(SeedSample(len(out) + 1, float(u), float(v), r, int(np.pi * r * r), 1.0))
    return out


def _windows(rng, photo, seeds, kind):
    """Render windows of the seeds' squares: the photo shifted and partly empty, all empty, or flat."""
    out = []
    for j, s in enumerate(seeds):
        side = 2 * half_size(s.radius_px) + 1
        (crop,) = photo_crops(photo, [s])
        if kind == "empty" or (kind == "mixed" and j % 5 == 1):
            rgb = np.zeros((side, side, 3), np.uint8)
        elif kind == "mixed" and j % 5 == 2:
            rgb = np.full((side, side, 3), 140, np.uint8)  # flat: both Laplacians may be 0
        else:
            rgb = np.roll(crop, int(rng.integers(-2, 3)), axis=int(rng.integers(0, 2))).copy()
            rgb[: int(rng.integers(0, side // 2))] = 0  # an empty strip
        depth = np.where(rgb.max(axis=2) > 0, 0.3, 0.0).astype(np.float32)
        out.append(Render(rgb, depth))
    return out


@pytest.mark.parametrize("smooth", [0.0, 1.0, 1.7])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_batched_scores_equal_the_per_seed_reference(seed, smooth):
    rng = np.random.default_rng(seed)
    photo = _photo(rng)
    seeds = _seeds(rng, 60)
    sets = [_windows(rng, photo, seeds, "mixed"), _windows(rng, photo, seeds, "shifted")]
    got = score_seeds(photo_crops(photo, seeds), [s.radius_px for s in seeds], sets, smooth)
    assert len({2 * half_size(s.radius_px) + 1 for s in seeds}) > 3  # several stacks, one per size
    for cols, windows in zip(got, sets):
        ref = np.array([score_seed(photo, windows[j], s, smooth) for j, s in enumerate(seeds)])
        for k, name in enumerate(cols._fields):
            np.testing.assert_allclose(getattr(cols, name), ref[:, k], **TOL, err_msg=name)
    assert np.isnan(got[0].rel_mse[0])  # the flat photo patch has no relative error (as the reference)
    assert (got[0].ssim == 1.0).any()  # a flat render of the flat patch: both Laplacians flat


def test_an_empty_render_scores_as_the_reference_says():
    rng = np.random.default_rng(5)
    photo = _photo(rng)
    seeds = _seeds(rng, 20)[1:]
    windows = _windows(rng, photo, seeds, "empty")
    (cols,) = score_seeds(photo_crops(photo, seeds), [s.radius_px for s in seeds], [windows], 1.0)
    assert (cols.coverage == 0).all()
    flat = np.array([np.isnan(score_seed(photo, w, s, 1.0).rel_mse) for w, s in zip(windows, seeds)])
    assert (np.isnan(cols.rel_mse) == flat).all()
    np.testing.assert_allclose(cols.rel_mse[~flat], 1.0, rtol=1e-12)  # an empty render explains no gradient


def test_score_seeds_refuses_mismatched_inputs():
    rng = np.random.default_rng(0)
    photo = _photo(rng)
    seeds = _seeds(rng, 4)
    crops = photo_crops(photo, seeds)
    windows = _windows(rng, photo, seeds, "shifted")
    with pytest.raises(InputError, match="one radius and one window per crop"):
        score_seeds(crops, [s.radius_px for s in seeds], [windows[:3]])
    with pytest.raises(InputError, match="does not hold the circle"):
        score_seeds(crops, [s.radius_px + 3 for s in seeds], [windows])


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(1, 6),
    side=st.integers(15, 31).filter(lambda s: s % 2 == 1),
    seed=st.integers(0, 2**31 - 1),
    flat=st.booleans(),
)
def test_stack_measures_equal_the_per_patch_functions(n, side, seed, flat):
    rng = np.random.default_rng(seed)
    s = side // 2
    radii = rng.uniform(1.0, s - 6 + 0.999, n)
    masks = np.stack(
        [np.pad(circle_mask(float(min(r, s - 6))), s - half_size(float(min(r, s - 6)))) for r in radii]
    )
    a = rng.random((n, side, side))
    b = a + rng.normal(0, 0.2, (n, side, side))
    if flat:
        a[0] = 0.5
        b[0] = 0.25
    for j in range(n):
        m = masks[j]
        assert gradient_mse_stack(a, b, masks)[j] == pytest.approx(gradient_mse(a[j], b[j], m), **_approx())
        assert gradient_energy_stack(a, masks)[j] == pytest.approx(gradient_energy(a[j], m), **_approx())
        assert laplacian_ssim_stack(a, b, masks)[j] == pytest.approx(
            laplacian_ssim(a[j], b[j], m), **_approx()
        )
        assert psnr_stack(a, b, masks)[j] == pytest.approx(psnr(a[j], b[j], m), **_approx())
        rel = relative_gradient_mse_stack(a, b, masks)[j]
        ref = relative_gradient_mse(a[j], b[j], m)
        assert (np.isnan(rel) and np.isnan(ref)) or rel == pytest.approx(ref, **_approx())


def _approx():
    return {"rel": TOL["rtol"], "abs": TOL["atol"]}


def test_grey_and_normalised_stacks_are_the_per_patch_planes_to_the_bit():
    rng = np.random.default_rng(3)
    crops = rng.integers(0, 256, (5, 17, 17, 3), dtype=np.uint8)
    crops[2] = 77  # a constant patch normalises to zeros
    circles = np.stack([np.pad(circle_mask(r), 8 - half_size(r)) for r in (0.7, 1.0, 1.5, 1.9, 2.0)])
    grey = luma_stack(crops)
    norm = normalise_stack(grey, circles)
    for j in range(5):
        assert np.array_equal(grey[j], luma(crops[j]))
        assert np.array_equal(norm[j], normalise(luma(crops[j]), circles[j]))


def test_stack_measures_refuse_bad_shapes_and_empty_masks():
    a = np.zeros((2, 13, 13))
    with pytest.raises(InputError, match="one shape"):
        gradient_mse_stack(a, np.zeros((2, 13, 11)), np.ones((2, 13, 13), bool))
    masks = np.ones((2, 13, 13), bool)
    masks[1] = False
    with pytest.raises(InputError, match="mask 1 of the stack selects no pixel"):
        psnr_stack(a, a, masks)
    border = np.zeros((2, 13, 13), bool)
    border[:, 0, 0] = True
    with pytest.raises(InputError, match="no pixel at least 5 px from the patch border"):
        laplacian_ssim_stack(a, a, border)


def test_the_panicle_score_is_the_per_seed_reference_over_its_seeds(tiny_panicle):
    """score_panicle's seed table equals the reference scored seed by seed on the windows it rendered."""
    p = tiny_panicle
    true_poses = p.load_gt_poses()
    pts, cols, frames = [], [], []
    for i, fid in enumerate(p.frame_ids):  # the GT-depth cloud, scored under the arm poses
        pc, pix = backproject_depth(p.load_gt_depth(fid), p.calib.K_left)
        pts.append(transform(true_poses[i], pc))
        cols.append(p.load_left(fid)[pix[:, 0], pix[:, 1]])
        frames.append(np.full(len(pc), i))
    pts, cols, frames = np.concatenate(pts), np.concatenate(cols), np.concatenate(frames)
    seen = []
    cfg = ScoreConfig(leave_one_view_out=True)

    def hook(i, s, photo, window, lovo):
        seen.append(
            (
                score_seed(photo, window, s, cfg.smooth_sigma_px),
                score_seed(photo, lovo, s, cfg.smooth_sigma_px),
            )
        )

    res = score_panicle(pts, cols, frames, p, None, cfg, on_seed=hook)
    assert len(seen) == res.n_seeds > 50
    plain = np.array([p for p, _ in seen])
    lovo = np.array([q for _, q in seen])
    for k, name in enumerate(("mse", "ssim", "psnr", "rel_mse", "coverage")):
        np.testing.assert_allclose(res.seeds[name], plain[:, k], **TOL, err_msg=name)
        if name != "coverage":
            np.testing.assert_allclose(res.seeds[f"lovo_{name}"], lovo[:, k], **TOL, err_msg=name)
