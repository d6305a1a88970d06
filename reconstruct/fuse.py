"""Fusion: one coloured world cloud from per-frame clouds and their poses.

The fused cloud is voxel-downsampled at 0.25 mm by default, about 1/13 of a
seed diameter: at the tiers' ~0.25 mm ground sampling distance a seed keeps
roughly its pixel resolution, while the many overlapping views of each
surface patch collapse to about one point per voxel.

Two ways to reduce a voxel (``FuseConfig.mode``):

``"mean"`` (default, as Open3D's ``voxel_down_sample``)
    the mean position and colour of every point in the voxel; the voxel's
    frame id is the frame that contributed most of its points (ties: the
    lower frame index), its instance that frame's first point's instance.
    Well-registered frames merge into one surface; misregistered ones stay
    apart as duplicated, offset surfaces, which the render-based score sees.
``"first"``
    the first point of the voxel in frame order, unchanged. Beware: with
    this mode a camera's own points survive more often the worse the
    registration (fewer voxels are shared with earlier frames), which flatters
    bad poses under a score that renders each camera's own points.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from reconstruct.camera import transform
from reconstruct.check import InputError


@dataclass(frozen=True)
class FuseConfig:
    """Fusion settings."""

    voxel_m: float = 0.00025
    """Voxel edge for downsampling, metres (0 = keep every point)."""
    mode: str = "mean"
    """How a voxel is reduced: ``"mean"`` or ``"first"`` (see the module docstring)."""

    def __post_init__(self) -> None:
        """Refuse an unknown ``mode``."""
        if self.mode not in ("mean", "first"):
            raise InputError(f"FuseConfig.mode must be 'mean' or 'first'; got {self.mode!r}")


@dataclass(frozen=True)
class FusedCloud:
    """A fused world cloud.

    points : (n, 3) float32 world metres; colors : (n, 3) uint8; frame : (n,) int32
    index of the contributing frame; instance : (n,) int32 seed instance id in
    that frame (0 = not a seed point).
    """

    points: np.ndarray
    colors: np.ndarray
    frame: np.ndarray
    instance: np.ndarray

    def __len__(self) -> int:
        """Number of points."""
        return len(self.points)

    @functools.cached_property
    def seed_cloud(self) -> FusedCloud:
        """The seed points of the cloud (``instance > 0``), in cloud order.

        Computed once per cloud: counting, the ground-truth errors and the run folder's
        ``seed_cloud.ply`` all read it.
        """
        keep = self.instance > 0
        return FusedCloud(self.points[keep], self.colors[keep], self.frame[keep], self.instance[keep])


def voxel_keys(points: np.ndarray, voxel: float) -> np.ndarray:
    """(n,) int64 linear voxel index of each point (voxels of edge ``voxel`` metres)."""
    q = np.array(points, dtype=np.float64)  # a copy, then in place: the cloud can be millions of points
    q /= voxel
    np.floor(q, out=q)
    keys = q.astype(np.int64)
    del q
    keys -= keys.min(axis=0)
    dims = keys.max(axis=0) + 1
    if np.prod(dims.astype(np.float64)) >= 2**62:
        raise InputError(f"cloud extent {dims * voxel} m is too large for {voxel} m voxels")
    return (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]


def voxel_first(points: np.ndarray, voxel: float) -> np.ndarray:
    """Indices (sorted) of the first point in each occupied voxel of edge ``voxel``."""
    if voxel <= 0 or len(points) == 0:
        return np.arange(len(points))
    _, first = np.unique(voxel_keys(points, voxel), return_index=True)
    return np.sort(first)


def voxel_mean(
    points: np.ndarray, colors: np.ndarray, frame: np.ndarray, instance: np.ndarray, voxel: float
) -> FusedCloud:
    """Mean position and colour per voxel; majority frame (ties: lower index) and its first instance.

    Voxels come out in increasing voxel-index order.
    """
    keys = voxel_keys(points, voxel)
    frame = np.asarray(frame)
    if len(frame) < 2 or np.all(frame[1:] >= frame[:-1]):  # frames in input order (as fuse makes them)
        order = np.argsort(keys, kind="stable")  # the same order as the lexsort below, one key
    else:
        order = np.lexsort((np.arange(len(keys)), frame, keys))  # by voxel, then frame, then input order
    k, f = keys[order], frame[order]
    new_vox = np.concatenate([[True], k[1:] != k[:-1]]) if len(k) else np.zeros(0, bool)
    vox = np.cumsum(new_vox) - 1
    n_vox = int(new_vox.sum())
    cnt = np.bincount(vox, minlength=n_vox).astype(np.float64)
    P = _voxel_means(points[order], vox, cnt)
    C = _voxel_means(colors[order], vox, cnt)
    # runs of equal (voxel, frame): their length is that frame's share of the voxel
    start = np.concatenate([[True], (k[1:] != k[:-1]) | (f[1:] != f[:-1])])
    run_idx = np.nonzero(start)[0]
    run_len = np.diff(np.concatenate([run_idx, [len(k)]]))
    run_vox = vox[run_idx]
    # best run per voxel: longest, then lowest frame (runs are already in frame order within a voxel)
    best = np.lexsort((np.arange(len(run_idx)), -run_len, run_vox))
    first_of_vox = np.concatenate([[True], run_vox[best][1:] != run_vox[best][:-1]])
    chosen = run_idx[best[first_of_vox]]
    return FusedCloud(
        P.astype(np.float32),
        np.clip(np.rint(C), 0, 255).astype(np.uint8),
        f[chosen].astype(np.int32),
        instance[order][chosen].astype(np.int32),
    )


def _voxel_means(values: np.ndarray, vox: np.ndarray, cnt: np.ndarray) -> np.ndarray:
    """(n_vox, 3) float64 mean of ``values`` (m, 3) per voxel ``vox`` (m,) of ``cnt`` (n_vox,) points.

    The sums are float64 ``bincount`` s, one per column.
    """
    n_vox = len(cnt)
    sums = [np.bincount(vox, weights=values[:, d].astype(np.float64), minlength=n_vox) for d in range(3)]
    return np.stack(sums, 1) / cnt[:, None]


def fuse(frames: Sequence, poses: np.ndarray, config: FuseConfig | None = None) -> FusedCloud:
    """Transform every frame cloud into the world with its pose and voxel-downsample.

    Parameters
    ----------
    frames : sequence of frame clouds with ``points`` (m, 3) camera-frame metres,
        ``colors`` (m, 3) uint8 and ``instance`` (m,) int; frame i pairs with ``poses[i]``.
    poses : (n, 4, 4) camera-to-world poses.
    """
    config = config or FuseConfig()
    if len(frames) != len(poses):
        raise InputError(f"{len(frames)} frame clouds but {len(poses)} poses")
    pts, cols, fr, inst = [], [], [], []
    for i, (f, T) in enumerate(zip(frames, poses)):
        if len(f.points) == 0:
            continue
        pts.append(transform(T, f.points).astype(np.float32))
        cols.append(np.asarray(f.colors, dtype=np.uint8))
        fr.append(np.full(len(f.points), i, dtype=np.int32))
        inst.append(np.asarray(f.instance, dtype=np.int32))
    if not pts:
        raise InputError("no frame has any valid 3D point: nothing to fuse")
    P, C, F, N = np.concatenate(pts), np.concatenate(cols), np.concatenate(fr), np.concatenate(inst)
    if config.mode == "mean" and config.voxel_m > 0:
        return voxel_mean(P, C, F, N, config.voxel_m)
    keep = voxel_first(P, config.voxel_m)
    return FusedCloud(P[keep], C[keep], F[keep], N[keep])


def grouped_median(values: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(groups, medians)``: the sorted distinct ``labels`` and ``np.median`` of ``values`` over each.

    values, labels : (n,) arrays.  One sort for all groups; for an even count the median is the mean of
    the two middle values, as ``np.median`` gives it.
    """
    v = np.asarray(values, dtype=np.float64)
    g = np.asarray(labels)
    order = np.lexsort((v, g))
    groups, start, counts = np.unique(g[order], return_index=True, return_counts=True)
    vs = v[order]
    lo, hi = start + (counts - 1) // 2, start + counts // 2
    return groups, np.where(counts % 2 == 1, vs[lo], 0.5 * (vs[lo] + vs[hi]))


