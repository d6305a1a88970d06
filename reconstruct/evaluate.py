"""Errors against the synthetic ground truth: poses, the seed surface, and seed instance masks.

:func:`gt_errors` is what a run records in ``pose_error.json`` when its
panicle has ground truth (``gt/``): the pose error after the best rigid
alignment (:func:`pose_errors`) and the Chamfer distance of the reconstructed
seed points to the ground-truth seed surface (:func:`gt_seed_surface`).
:func:`instance_precision_recall` scores a seed segmentation against
ground-truth instance masks.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import NamedTuple

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from reconstruct import camera as cam
from reconstruct.check import InputError
from reconstruct.fuse import FusedCloud
from reconstruct.io import Panicle, load_panicle

GT_ERROR_FIELDS = ("trans_mm_median", "trans_mm_p90", "rot_deg_median", "rot_deg_p90", "chamfer_mm")
"""The keys of :func:`gt_errors` (``pose_error.json``), in the order tables carry them: the pose error's
median and 90th percentile in millimetres and degrees (:func:`pose_errors`), and the Chamfer distance
in millimetres."""


def camera_errors(est: np.ndarray, true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each camera's pose error after the best global rigid alignment of ``est`` onto ``true``.

    est, true : (n, 4, 4) camera-to-world, n >= 3, in the same frame order.  The alignment A is
    Umeyama (no scale) of the estimated onto the true camera centres; then for each frame the
    translation error is the centre distance and the rotation error the angle of
    ``R_true.T @ (A @ T_est).R``.
    Returns the (n,) translation errors in millimetres and the (n,) rotation errors in degrees.
    """
    est = np.asarray(est, dtype=np.float64)
    true = np.asarray(true, dtype=np.float64)
    if est.shape != true.shape or est.ndim != 3 or est.shape[1:] != (4, 4) or len(est) < 3:
        raise InputError(
            f"est and true must be (n, 4, 4) of one shape with n >= 3; got {est.shape} and {true.shape}"
        )
    A = cam.umeyama(est[:, :3, 3], true[:, :3, 3])
    aligned = np.einsum("ab,nbc->nac", A, est)
    d = np.array([cam.pose_difference(a, t) for a, t in zip(aligned, true)])
    return d[:, 0] * 1000.0, np.degrees(d[:, 1])


def pose_errors(est: np.ndarray, true: np.ndarray) -> dict[str, float]:
    """Summary of :func:`camera_errors`: ``trans_mm_median``, ``trans_mm_p90`` (millimetres) and
    ``rot_deg_median``, ``rot_deg_p90`` (degrees) over the cameras."""
    t_mm, r_deg = camera_errors(est, true)
    return {
        "trans_mm_median": float(np.median(t_mm)),
        "trans_mm_p90": float(np.percentile(t_mm, 90)),
        "rot_deg_median": float(np.median(r_deg)),
        "rot_deg_p90": float(np.percentile(r_deg, 90)),
    }


def gt_seed_surface(panicle: Panicle) -> np.ndarray:
    """(m, 3) world points of the GT seed surface.

    The GT depth inside the GT seed masks, back-projected with the true poses.

    Cached per panicle folder (the noise harness asks for it once per scale and trial); read-only.
    """
    return _gt_seed_surface(str(panicle.root))


@functools.lru_cache(maxsize=4)
def _gt_seed_surface(root: str) -> np.ndarray:
    """:func:`gt_seed_surface` of the panicle folder ``root``, cached by path."""
    panicle = load_panicle(Path(root), require_right=False)
    true = panicle.load_gt_poses()
    gt_pts = []
    for k, fid in enumerate(panicle.frame_ids):
        if not panicle.depth_gt_path(fid).is_file():
            continue
        depth = panicle.load_gt_depth(fid)
        if panicle.mask_path(fid).is_file():  # the seed pixels only, in the row-major order of the frame
            rows, cols = np.nonzero(panicle.load_mask(fid) > 0)
            z = depth[rows, cols].astype(np.float64)
            ok = np.isfinite(z) & (z > 0)
            pts = cam.backproject_pixels(rows[ok], cols[ok], z[ok], panicle.calib.K_left)
        else:
            pts, _ = cam.backproject_depth(depth, panicle.calib.K_left)
        gt_pts.append(cam.transform(true[k], pts))
    G = np.concatenate(gt_pts) if gt_pts else np.zeros((0, 3))
    G.setflags(write=False)
    return G


