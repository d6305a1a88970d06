"""Fusion and per-frame seed centres, against naive references and closed-form geometry."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial import cKDTree

from reconstruct import camera as cam
from reconstruct.fuse import (
    FuseConfig,
    FusedCloud,
    fuse,
    grouped_median,
    seed_centres,
    voxel_first,
    voxel_mean,
)


def test_voxel_first_matches_naive():
    rng = np.random.default_rng(0)
    P = rng.uniform(-0.01, 0.01, size=(3000, 3))
    got = voxel_first(P, 0.002)
    seen, want = set(), []
    for i, p in enumerate(P):  # naive: first point of each voxel, in input order
        k = tuple(np.floor(p / 0.002).astype(int))
        if k not in seen:
            seen.add(k)
            want.append(i)
    assert got.tolist() == want


def _frame(points, instance, colors=None):
    n = len(points)
    return SimpleNamespace(
        points=np.asarray(points, np.float32),
        colors=np.zeros((n, 3), np.uint8) if colors is None else colors,
        instance=np.asarray(instance, np.int32),
        score=np.ones(n, np.float32),
    )


def test_fuse_transforms_and_keeps_frame_ids():
    a = _frame([[0, 0, 0.1], [0.001, 0, 0.1]], [1, 0])
    b = _frame([[0, 0, 0.1]], [3])
    T = cam.rigid(None, [0.5, 0, 0])
    out = fuse([a, b], np.stack([np.eye(4), T]), FuseConfig(voxel_m=0))
    np.testing.assert_allclose(out.points[2], [0.5, 0, 0.1], atol=1e-7)
    assert out.frame.tolist() == [0, 0, 1] and out.instance.tolist() == [1, 0, 3]
    with pytest.raises(ValueError, match="2 frame clouds but 1 poses"):
        fuse([a, b], np.eye(4)[None])


def test_seed_centre_from_visible_cap_of_a_sphere():
    """The front cap of a sphere seen by a camera gives back the sphere's centre."""
    r, zc = 0.00165, 0.06
    u, v = np.meshgrid(np.arange(320.0), np.arange(240.0))
    d = np.stack([(u - 160) / 300, (v - 120) / 300, np.ones_like(u)], -1).reshape(-1, 3)
    c = np.array([0.002, -0.001, zc])
    # ray-sphere intersection, closed form: t^2 |d|^2 - 2 t d.c + |c|^2 - r^2 = 0
    a_, b_, c_ = np.sum(d * d, 1), -2 * d @ c, c @ c - r * r
    disc = b_ * b_ - 4 * a_ * c_
    hit = disc > 0
    t = (-b_[hit] - np.sqrt(disc[hit])) / (2 * a_[hit])
    pts = d[hit] * t[:, None]
    T = cam.small_transform([0.1, 0.2, -0.3], [0.3, 0.1, 0.2])
    out = seed_centres([_frame(pts, np.full(len(pts), 7))], T[None])
    want = cam.transform(T, c[None])[0]
    assert out["instance"].tolist() == [7]
    assert np.linalg.norm(out["xyz"][0] - want) < 0.1 * r
    assert out["radius"][0] == pytest.approx(r, rel=0.1)


def test_grouped_median_is_numpy_median_per_group():
    rng = np.random.default_rng(11)
    labels = rng.integers(-2, 40, 2000)  # odd and even group sizes, one-element groups likely
    values = np.round(rng.normal(0, 1, 2000), 1)  # repeated values
    groups, med = grouped_median(values, labels)
    assert groups.tolist() == sorted(set(labels.tolist()))
    np.testing.assert_array_equal(med, [np.median(values[labels == g]) for g in groups])


def _seed_centres_reference(frames, poses, min_points=5):
    """seed_centres seed by seed, as its docstring reads."""
    rows = []
    for i, (f, T) in enumerate(zip(frames, poses)):
        P, inst, S = np.asarray(f.points, np.float64), np.asarray(f.instance), np.asarray(f.score, np.float64)
        for u in np.unique(inst[inst > 0]):
            k = np.nonzero(inst == u)[0]
            if len(k) < min_points:
                continue
            cap = P[k]
            centre = np.median(cap, axis=0)
            ray = centre / np.linalg.norm(centre)
            lateral = (cap - centre) - np.outer((cap - centre) @ ray, ray)
            r = np.sqrt(2.0 * np.mean(np.sum(lateral**2, axis=1)))
            rows.append((i, int(u), cam.transform(T, (centre + ray * 2.0 / 3.0 * r)[None])[0], S[k[0]], r))
    return rows