def seed_centres(frames: Sequence, poses: np.ndarray, *, min_points: int = 5) -> dict[str, np.ndarray]:
    """Per-frame 3D seed centres in the world (the rows of ``seeds.csv``).

    A camera sees only the front cap of a seed, whose mean depth lies
    ``2/3 r`` in front of the centre (mean of ``sqrt(r^2 - rho^2)`` over the
    seed's disc in the image). So the centre is the cap's median point pushed
    back along the viewing ray by ``2/3 r``, with ``r = sqrt(2 * mean lateral
    squared distance)`` estimated from the cap's own spread (a disc of radius r
    has mean squared radius r^2 / 2). Centres of one seed seen from opposite
    sides then agree instead of sitting a seed diameter apart.

    Returns columns ``frame`` (int), ``instance`` (int), ``xyz`` (k, 3) float64,
    ``score`` (float) and ``radius`` (m, estimated) for instances with at
    least ``min_points`` points.
    """
    rows_f, rows_i, rows_x, rows_s, rows_r = [], [], [], [], []
    for i, (f, T) in enumerate(zip(frames, poses)):
        inst = np.asarray(f.instance)
        sel = inst > 0
        if not np.any(sel):
            continue
        ids = inst[sel]
        P = np.asarray(f.points, dtype=np.float64)[sel]
        S = np.asarray(f.score, dtype=np.float64)[sel]
        order = np.argsort(ids, kind="stable")
        ids, P, S = ids[order], P[order], S[order]
        uniq, start, counts = np.unique(ids, return_index=True, return_counts=True)
        ok = counts >= min_points
        if not ok.any():
            continue
        seg = np.repeat(np.arange(len(uniq)), counts)  # instance slot of each (sorted) point
        centre = np.stack(
            [grouped_median(P[:, d], seg)[1] for d in range(3)], axis=1
        )  # per-coordinate medians
        ray = centre / np.linalg.norm(centre, axis=1, keepdims=True)
        rel = P - centre[seg]
        lateral = rel - np.einsum("ij,ij->i", rel, ray[seg])[:, None] * ray[seg]
        r_est = np.sqrt(2.0 * np.bincount(seg, np.einsum("ij,ij->i", lateral, lateral), len(uniq)) / counts)
        centre = centre + ray * ((2.0 / 3.0) * r_est)[:, None]
        rows_r.append(r_est[ok])
        rows_f.append(np.full(int(ok.sum()), i))
        rows_i.append(uniq[ok].astype(np.int64))
        rows_x.append(transform(T, centre[ok]))
        rows_s.append(S[start[ok]])
    cat = lambda rows, dtype: np.concatenate(rows).astype(dtype) if rows else np.zeros(0, dtype)  # noqa: E731
    return {
        "frame": cat(rows_f, np.int64),
        "instance": cat(rows_i, np.int64),
        "xyz": np.concatenate(rows_x).astype(np.float64) if rows_x else np.zeros((0, 3)),
        "score": cat(rows_s, np.float64),
        "radius": cat(rows_r, np.float64),
    }