def gt_errors(
    panicle: Panicle, poses: np.ndarray, cloud: FusedCloud, *, max_points: int = 200_000, seed: int = 0
) -> dict:
    """Pose error against ``gt/poses_true.json`` and the cloud's Chamfer distance to the GT seed surfaces.

    The GT seed surface is every GT-depth pixel inside a GT seed mask,
    back-projected with the true pose. The reconstructed seed points are
    mapped into the true world frame with the best rigid alignment of the
    estimated onto the true camera centres (the same alignment the pose error
    uses), then ``chamfer_mm`` = mean of the two directed mean nearest-neighbour
    distances, in millimetres (both sides subsampled to ``max_points``, seeded).
    """
    true = panicle.load_gt_poses()
    err = pose_errors(poses, true)
    A = cam.umeyama(poses[:, :3, 3], true[:, :3, 3])
    rng = np.random.default_rng(seed)
    G = gt_seed_surface(panicle)
    rec = cloud.seed_cloud.points.astype(np.float64)
    if len(G) and len(rec):
        G = G[rng.permutation(len(G))[:max_points]]
        R = cam.transform(A, rec[rng.permutation(len(rec))[:max_points]])
        d1 = cKDTree(G).query(R)[0].mean()
        d2 = cKDTree(R).query(G)[0].mean()
        err["chamfer_mm"] = float(0.5 * (d1 + d2) * 1000.0)
    else:
        err["chamfer_mm"] = float("nan")
    return err


class PrecisionRecall(NamedTuple):
    """Instance detection quality at one IoU threshold."""

    precision: float
    """Matched predictions / predictions (1.0 when there are none)."""
    recall: float
    """Matched ground-truth instances / ground-truth instances (1.0 when there are none)."""
    n_pred: int
    """Number of predicted instances counted."""
    n_gt: int
    """Number of ground-truth instances counted."""


def instance_iou(
    pred_mask: np.ndarray, gt_mask: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """IoU of every overlapping (prediction, ground truth) pair, from a contingency table.

    Returns ``(pred_ids (p,), pred_areas (p,), gt_ids (g,), gt_areas (g,), iou (p, g) float64)``
    over the ids > 0 of each mask.
    """
    pred = np.asarray(pred_mask)
    gt = np.asarray(gt_mask)
    if pred.shape != gt.shape:
        raise InputError(f"pred_mask and gt_mask differ in shape: {pred.shape} vs {gt.shape}")
    for name, m in (("pred_mask", pred), ("gt_mask", gt)):
        if not np.issubdtype(m.dtype, np.integer):
            raise InputError(f"{name} must hold integer instance ids; got dtype {m.dtype}")
        if m.size and m.min() < 0:
            raise InputError(f"{name} holds negative ids; 0 is background, instances are >= 1")
    pred = pred.ravel().astype(np.int64)
    gt = gt.ravel().astype(np.int64)
    pid, parea = np.unique(pred[pred > 0], return_counts=True)
    gid, garea = np.unique(gt[gt > 0], return_counts=True)
    iou = np.zeros((len(pid), len(gid)))
    both = (pred > 0) & (gt > 0)
    if both.any():
        pairs, inter = np.unique(np.stack([pred[both], gt[both]]), axis=1, return_counts=True)
        pi = np.searchsorted(pid, pairs[0])
        gi = np.searchsorted(gid, pairs[1])
        iou[pi, gi] = inter / (parea[pi] + garea[gi] - inter)
    return pid, parea, gid, garea, iou


def instance_precision_recall(
    pred_mask: np.ndarray, gt_mask: np.ndarray, iou: float = 0.5, *, min_gt_area: int = 0
) -> PrecisionRecall:
    """Instance precision and recall with one-to-one matching at ``IoU >= iou``.

    Pairs with IoU >= ``iou`` are matched one-to-one maximising the number of
    matches (then the total IoU) with ``scipy.optimize.linear_sum_assignment``
    (at ``iou > 0.5`` every instance has at most one candidate anyway).

    pred_mask, gt_mask : (h, w) int instance ids, 0 = background.
    iou : matching threshold in (0, 1].
    min_gt_area : ground-truth instances smaller than this (pixels) are ignored:
        not counted in recall, and a prediction matched to one is not counted
        either (COCO-style "ignore" regions).  0 counts every instance.

    Returns :class:`PrecisionRecall`.
    """
    if not 0 < iou <= 1:
        raise InputError(f"iou threshold must be in (0, 1]; got {iou}")
    pid, _pa, _gid, garea, table = instance_iou(pred_mask, gt_mask)
    cand = table >= iou
    rows = np.nonzero(cand.any(axis=1))[0]
    cols = np.nonzero(cand.any(axis=0))[0]
    matched_gt = np.zeros(0, dtype=np.int64)
    if len(rows):
        sub = table[np.ix_(rows, cols)]
        ok = sub >= iou
        # Each match is worth 1 plus its IoU as a tie-break (< 1): maximises matches first.
        weight = np.where(ok, 1.0 + sub, 0.0)
        r, c = linear_sum_assignment(weight, maximize=True)
        good = ok[r, c]
        matched_gt = cols[c[good]]
    ignored = garea < min_gt_area
    n_ignored_matches = int(ignored[matched_gt].sum())
    n_match = len(matched_gt) - n_ignored_matches
    n_pred = len(pid) - n_ignored_matches
    n_gt = int((~ignored).sum())
    precision = n_match / n_pred if n_pred else 1.0
    recall = n_match / n_gt if n_gt else 1.0
    return PrecisionRecall(float(precision), float(recall), int(n_pred), int(n_gt))