def test_seed_centres_match_a_seed_by_seed_reference():
    rng = np.random.default_rng(5)
    frames, poses = [], []
    for i in range(4):
        n = 3000
        inst = rng.integers(0, 60, n) * (i != 2)  # frame 2 has no seeds
        inst[inst == 7] = 0 if i == 1 else 7
        pts = np.c_[rng.normal(0, 0.01, (n, 2)), rng.uniform(0.05, 0.07, n)]
        f = _frame(pts, inst)
        f.score = rng.uniform(0, 1, n).astype(np.float32)
        frames.append(f)
        poses.append(cam.small_transform(rng.normal(0, 0.3, 3), rng.normal(0, 0.1, 3)))
    frames[3].instance[frames[3].instance == 5] = np.where(
        np.arange(np.sum(frames[3].instance == 5)) < 3, 5, 0
    )  # 3 points: dropped
    got = seed_centres(frames, np.stack(poses))
    want = _seed_centres_reference(frames, poses)
    assert got["frame"].tolist() == [w[0] for w in want] and got["instance"].tolist() == [w[1] for w in want]
    np.testing.assert_allclose(got["xyz"], np.array([w[2] for w in want]), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(got["score"], np.array([w[3] for w in want]))
    np.testing.assert_allclose(got["radius"], np.array([w[4] for w in want]), rtol=1e-10)
    empty = seed_centres([_frame(np.zeros((0, 3)), np.zeros(0))], np.eye(4)[None])
    assert empty["xyz"].shape == (0, 3) and empty["frame"].dtype == np.int64


@pytest.mark.parametrize("frames_in_order", [False, True])
def test_voxel_mean_matches_naive(frames_in_order):
    rng = np.random.default_rng(1)
    n = 4000
    P = rng.uniform(0, 0.006, size=(n, 3))
    C = rng.integers(0, 256, size=(n, 3)).astype(np.uint8)
    F = rng.integers(0, 4, size=n).astype(np.int32)
    if frames_in_order:  # as fuse() concatenates them (a faster path)
        F = np.sort(F)
    N = rng.integers(0, 9, size=n).astype(np.int32)
    got = voxel_mean(P, C, F, N, 0.001)
    groups = {}
    for i in range(n):
        groups.setdefault(tuple(np.floor(P[i] / 0.001).astype(int)), []).append(i)
    assert len(got.points) == len(groups)

    tree = cKDTree(got.points.astype(np.float64))
    for idx in groups.values():
        mean = P[idx].mean(0)
        j = tree.query(mean)[1]
        np.testing.assert_allclose(got.points[j], mean, atol=1e-7)
        np.testing.assert_array_equal(got.colors[j], np.clip(np.rint(C[idx].astype(float).mean(0)), 0, 255))
        frames, counts = np.unique(F[idx], return_counts=True)
        major = frames[np.argmax(counts)]  # argmax takes the lowest frame among ties
        assert got.frame[j] == major
        assert got.instance[j] == N[[i for i in idx if F[i] == major][0]]


def test_seed_cloud_keeps_the_seed_points_in_order():
    cloud = FusedCloud(
        np.arange(12, dtype=np.float32).reshape(4, 3),
        np.arange(12, dtype=np.uint8).reshape(4, 3),
        np.array([0, 1, 1, 2], np.int32),
        np.array([5, 0, 2, 0], np.int32),
    )
    seeds = cloud.seed_cloud
    assert seeds is cloud.seed_cloud  # selected once
    np.testing.assert_array_equal(seeds.points, cloud.points[[0, 2]])
    np.testing.assert_array_equal(seeds.colors, cloud.colors[[0, 2]])
    np.testing.assert_array_equal(seeds.frame, [0, 1])
    np.testing.assert_array_equal(seeds.instance, [5, 2])
