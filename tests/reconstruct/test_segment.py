"""Tests of reconstruct.segment: instance matching metric, classical segmenter, dataset masks."""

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
from reconstruct.evaluate import PrecisionRecall, instance_iou, instance_precision_recall
from reconstruct.io import load_panicle

log = logging.getLogger(__name__)


# ------------------------------------------------------------------ metric


def _naive_precision_recall(pred, gt, thr):
    """Literal reference: IoU pair by pair with boolean masks, then count matches.

    Only valid where no instance has two candidates at IoU >= thr (always true
    for thr > 0.5); it asserts that, so a one-to-one matching is just a count.
    """
    pids = [i for i in np.unique(pred) if i != 0]
    gids = [j for j in np.unique(gt) if j != 0]
    cand = np.zeros((len(pids), len(gids)), dtype=bool)
    for a, i in enumerate(pids):
        for b, j in enumerate(gids):
            inter = np.logical_and(pred == i, gt == j).sum()
            union = np.logical_or(pred == i, gt == j).sum()
            cand[a, b] = inter / union >= thr
    assert cand.sum(axis=0).max(initial=0) <= 1 and cand.sum(axis=1).max(initial=0) <= 1
    m = int(cand.sum())
    return m / len(pids) if pids else 1.0, m / len(gids) if gids else 1.0, len(pids), len(gids)


def test_precision_recall_hand_built_example():
    gt = np.zeros((10, 12), dtype=np.int32)
    gt[0:4, 0:4] = 1  # 16 px
    gt[0:4, 6:10] = 2  # 16 px
    gt[6:10, 0:2] = 3  # 8 px
    gt[6:8, 8:10] = 4  # 4 px, missed
    pred = np.zeros_like(gt)
    pred[0:4, 0:4] = 7  # == gt 1: IoU 1
    pred[0:4, 6:8] = 8  # half of gt 2: IoU 8/16 = 0.5, matches at >= 0.5
    pred[6:8, 0:2] = 9  # half of gt 3: IoU 4/8 = 0.5
    pred[8:10, 0:2] = 10  # other half of gt 3: IoU 0.5, but gt 3 is taken (one-to-one)
    pred[6:10, 4:6] = 11  # on background: a false positive
    res = instance_precision_recall(pred, gt)
    assert res == (3 / 5, 3 / 4, 5, 4)
    assert isinstance(res, PrecisionRecall) and res.n_pred == 5
    # At a stricter threshold only the perfect match survives.
    assert instance_precision_recall(pred, gt, iou=0.6) == (1 / 5, 1 / 4, 5, 4)
    # Ignoring GT instances under 5 px drops gt 4 from recall.
    assert instance_precision_recall(pred, gt, min_gt_area=5) == (3 / 5, 3 / 3, 5, 3)
    # A prediction matched to an ignored instance is not counted either.
    pred2 = pred.copy()
    pred2[6:8, 8:10] = 12
    assert instance_precision_recall(pred2, gt, min_gt_area=5) == (3 / 5, 1.0, 5, 3)
    assert instance_precision_recall(pred2, gt) == (4 / 6, 1.0, 6, 4)
    # Degenerate cases.
    empty = np.zeros_like(gt)
    assert instance_precision_recall(empty, gt) == (1.0, 0.0, 0, 4)
    assert instance_precision_recall(pred, empty) == (0.0, 1.0, 5, 0)
    assert instance_precision_recall(gt, gt) == (1.0, 1.0, 4, 4)


def test_a_prediction_covering_two_instances_matches_one():
    """IoU exactly 0.5 with two instances (the prediction is their union): one match, one-to-one."""
    gt = np.zeros((2, 8), dtype=np.int32)
    gt[0, 0:2], gt[0, 2:4] = 1, 2
    pred = np.zeros_like(gt)
    pred[0, 0:4] = 5
    assert instance_precision_recall(pred, gt) == (1.0, 0.5, 1, 2)
    pid, parea, gid, garea, iou = instance_iou(pred, gt)
    np.testing.assert_array_equal(pid, [5])
    np.testing.assert_array_equal(gid, [1, 2])
    np.testing.assert_allclose(iou, [[0.5, 0.5]])
    assert parea.tolist() == [4] and garea.tolist() == [2, 2]


@pytest.mark.parametrize("thr", [0.5, 0.6, 0.75])
def test_precision_recall_matches_naive_reference(thr):
    rng = np.random.default_rng(11)
    h, w = 64, 80
    gt = np.zeros((h, w), dtype=np.int32)
    for k in range(1, 25):
        y, x = rng.integers(0, h - 9), rng.integers(0, w - 9)
        gt[y : y + rng.integers(4, 10), x : x + rng.integers(4, 10)] = k
    pred = np.zeros_like(gt)
    shift = rng.integers(-1, 2, size=(40, 2))
    for k in range(1, 40):  # jittered copies of GT boxes plus random boxes
        if k < 25 and (gt == k).any():
            ys, xs = np.nonzero(gt == k)
            ys = np.clip(ys + shift[k, 0], 0, h - 1)
            xs = np.clip(xs + shift[k, 1], 0, w - 1)
            pred[ys, xs] = 100 + k
        else:
            y, x = rng.integers(0, h - 6), rng.integers(0, w - 6)
            pred[y : y + 5, x : x + 5] = 100 + k
    if thr == 0.5:  # ties are possible only at exactly 0.5; skip cases the naive oracle cannot decide
        thr = 0.5000001
    got = instance_precision_recall(pred, gt, iou=thr)
    want = _naive_precision_recall(pred, gt, thr)
    assert got == pytest.approx(want)
    assert 0 < got.precision < 1 and 0 < got.recall < 1, got


def test_metric_rejects_bad_masks():
    a = np.zeros((4, 4), dtype=np.int32)
    with pytest.raises(ValueError, match="differ in shape"):
        instance_precision_recall(a, np.zeros((4, 5), dtype=np.int32))
    with pytest.raises(ValueError, match="integer instance ids"):
        instance_precision_recall(a.astype(float), a)
    with pytest.raises(ValueError, match="negative ids"):
        instance_precision_recall(a - 1, a)
    with pytest.raises(ValueError, match=r"iou threshold must be in \(0, 1\]"):
        instance_precision_recall(a, a, iou=0)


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
