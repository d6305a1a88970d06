"""Tests of reconstruct.evaluate: instance precision / recall against a naive reference, pose errors."""

from __future__ import annotations

import numpy as np
import pytest

from reconstruct import camera as cam
from reconstruct.evaluate import PrecisionRecall, instance_iou, instance_precision_recall, pose_errors

# ------------------------------------------------------------------ instance matching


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


# ------------------------------------------------------------------ pose errors


def test_pose_errors_are_invariant_to_a_global_rigid_motion(ring_poses):
    truth = np.concatenate([ring_poses(8, z=-0.01), ring_poses(8, z=0.01, phase=0.2)])
    A = cam.small_transform([0.3, -0.2, 1.0], [0.5, -1.0, 2.0])
    moved = np.einsum("ab,nbc->nac", A, truth)
    e = pose_errors(moved, truth)
    assert max(e.values()) < 1e-6
    # A known per-frame error: every camera rotated by 0.2 deg about its centre.
    rot = np.stack([T @ cam.small_transform([0.0, np.deg2rad(0.2), 0.0], [0, 0, 0]) for T in truth])
    e = pose_errors(rot, truth)
    assert e["trans_mm_median"] < 1e-6
    assert e["rot_deg_median"] == pytest.approx(0.2, abs=1e-6) and e["rot_deg_p90"] == pytest.approx(
        0.2, abs=1e-6
    )
    with pytest.raises(ValueError, match="n >= 3"):
        pose_errors(truth[:2], truth[:2])
