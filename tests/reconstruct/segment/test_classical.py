"""Tests of reconstruct.segment: classical segmenter, dataset masks, confidences per point."""

from __future__ import annotations

import logging
import shutil
from dataclasses import replace

import numpy as np
import pytest
from scipy import ndimage as ndi

from bench import synthetic as synth
from reconstruct import segment as sg
from reconstruct.check import DatasetError
from reconstruct.evaluate import instance_iou, instance_precision_recall
from reconstruct.io import load_panicle

log = logging.getLogger(__name__)


# ------------------------------------------------------------------ segmenter on simple images


def _domes(r: float, h: int = 160, w: int = 200, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Touching flash-lit hemispheres of radius r on a hex grid: (rgb uint8, instance mask)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.zeros((h, w))
    mask = np.zeros((h, w), dtype=np.int32)
    k = 0
    for i, y in enumerate(np.arange(2 * r, h - 2 * r, 1.8 * r)):
        for x in np.arange(2 * r + (i % 2) * 0.9 * r, w - 2 * r, 1.8 * r):
            k += 1
            d2 = ((yy - y) ** 2 + (xx - x) ** 2) / r**2
            dome = np.where(d2 < 1, 30 + 180 * np.sqrt(np.clip(1 - d2, 0, 1)), 0)
            mask[dome > img] = k
            img = np.maximum(img, dome)
    rgb = np.stack([img, 0.7 * img, 0.45 * img], axis=-1) + rng.normal(0, 2, (h, w, 3))
    return np.clip(rgb, 0, 255).astype(np.uint8), mask


@pytest.mark.parametrize("r", [5.0, 9.0])
def test_touching_domes_are_split(r):
    img, gt = _domes(r)
    est = sg.estimate_seed_radius(img)
    assert (
        0.8 * r < est < 1.5 * r
    )  # a hemisphere's shading differs from a seed's; the factor is tuned on seeds
    seg = sg.segment_seeds(img)
    res = instance_precision_recall(seg.mask, gt)
    assert res.precision > 0.95 and res.recall > 0.95, res
    # A grey image is segmented by brightness alone (no colour cues).
    grey = sg.segment_seeds(img.max(axis=2))
    res = instance_precision_recall(grey.mask, gt)
    assert res.precision > 0.95 and res.recall > 0.95, res


def test_output_ids_contiguous_and_scores_in_range(tiny_panicle):
    img = tiny_panicle.load_left(tiny_panicle.frame_ids[3])
    seg = sg.segment_seeds(img)
    assert isinstance(seg, sg.Segmentation)
    assert seg.mask.dtype == np.int32 and seg.mask.shape == img.shape[:2]
    ids = np.unique(seg.mask)
    n = int(seg.mask.max())
    assert n > 20
    np.testing.assert_array_equal(ids, np.arange(0, n + 1))
    assert sorted(seg.scores) == list(range(1, n + 1))
    vals = np.array(list(seg.scores.values()))
    assert np.all((vals >= 0) & (vals <= 1)) and vals.std() > 0
    # Every instance is one connected piece.

    for i in range(1, n + 1, 7):
        assert ndi.label(seg.mask == i)[1] == 1
    # min_score drops low-confidence instances and renumbers the rest.
    cut = float(np.median(vals))
    hi = sg.segment_seeds(img, sg.SegmentConfig(min_score=cut))
    assert int(hi.mask.max()) == int(np.sum(vals >= cut)) == len(hi.scores)
    assert min(hi.scores.values()) >= cut


def test_empty_and_bad_images():
    black = np.zeros((40, 50, 3), dtype=np.uint8)
    seg = sg.segment_seeds(black)
    assert seg.mask.shape == (40, 50) and not seg.mask.any() and seg.scores == {}
    with pytest.raises(ValueError, match="uint8"):
        sg.segment_seeds(black.astype(np.float32))
    with pytest.raises(ValueError, match="RGB"):
        sg.segment_seeds(np.zeros((4, 4, 4), dtype=np.uint8))
    with pytest.raises(ValueError, match="no foreground"):
        sg.estimate_seed_radius(black)
    with pytest.raises(ValueError, match="core_rel"):
        sg.SegmentConfig(core_rel=1.5)
    with pytest.raises(ValueError, match="seed_radius_px"):
        sg.SegmentConfig(seed_radius_px=0)


# ------------------------------------------------------------------ segmenter on synthetic panicles


def _quality(panicle, frames, config=None):
    """Mean precision, recall (all GT) and recall of GT instances >= 1/4 of a full seed, over frames."""
    out = []
    for fid in frames:
        gt = panicle.load_mask(fid)
        seg = sg.segment_seeds(panicle.load_left(fid), config)
        _ids, areas = np.unique(gt[gt > 0], return_counts=True)
        quarter = 0.25 * np.percentile(areas, 90)  # p90 area ~ a fully visible seed
        every = instance_precision_recall(seg.mask, gt)
        big = instance_precision_recall(seg.mask, gt, min_gt_area=quarter)
        out.append((every.precision, every.recall, big.precision, big.recall))
    return np.array(out).mean(axis=0)


@pytest.fixture(scope="module")
def small_panicle(tmp_path_factory):
    """One small-tier panicle (640x480, seed 1: variety redlan) with 6 views instead of 48.

    The pose spacing is scaled so the ring radius, hence the camera distance,
    focal length and seed size in pixels, are those of the small tier (~7 s).
    """
    tier = synth.TIERS["small"]
    few = replace(tier, n_views=6, pose_spacing_m=tier.pose_spacing_m * tier.n_views / 6)
    config = replace(synth.make_config("small", n_panicles=1, seed=1), tier=few)
    out = tmp_path_factory.mktemp("small_few") / "data"
    synth.synth_dataset(out, config)
    return load_panicle(out / "p000")


def test_segmenter_quality_on_tiny(tiny_panicle):
    """Frozen floors.  Measured with the defaults on tiny p000 (seed 0, kafir)
    frames 0, 4, 8, 12: precision 0.85, recall 0.52, recall of >= 1/4-seed
    instances 0.85 (all tiers: module docstring of reconstruct.segment).
    The floors are those minus ~0.1."""
    p, r_all, _p_big, r_big = _quality(tiny_panicle, tiny_panicle.frame_ids[::4])
    log.info("tiny: precision %.3f recall %.3f recall(>=1/4 seed) %.3f", p, r_all, r_big)
    assert p >= 0.75
    assert r_big >= 0.75
    assert r_all >= 0.4


def test_segmenter_quality_on_small(small_panicle):
    """Frozen floors.  Measured on the 6-view small panicle (seed 1, redlan),
    frames 0, 2, 4: precision 0.95, recall 0.54, recall(>= 1/4 seed) 0.93."""
    p, r_all, _p_big, r_big = _quality(small_panicle, small_panicle.frame_ids[::2])
    log.info("small: precision %.3f recall %.3f recall(>=1/4 seed) %.3f", p, r_all, r_big)
    assert p >= 0.85
    assert r_big >= 0.8
    assert r_all >= 0.4


def test_confidence_ranks_true_seeds_higher(tiny_panicle):
    """Matched instances score higher on average than unmatched ones."""
    tp, fp = [], []
    for fid in tiny_panicle.frame_ids[::4]:
        seg = sg.segment_seeds(tiny_panicle.load_left(fid))
        pid, _pa, _gid, _ga, iou = instance_iou(seg.mask, tiny_panicle.load_mask(fid))
        hit = (iou >= 0.5).any(axis=1)
        s = np.array([seg.scores[int(i)] for i in pid])
        tp.extend(s[hit])
        fp.extend(s[~hit])
    assert len(fp) > 0 and np.mean(tp) > np.mean(fp) + 0.1


def test_seed_radius_estimate_on_synthetic_frames(tiny_panicle, small_panicle):
    for panicle in (tiny_panicle, small_panicle):
        fid = panicle.frame_ids[0]
        _ids, areas = np.unique(panicle.load_mask(fid)[panicle.load_mask(fid) > 0], return_counts=True)
        r_gt = np.sqrt(np.percentile(areas, 90) / np.pi)
        r = sg.estimate_seed_radius(panicle.load_left(fid))
        assert 0.75 * r_gt < r < 1.3 * r_gt, (r, r_gt)


# ------------------------------------------------------------------ dataset masks


def test_frame_instances_uses_dataset_masks(tiny_panicle):
    fid = tiny_panicle.frame_ids[2]
    seg = sg.frame_instances(tiny_panicle, fid)
    gt = tiny_panicle.load_mask(fid)
    np.testing.assert_array_equal(seg.mask, gt)
    assert seg.mask.dtype == np.int32
    assert sorted(seg.scores) == [int(i) for i in np.unique(gt) if i]
    assert all(v == 1.0 for v in seg.scores.values())  # synthetic score files say 1.0
    forced = sg.frame_instances(tiny_panicle, fid, sg.SegmentConfig(use_dataset_masks=False))
    np.testing.assert_array_equal(forced.mask, sg.segment_seeds(tiny_panicle.load_left(fid)).mask)


def test_frame_instances_without_masks_runs_segmenter(tmp_path, tiny_panicle):
    root = tmp_path / tiny_panicle.id
    shutil.copytree(tiny_panicle.root, root, ignore=shutil.ignore_patterns("masks", "scores", "gt"))
    bare = load_panicle(root)
    assert not bare.has_masks
    fid = bare.frame_ids[0]
    seg = sg.frame_instances(bare, fid)
    ref = sg.segment_seeds(bare.load_left(fid))
    np.testing.assert_array_equal(seg.mask, ref.mask)
    assert seg.scores == ref.scores


def test_frame_instances_scores_must_cover_the_mask(tmp_path, tiny_panicle):
    root = tmp_path / tiny_panicle.id
    shutil.copytree(tiny_panicle.root, root, ignore=shutil.ignore_patterns("gt"))
    fid = tiny_panicle.frame_ids[0]
    ids = [int(i) for i in np.unique(tiny_panicle.load_mask(fid)) if i]
    (root / "scores" / f"{fid}.json").write_text("{" + ", ".join(f'"{i}": 0.5' for i in ids[1:]) + "}")
    with pytest.raises(DatasetError, match=rf"scores/{fid}\.json: no confidence for instance {ids[0]}"):
        sg.frame_instances(load_panicle(root), fid)
    (root / "scores" / f"{fid}.json").unlink()  # without a scores file every instance is 1.0
    seg = sg.frame_instances(load_panicle(root), fid)
    assert set(seg.scores.values()) == {1.0}


def test_scores_at_looks_up_each_points_instance():
    inst = np.array([0, 3, 4, 3, 7, -1])
    got = sg.scores_at(inst, {3: 0.25, 4: 1.0, 9: 0.5})
    assert got.dtype == np.float64
    np.testing.assert_array_equal(got, [0.0, 0.25, 1.0, 0.25, 0.0, 0.0])  # 7 has no score
    np.testing.assert_array_equal(sg.scores_at(inst, None), [0.0, 1.0, 1.0, 1.0, 1.0, 0.0])
    np.testing.assert_array_equal(sg.scores_at(inst, {}), np.zeros(6))
    np.testing.assert_array_equal(sg.scores_at(np.array([0]), {0: 0.7}), [0.0])  # background is no seed
    assert sg.scores_at(np.zeros(0, np.int64), {1: 0.5}).shape == (0,)
