"""Fusion: one coloured world cloud from per-frame clouds and their poses.

The fused cloud is voxel-downsampled: one point per occupied voxel, the point
of the voxel that comes first in frame order (so each output point is a real
measured point and keeps the id of the frame that contributed it, which the
leave-one-view-out score needs). The default voxel is 0.25 mm, about 1/13 of
a seed diameter: at the paper tier's ~0.25 mm ground sampling distance a seed
keeps roughly its pixel resolution, while the ~40 overlapping views of each
surface patch collapse to about one point per voxel.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from reconstruct.camera import transform


@dataclass(frozen=True)
class FuseConfig:
    """Fusion settings."""

    voxel_m: float = 0.00025
    """Voxel edge for downsampling, metres (0 = keep every point)."""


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
        return len(self.points)


def voxel_first(points: np.ndarray, voxel: float) -> np.ndarray:
    """Indices (sorted) of the first point in each occupied voxel of edge ``voxel``."""
    if voxel <= 0 or len(points) == 0:
        return np.arange(len(points))
    keys = np.floor(np.asarray(points, dtype=np.float64) / voxel).astype(np.int64)
    keys -= keys.min(axis=0)
    dims = keys.max(axis=0) + 1
    if np.prod(dims.astype(np.float64)) < 2**62:
        flat = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
        _, first = np.unique(flat, return_index=True)
    else:  # pragma: no cover - absurdly large extents
        _, first = np.unique(keys, axis=0, return_index=True)
    return np.sort(first)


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
        raise ValueError(f"{len(frames)} frame clouds but {len(poses)} poses")
    pts, cols, fr, inst = [], [], [], []
    for i, (f, T) in enumerate(zip(frames, poses)):
        if len(f.points) == 0:
            continue
        pts.append(transform(T, f.points).astype(np.float32))
        cols.append(np.asarray(f.colors, dtype=np.uint8))
        fr.append(np.full(len(f.points), i, dtype=np.int32))
        inst.append(np.asarray(f.instance, dtype=np.int32))
    if not pts:
        raise ValueError("no frame has any valid 3D point: nothing to fuse")
    P = np.concatenate(pts)
    keep = voxel_first(P, config.voxel_m)
    return FusedCloud(P[keep], np.concatenate(cols)[keep], np.concatenate(fr)[keep], np.concatenate(inst)[keep])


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
        for u, s0, c in zip(uniq, start, counts):
            if c < min_points:
                continue
            cap = P[s0 : s0 + c]
            centre = np.median(cap, axis=0)
            ray = centre / np.linalg.norm(centre)
            lateral = (cap - centre) - np.outer((cap - centre) @ ray, ray)
            r_est = float(np.sqrt(2.0 * np.mean(np.sum(lateral**2, axis=1))))
            centre = centre + ray * (2.0 / 3.0) * r_est
            rows_r.append(r_est)
            rows_f.append(i)
            rows_i.append(int(u))
            rows_x.append(transform(T, centre[None])[0])
            rows_s.append(float(S[s0]))
    return {
        "frame": np.asarray(rows_f, dtype=np.int64),
        "instance": np.asarray(rows_i, dtype=np.int64),
        "xyz": np.asarray(rows_x, dtype=np.float64).reshape(-1, 3),
        "score": np.asarray(rows_s, dtype=np.float64),
        "radius": np.asarray(rows_r, dtype=np.float64),
    }
