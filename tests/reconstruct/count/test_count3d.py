"""Tests for reconstruct.count (seed counting, the paper's Algorithm 1).

The oracle for `local_maxima` is `algorithm1_literal` below: a line-by-line
transcription of the paper's pseudocode (a ``while U`` loop), O(n^2).

How the CountConfig defaults were chosen (not a test; a sweep run once with
a lattice generator like `_cylinder_lattice`: 300 touching seeds 3.3 mm apart
on a 10 mm cylinder, 10 or 20 frames per seed, registration jitter 0.2, 0.3,
0.4 or 0.5 mm; mask points on whole seed spheres, on their outer hemispheres,
or absent (M = centres); per-frame centres scattered about the seed centre or
about its visible-cap centroid; 40 scenarios, count / true count averaged over
two lattices each):

    eps/R  min_samples  sigma/R  nms/R  M + centres   |count/true - 1|
                                                      jitter <= 0.3 mm   all
                                                      max     mean       max    mean
    1.0    2            0.5      1.2    no            0.167   0.066      0.50   0.108
    0.8    2            0.75     1.6    no            0.115   0.018      0.65   0.113
    0.6    2            0.75     1.6    no            0.035   0.009      0.31   0.044
    0.6    3            0.75     1.4    no            0.042   0.010      0.13   0.029
    0.6    3            0.75     1.6    no            0.032   0.006      0.14   0.025  <- default
    0.6    3            0.75     1.8    no            0.008   0.003      0.14   0.023
    0.6    3            0.5      1.4    yes           0.008   0.001      0.09   0.010

(R = seed radius; "M + centres" is ``cloud_with_centres``.)  eps = 1 R chains
the detections of touching seeds into large clusters, and inside a cluster
the surface mask points of touching seeds merge into one density peak (the
contact region is near both seeds' centres); sigma 0.5 R with nms 1.2 R
leaves several maxima on one seed's surface.  nms 1.8 R is slightly better on
these lattices but rarely splits two touching seeds that did land in one
cluster (51 % vs 93 % of 200 trials, M = centres), which is the point of the
paper's per-cluster maxima.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os

import numpy as np
import pytest
from sklearn.cluster import DBSCAN

from reconstruct.count import (
    CountConfig,
    SeedCount,
    count_seeds,
    gaussian_density,
    local_maxima,
    local_maxima_indices,
)
from reconstruct.io import write_seed_sites_ply

R = 0.00165  # paper: mean seed diameter 3.3 mm


# --------------------------------------------------------------------------- #
# Oracles
# --------------------------------------------------------------------------- #
def algorithm1_literal(M: np.ndarray, D: np.ndarray, r: float) -> list[int]:
    """The paper's Algorithm 1, transcribed line by line (returns indices of L).

    Readings fixed by the project contract (DESIGN.md): line 5 takes the
    *other* points (index != s) at distance <= r (the paper prints
    ``0 < |s - p| < r``); ``max_{p in U} D(p)`` breaks ties by the lower index;
    an empty R makes s a maximum.
    """
    M = np.asarray(M, dtype=float)
    D = np.asarray(D, dtype=float)
    k = len(M)
    U = np.ones(k, dtype=bool)  # 1: U <- M
    L: list[int] = []  #            L <- {}
    while U.any():  # 2: while U != {}
        in_U = np.flatnonzero(U)
        s = int(in_U[np.argmax(D[in_U])])  # 3: s <- argmax_{p in U} D(p) (first = lowest index)
        U[s] = False  # 4: U <- U \ {s}
        d2 = ((M - M[s]) ** 2).sum(axis=1)
        R_ = d2 <= r * r  # 5: R <- {p in M : |s - p| <= r, p != s}
        R_[s] = False
        if not R_.any() or D[s] > D[R_].max():  # 6-7: m <- argmax_R D; if D(s) > D(m)
            L.append(s)  # 8: L <- L u {s}
        U[R_] = False  # 10: U <- U \ R
    return L


def _brute_density(P, p_lab, C, c_lab, sigma, truncate=4.0):
    """D(p) = sum over same-label centres within truncate*sigma, by brute force."""
    d2 = ((P[:, None, :] - C[None, :, :]) ** 2).sum(axis=2)
    w = np.exp(-d2 / (2.0 * sigma**2))
    w[d2 > (truncate * sigma) ** 2] = 0.0
    w[p_lab[:, None] != c_lab[None, :]] = 0.0
    return w.sum(axis=1)


def _reference_count(centres, mask, cfg: CountConfig):
    """The documented count_seeds pipeline with brute force everywhere.

    Returns (per-cluster list of site arrays, labels)."""
    cfg = cfg.resolved()
    labels = DBSCAN(eps=cfg.dbscan_eps_m, min_samples=cfg.dbscan_min_samples).fit_predict(centres)
    keep = labels >= 0
    kc, kl = centres[keep], labels[keep]
    n_clusters = labels.max() + 1
    if mask is not None and len(mask):
        d2 = ((mask[:, None, :] - kc[None, :, :]) ** 2).sum(axis=2)
        near = d2.argmin(axis=1)  # nearest non-noise centre
        ok = d2[np.arange(len(mask)), near] <= cfg.assign_radius_m**2
        m_pts, m_lab = mask[ok], kl[near[ok]]
    else:
        m_pts, m_lab = np.empty((0, 3)), np.empty(0, dtype=int)
    sites = []
    for k in range(n_clusters):
        M = m_pts[m_lab == k]
        if len(M) == 0 or cfg.cloud_with_centres:
            M = np.concatenate([M, kc[kl == k]])
        D = _brute_density(M, np.full(len(M), k), kc, kl, cfg.sigma_m, cfg.truncate)
        idx = algorithm1_literal(M, D, cfg.nms_radius_m)
        if not idx and cfg.min_one_per_cluster:
            idx = [int(np.argmax(D))]
        sites.append(M[idx])
    return sites, labels


# --------------------------------------------------------------------------- #
# Scene generators (seeds as spheres of radius R)
# --------------------------------------------------------------------------- #
def _sphere_points(rng, centre, n, radius=R):
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return centre + radius * v


def _observe(rng, seeds, frames, jitter):
    """Per-frame centres: every seed seen `frames` times, jittered (metres)."""
    return np.repeat(seeds, frames, axis=0) + rng.normal(0.0, jitter, (len(seeds) * frames, 3))


def _cylinder_lattice(n_seeds, spacing, radius):
    """Seed centres on a cylinder: rings of touching seeds, alternate rings offset."""
    per_ring = int(2 * np.pi * radius // spacing)
    k = np.arange(n_seeds)
    ring, j = k // per_ring, k % per_ring
    theta = (j + 0.5 * (ring % 2)) * 2 * np.pi / per_ring
    z = ring * spacing * np.sqrt(3) / 2
    return np.c_[radius * np.cos(theta), radius * np.sin(theta), z] + [0.2, -0.1, 0.5]


# --------------------------------------------------------------------------- #
# local_maxima == Algorithm 1
# --------------------------------------------------------------------------- #
def _random_cloud(rng, n):
    kind = rng.integers(4)
    pts = rng.uniform(-1.0, 1.0, (n, 3)) * rng.uniform(0.5, 3.0)
    if kind == 0:  # continuous random density
        dens = rng.normal(size=n)
    elif kind == 1:  # quantised: many ties
        dens = rng.integers(0, 3, n).astype(float)
    elif kind == 2:  # smooth field (a few bumps), like a seed density
        bumps = rng.uniform(-1, 1, (3, 3))
        dens = np.exp(-((pts[:, None, :] - bumps[None]) ** 2).sum(2) / 0.3).sum(1)
    else:  # duplicated points with quantised densities
        dup = rng.integers(0, n, n // 3)
        pts[: len(dup)] = pts[dup]
        dens = np.round(rng.normal(size=n), 1)
        dens[: len(dup)] = np.where(rng.random(len(dup)) < 0.5, dens[dup], dens[: len(dup)])
    return pts, dens


@pytest.mark.parametrize("seed", range(40))
def test_local_maxima_matches_literal_algorithm(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 301))
    pts, dens = _random_cloud(rng, n)
    r = float(rng.uniform(0.05, 1.5))
    want = algorithm1_literal(pts, dens, r)
    got = local_maxima_indices(pts, dens, r)
    assert got.tolist() == want  # same maxima, same order
    np.testing.assert_array_equal(local_maxima(pts, dens, r), pts[want])


@pytest.mark.parametrize("seed", range(3))
def test_local_maxima_matches_literal_on_dense_surface_cloud(seed):
    # Thousands of points, hundreds of neighbours each: exercises the grid and
    # k-nearest pre-filters, not just the exact pass.
    rng = np.random.default_rng(100 + seed)
    seeds = rng.uniform(0, 0.01, (25, 3))
    pts = np.concatenate([_sphere_points(rng, s, 160) for s in seeds])
    dens = np.exp(-((pts[:, None] - seeds[None]) ** 2).sum(2) / (2 * R**2)).sum(1)
    dens += rng.normal(0, 1e-3, len(pts))
    r = 1.6 * R
    assert local_maxima_indices(pts, dens, r).tolist() == algorithm1_literal(pts, dens, r)


@pytest.mark.parametrize("gap", [1.01, 0.99])
def test_local_maxima_isolated_pairs_near_the_radius(gap):
    # 1500 far-apart pairs, randomly oriented, `gap * r` apart: just outside
    # the radius both points are maxima, just inside only the denser one.
    rng = np.random.default_rng(11)
    r = 1e-3
    u = rng.normal(size=(1500, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    base = rng.uniform(0, 1, (1500, 3)) + np.arange(1500)[:, None] * 5e-3
    pts = np.concatenate([base, base + gap * r * u])
    dens = np.concatenate([np.full(1500, 2.0), rng.uniform(0, 1, 1500)])
    got = local_maxima_indices(pts, dens, r)
    assert len(got) == (3000 if gap > 1 else 1500)
    assert got.tolist() == algorithm1_literal(pts, dens, r)


def test_local_maxima_far_from_origin_and_huge_extent():
    rng = np.random.default_rng(7)
    # World offset of 1e5 m (rounding in the grid pre-filter) ...
    pts = rng.uniform(0, 0.01, (400, 3)) + 1e5
    dens = rng.integers(0, 4, 400).astype(float)
    assert local_maxima_indices(pts, dens, 0.002).tolist() == algorithm1_literal(pts, dens, 0.002)
    # ... and an extent so large relative to r that the grid keys would overflow.
    pts = np.concatenate([rng.uniform(0, 1e-3, (200, 3)), rng.uniform(0, 1e-3, (5, 3)) + 1e7])
    dens = rng.normal(size=len(pts))
    assert local_maxima_indices(pts, dens, 1e-4).tolist() == algorithm1_literal(pts, dens, 1e-4)


def test_local_maxima_boundary_is_inclusive_on_integer_lattice():
    # 5x5x5 lattice, spacing 1, r = 1: face neighbours are exactly at r.
    g = np.stack(np.meshgrid(*[np.arange(5.0)] * 3, indexing="ij"), -1).reshape(-1, 3)
    rng = np.random.default_rng(3)
    dens = rng.integers(0, 5, len(g)).astype(float)
    got = local_maxima_indices(g, dens, 1.0)
    assert got.tolist() == algorithm1_literal(g, dens, 1.0)
    # Two points exactly r apart are neighbours; slightly farther they are not.
    two = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    assert local_maxima_indices(two, [2.0, 1.0], 1.0).tolist() == [0]
    assert local_maxima_indices(two, [1.0, 2.0], 0.999).tolist() == [1, 0]


def test_local_maxima_small_cases():
    one = np.array([[1.0, 2.0, 3.0]])
    np.testing.assert_array_equal(local_maxima(one, [5.0], 0.1), one)  # no neighbour -> maximum
    two = np.array([[0.0, 0, 0], [0.0, 0, 0.05]])
    assert local_maxima(two, [1.0, 1.0], 0.1).shape == (0, 3)  # strict: a tie is no maximum
    dup = np.array([[0.0, 0, 0], [0.0, 0, 0]])
    assert local_maxima_indices(dup, [1.0, 3.0], 0.1).tolist() == [1]  # a duplicate is a neighbour
    # Non-maximum still suppresses: 0 beats 1, 1 is not a maximum but 2 (near 1
    # only, lower than 1) is not one either -- neighbours come from all of M.
    chain = np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]])
    assert local_maxima_indices(chain, [3.0, 2.0, 1.0], 1.0).tolist() == [0]
    assert local_maxima_indices(chain, [3.0, 1.0, 2.0], 1.0).tolist() == [0, 2]
    # Order found: decreasing density, equal densities by lower index.
    far = np.array([[0.0, 0, 0], [10.0, 0, 0], [20.0, 0, 0], [30.0, 0, 0]])
    assert local_maxima_indices(far, [1.0, 2.0, 1.0, 2.0], 1.0).tolist() == [1, 3, 0, 2]
    assert local_maxima(np.empty((0, 3)), np.empty(0), 1.0).shape == (0, 3)
    assert local_maxima_indices(np.empty((0, 3)), np.empty(0), 1.0).dtype == np.int64


@pytest.mark.parametrize("seed", range(5))
def test_local_maxima_groups_run_algorithm_per_group(seed):
    rng = np.random.default_rng(50 + seed)
    n = 250
    pts = rng.uniform(0, 1, (n, 3))
    dens = rng.integers(0, 6, n).astype(float)
    groups = rng.choice([-1, 4, 9], n)  # arbitrary labels, spatially interleaved
    got = local_maxima_indices(pts, dens, 0.3, groups=groups)
    want = []
    for g in np.unique(groups):
        idx = np.flatnonzero(groups == g)
        want += idx[algorithm1_literal(pts[idx], dens[idx], 0.3)].tolist()
    want.sort(key=lambda i: (-dens[i], i))
    assert got.tolist() == want


@pytest.mark.parametrize(
    ("points", "density", "radius", "match"),
    [
        (np.zeros((4, 2)), np.zeros(4), 1.0, r"points must be \(n, 3\) float; got shape \(4, 2\)"),
        (np.zeros(3), np.zeros(1), 1.0, r"points must be \(n, 3\) float; got shape \(3,\)"),
        (
            np.array([[0, 0, np.nan]]),
            np.zeros(1),
            1.0,
            r"points must be finite; 1 of 1 rows contain NaN or inf",
        ),
        (
            np.zeros((4, 3)),
            np.zeros(3),
            1.0,
            r"density must be \(n,\) = \(4,\), one per point; got shape \(3,\)",
        ),
        (np.zeros((2, 3)), np.array([0.0, np.inf]), 1.0, r"density must be finite; 1 of 2 are NaN or inf"),
        (np.zeros((2, 3)), np.zeros(2), 0.0, r"radius must be a positive"),
        (np.zeros((2, 3)), np.zeros(2), -1.0, r"radius must be a positive"),
        (np.zeros((2, 3)), np.zeros(2), float("nan"), r"radius must be a positive"),
        (np.array([["a", "b", "c"]]), np.zeros(1), 1.0, r"points must be \(n, 3\) float; got dtype <U1"),
    ],
)
def test_local_maxima_rejects_bad_input(points, density, radius, match):
    with pytest.raises(ValueError, match=match):
        local_maxima(points, density, radius)


def test_local_maxima_rejects_bad_groups():
    with pytest.raises(ValueError, match=r"groups must be an \(n,\) integer array"):
        local_maxima_indices(np.zeros((3, 3)), np.zeros(3), 1.0, groups=np.zeros(3))


# --------------------------------------------------------------------------- #
# Density
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("n_centres", [7, 600])  # 600 > the dense-path limit: KD-tree path
def test_gaussian_density_matches_brute_force(n_centres):
    rng = np.random.default_rng(n_centres)
    C = rng.normal(0, 2e-3, (n_centres, 3)) + [0.3, 0.1, 1.0]
    c_lab = rng.integers(0, 2, n_centres)
    c_lab[: n_centres - 2] = 0  # one big cluster, one small
    P = rng.normal(0, 3e-3, (500, 3)) + [0.3, 0.1, 1.0]
    p_lab = rng.choice([0, 1, 5], 500)  # label 5 has no centres -> density 0
    sigma = 1e-3
    got = gaussian_density(P, p_lab, C, c_lab, sigma)
    want = _brute_density(P, p_lab, C, c_lab, sigma)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    assert np.all(got[p_lab == 5] == 0.0)
    # Unnormalised: a lone centre contributes exactly 1 at its own position.
    one = gaussian_density(C[:1], [0], C[:1], [0], sigma)
    assert one[0] == pytest.approx(1.0)


# --------------------------------------------------------------------------- #
# count_seeds: known arrangements
# --------------------------------------------------------------------------- #
def test_isolated_seeds_far_apart():
    rng = np.random.default_rng(0)
    seeds = rng.uniform(0, 0.2, (12, 3))
    seeds[:, 0] = np.arange(12) * 0.02  # at least 20 mm apart
    centres = _observe(rng, seeds, 15, 3e-4)
    mask = np.concatenate([_sphere_points(rng, s, 150) for s in seeds])
    for m in (mask, None):
        res = count_seeds(centres, m)
        assert isinstance(res, SeedCount)
        assert res.count == 12 and res.n_clusters == 12
        assert res.per_cluster_counts == (1,) * 12
        # each true seed has exactly one site, on (or near) its surface
        d = np.linalg.norm(res.sites[:, None] - seeds[None], axis=2)
        assert sorted(d.argmin(axis=1).tolist()) == list(range(12))
        assert d.min(axis=1).max() < 1.5 * R


@pytest.mark.parametrize("with_mask", [True, False])
def test_two_touching_seeds_count_two(with_mask):
    for trial in range(20):
        rng = np.random.default_rng(trial)
        a = rng.uniform(0, 0.1, 3)
        u = rng.normal(size=3)
        b = a + 2 * R * u / np.linalg.norm(u)  # centres one diameter apart
        centres = _observe(rng, np.stack([a, b]), 15, 3e-4)
        mask = np.concatenate([_sphere_points(rng, a, 150), _sphere_points(rng, b, 150)])
        res = count_seeds(centres, mask if with_mask else None)
        assert res.count == 2, f"trial {trial}: {res.count}"
        d = np.linalg.norm(res.sites[:, None] - np.stack([a, b])[None], axis=2)
        assert sorted(d.argmin(axis=1).tolist()) == [0, 1]


def test_two_touching_seeds_in_one_cluster_are_split_by_density():
    # eps 3 radii forces both seeds into one DBSCAN cluster; Algorithm 1 on
    # the density of the cluster's centres must still find two maxima.
    # (Measured with these settings: 186 of 200 trials give 2, the rest 1.)
    cfg = CountConfig(dbscan_eps_m=3 * R)
    counts = []
    for trial in range(20):
        rng = np.random.default_rng(1000 + trial)
        a = rng.uniform(0, 0.1, 3)
        u = rng.normal(size=3)
        centres = _observe(rng, np.stack([a, a + 2 * R * u / np.linalg.norm(u)]), 15, 3e-4)
        res = count_seeds(centres, None, cfg)
        assert res.n_clusters == 1
        counts.append(res.count)
    assert set(counts) <= {1, 2}
    assert counts.count(2) >= 17, counts


def test_single_seed_many_frames_counts_one():
    for trial in range(20):
        rng = np.random.default_rng(trial)
        seed = rng.uniform(0, 0.1, 3)
        centres = _observe(rng, seed[None], 30, 3e-4)
        res = count_seeds(centres, None)
        assert (res.count, res.n_clusters, res.n_noise) == (1, 1, 0), trial
        # With mask points on the seed's sphere.  The density over a whole
        # sphere can be bimodal (about 1 % of trials split, measured over 200).
        res = count_seeds(centres, _sphere_points(rng, seed, 200))
        assert res.count == 1, trial
        assert np.linalg.norm(res.sites[0] - seed) == pytest.approx(R)


def test_panicle_like_lattice_of_touching_seeds():
    seeds = _cylinder_lattice(50, spacing=3.4e-3, radius=10e-3)
    nn = np.sort(np.linalg.norm(seeds[:, None] - seeds[None], axis=2), axis=1)[:, 1]
    assert np.all(np.abs(nn - 3.4e-3) < 0.1e-3)  # the generator makes touching seeds
    counts, counts_with_centres = [], []
    for trial in range(3):
        rng = np.random.default_rng(trial)
        centres = _observe(rng, seeds, 10, 3e-4)
        mask = np.concatenate([_sphere_points(rng, s, 150) for s in seeds])
        res = count_seeds(centres, mask)
        d = np.linalg.norm(res.sites[:, None] - seeds[None], axis=2)
        assert len(set(d.argmin(axis=1).tolist())) >= 48  # sites belong to distinct seeds
        assert abs(res.count - 50) <= 4
        counts.append(res.count)
        wc = CountConfig(cloud_with_centres=True, sigma_m=0.5 * R, nms_radius_m=1.4 * R)
        counts_with_centres.append(count_seeds(centres, mask, wc).count)
    # Whole-sphere mask points: occasionally one seed's density has two
    # maxima on opposite sides of its sphere (measured: mean 50.6 over 30
    # lattices), so the 5 % bound is on the three lattices together.
    assert abs(sum(counts) - 150) <= 0.05 * 150
    assert all(abs(c - 50) <= 1 for c in counts_with_centres)


def test_spurious_detections_are_noise():
    rng = np.random.default_rng(5)
    seeds = np.array([[0.0, 0, 0], [0.03, 0, 0]])
    strays = rng.uniform(0.1, 0.2, (7, 3))  # lone detections, far from everything
    centres = np.concatenate([_observe(rng, seeds, 12, 3e-4), strays])
    res = count_seeds(centres, None)
    assert res.count == 2
    assert res.n_noise == 7
    assert np.all(res.labels[-7:] == -1)


def test_one_point_clusters_count_one():
    cfg = CountConfig(dbscan_min_samples=1)
    pts = np.arange(5)[:, None] * np.array([[0.05, 0.0, 0.0]])
    res = count_seeds(pts, None, cfg)
    assert res.count == 5 and res.per_cluster_counts == (1,) * 5
    np.testing.assert_array_equal(np.sort(res.sites[:, 0]), pts[:, 0])
    # One centre with mask points around it: still one seed.
    rng = np.random.default_rng(1)
    res = count_seeds(pts[:1], _sphere_points(rng, pts[0], 100), cfg)
    assert res.count == 1 and res.n_mask_assigned == 100


def test_cluster_without_strict_maximum():
    # Two detections only, counted on their own centres: both get the same
    # density (exactly), so Algorithm 1 alone finds no maximum.
    centres = np.array([[0.0, 0, 0], [5e-4, 0, 0]])
    cfg = CountConfig(dbscan_min_samples=2)
    bare = dataclasses.replace(cfg, min_one_per_cluster=False)
    assert count_seeds(centres, None, bare).count == 0
    res = count_seeds(centres, None, cfg)
    assert res.count == 1 and res.per_cluster_counts == (1,)
    np.testing.assert_array_equal(res.sites, centres[:1])  # first in Algorithm-1 order


def test_empty_input_counts_zero_with_warning(caplog):
    with caplog.at_level(logging.WARNING, logger="reconstruct.count"):
        res = count_seeds(np.empty((0, 3)), None)
    assert res.count == 0 and res.n_clusters == 0 and res.sites.shape == (0, 3)
    assert res.labels.shape == (0,) and res.per_cluster_counts == ()
    assert any("no seed centres" in r.getMessage() for r in caplog.records)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="reconstruct.count"):
        res = count_seeds(np.array([[0.0, 0, 0], [1.0, 0, 0]]), np.zeros((4, 3)))
    assert res.count == 0 and res.n_noise == 2
    assert any("DBSCAN noise" in r.getMessage() for r in caplog.records)


@pytest.mark.parametrize("seed", range(4))
def test_count_seeds_matches_brute_force_pipeline(seed):
    rng = np.random.default_rng(200 + seed)
    seeds = np.concatenate([rng.uniform(0, 0.012, (8, 3)), rng.uniform(0.05, 0.06, (3, 3))])
    centres = np.concatenate([_observe(rng, seeds, 8, 4e-4), rng.uniform(0, 0.06, (5, 3))])
    mask = np.concatenate(
        [_sphere_points(rng, s, 60) for s in seeds[:-1]]  # the last seed has no mask points
        + [rng.uniform(0.2, 0.3, (20, 3))]  # far from every centre: dropped
    )
    for cfg in (
        CountConfig(),
        CountConfig(dbscan_eps_m=2.5 * R, dbscan_min_samples=2),
        CountConfig(cloud_with_centres=True, sigma_m=0.5 * R, nms_radius_m=1.4 * R),
    ):
        res = count_seeds(centres, mask, cfg)
        want_sites, want_labels = _reference_count(centres, mask, cfg)
        np.testing.assert_array_equal(res.labels, want_labels)
        assert res.per_cluster_counts == tuple(len(s) for s in want_sites)
        np.testing.assert_array_equal(res.sites, np.concatenate(want_sites))
        assert res.count == sum(len(s) for s in want_sites)
        np.testing.assert_array_equal(
            res.site_clusters, np.repeat(np.arange(len(want_sites)), [len(s) for s in want_sites])
        )
        assert res.n_mask_points == len(mask)
        assert res.n_mask_assigned <= len(mask) - 20


def _contact_scene():
    """p at the origin; B: 10 centres 1.2 mm from p; A: 3 centres, one 1.0 mm from p."""
    b = np.tile([1.2e-3, 0.0, 0.0], (10, 1))
    a = np.array([[-1.0e-3, 0.0, 0.0], [-1.8e-3, 0.0, 0.0], [-1.8e-3, 0.5e-3, 0.0]])
    return np.concatenate([a, b]), np.zeros((1, 3))


def test_mask_point_joins_cluster_of_nearest_centre():
    centres, p = _contact_scene()
    res = count_seeds(centres, p)
    assert res.n_clusters == 2 and res.n_mask_assigned == 1
    a_label, b_label = res.labels[0], res.labels[-1]
    assert a_label != b_label
    # p is nearest to A's first centre: it is A's whole cloud, and A's site.
    np.testing.assert_array_equal(res.sites[res.site_clusters == a_label], p)
    assert res.count == 2
    far = count_seeds(centres, p + [0.0, 0.0, 2.7e-3])  # beyond assign_radius (2.64 mm)
    assert far.n_mask_assigned == 0


def test_mask_owner_overrides_assignment():
    centres, p = _contact_scene()
    res = count_seeds(centres, p, mask_owner=np.array([5]))  # p came from a B detection
    b_label = res.labels[5]
    np.testing.assert_array_equal(res.sites[res.site_clusters == b_label], p)
    # A detection that is DBSCAN noise takes its mask points with it.
    noisy = np.concatenate([centres, [[0.5, 0.5, 0.5]]])
    res = count_seeds(noisy, p, mask_owner=np.array([13]))
    assert res.n_noise == 1 and res.n_mask_assigned == 0
    for owner, match in [
        (np.array([0, 1]), r"mask_owner must be an \(m,\) integer array with m = 1"),
        (np.array([0.0]), r"mask_owner must be an \(m,\) integer array"),
        (np.array([13]), r"mask_owner must index rows of centres \(0 \.\. 12\)"),
        (np.array([-1]), r"mask_owner must index rows of centres"),
    ]:
        with pytest.raises(ValueError, match=match):
            count_seeds(centres, p, mask_owner=owner)
    with pytest.raises(ValueError, match="mask_owner was given without mask_points"):
        count_seeds(centres, None, mask_owner=np.array([0]))


def test_labels_are_sklearn_dbscan():
    rng = np.random.default_rng(9)
    centres = rng.uniform(0, 0.01, (300, 3))
    cfg = CountConfig()
    res = count_seeds(centres, None, cfg)
    want = DBSCAN(eps=0.6 * R, min_samples=3).fit_predict(centres)
    np.testing.assert_array_equal(res.labels, want)
    assert res.n_noise == int((want == -1).sum()) and res.n_clusters == want.max() + 1


@pytest.mark.parametrize(
    ("centres", "mask", "match"),
    [
        (
            np.array([[0.0, 0, 0], [np.nan, 0, 0]]),
            None,
            r"centres must be finite; 1 of 2 rows contain NaN or inf \(first: row 1",
        ),
        (
            np.zeros((3, 3)),
            np.array([[0.0, np.inf, 0]]),
            r"mask_points must be finite; 1 of 1 rows contain NaN",
        ),
        (np.zeros((3, 2)), None, r"centres must be \(n, 3\) float; got shape \(3, 2\)"),
        (np.zeros((3, 3)), np.zeros((5, 4)), r"mask_points must be \(n, 3\) float; got shape \(5, 4\)"),
    ],
)
def test_count_seeds_rejects_bad_input(centres, mask, match):
    with pytest.raises(ValueError, match=match):
        count_seeds(centres, mask)


def test_count_seeds_rejects_non_config():
    with pytest.raises(ValueError, match="config must be a CountConfig"):
        count_seeds(np.zeros((3, 3)), None, {"sigma_m": 1.0})  # type: ignore[arg-type]


# --------------------------------------------------------------------------- #
# Config and results
# --------------------------------------------------------------------------- #
def test_config_defaults_derive_from_seed_radius():
    cfg = CountConfig().resolved()
    assert cfg.seed_radius_m == pytest.approx(0.0033 / 2)
    assert cfg.dbscan_eps_m == pytest.approx(0.6 * R)
    assert cfg.sigma_m == pytest.approx(0.75 * R)
    assert cfg.nms_radius_m == pytest.approx(1.6 * R)
    assert cfg.assign_radius_m == pytest.approx(1.6 * R)
    assert cfg.dbscan_min_samples == 3
    assert cfg.resolved() == cfg  # idempotent
    big = CountConfig(seed_radius_m=0.002, sigma_m=0.0005).resolved()
    assert big.sigma_m == 0.0005 and big.nms_radius_m == pytest.approx(0.0032)
    assert big.assign_radius_m == pytest.approx(0.0012 + 0.002)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.sigma_m = 1.0  # type: ignore[misc]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"seed_radius_m": 0.0}, "seed_radius_m must be a positive"),
        ({"sigma_m": -1e-3}, "sigma_m must be a positive"),
        ({"nms_radius_m": float("inf")}, "nms_radius_m must be a positive"),
        ({"dbscan_eps_m": "1mm"}, "dbscan_eps_m must be a positive"),
        ({"dbscan_min_samples": 0}, "dbscan_min_samples must be an integer >= 1"),
        ({"dbscan_min_samples": 2.5}, "dbscan_min_samples must be an integer >= 1"),
        ({"truncate": 0}, "truncate must be a positive"),
        ({"workers": 1.5}, "workers must be an integer"),
    ],
)
def test_config_rejects_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CountConfig(**kwargs)


def test_result_json_and_immutability():
    rng = np.random.default_rng(2)
    seeds = np.array([[0.0, 0, 0], [0.05, 0, 0], [0.1, 0, 0]])
    res = count_seeds(_observe(rng, seeds, 10, 3e-4), None)
    doc = json.loads(json.dumps(res.to_json_dict()))
    assert doc["count"] == 3 and doc["clusters"] == 3
    assert doc["per_cluster_counts"] == [1, 1, 1] and doc["n_noise"] == 0
    assert doc["n_centres"] == 30
    assert doc["config"]["sigma_m"] == pytest.approx(0.75 * R)
    assert CountConfig(**doc["config"]) == res.config  # the config round-trips
    with pytest.raises(ValueError):
        res.sites[0, 0] = 1.0  # read-only
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.count = 4  # type: ignore[misc]


# --------------------------------------------------------------------------- #
# PLY output
# --------------------------------------------------------------------------- #
def _read_ascii_ply(path):
    with open(path, encoding="ascii") as fh:
        lines = fh.read().splitlines()
    end = lines.index("end_header")
    header = lines[:end]
    assert header[0] == "ply" and "format ascii 1.0" in header
    n = int(next(h for h in header if h.startswith("element vertex")).split()[-1])
    assert [h for h in header if h.startswith("property")] == [
        "property float x",
        "property float y",
        "property float z",
    ]
    body = lines[end + 1 :]
    assert len(body) == n
    return np.array([[float(v) for v in row.split()] for row in body]).reshape(n, 3)


def test_write_seed_sites_ply_round_trip(tmp_path):
    import open3d as o3d

    rng = np.random.default_rng(0)
    sites = rng.uniform(-0.1, 0.3, (17, 3))
    path = tmp_path / "sites.ply"
    (tmp_path / "sites.ply").write_text("old content")  # replaced atomically
    assert write_seed_sites_ply(path, sites) == path
    got = _read_ascii_ply(path)
    # %.9g is exact for float32
    np.testing.assert_array_equal(got.astype(np.float32), sites.astype(np.float32))
    cloud = o3d.io.read_point_cloud(str(path))
    np.testing.assert_allclose(np.asarray(cloud.points), sites, rtol=0, atol=1e-7)
    assert sorted(os.listdir(tmp_path)) == ["sites.ply"]  # no temp file left
    assert oct(path.stat().st_mode & 0o777) == "0o644"
    write_seed_sites_ply(str(path), np.empty((0, 3)))
    assert _read_ascii_ply(path).shape == (0, 3)


def test_write_seed_sites_ply_rejects_bad_input(tmp_path):
    with pytest.raises(ValueError, match="folder .* does not exist"):
        write_seed_sites_ply(tmp_path / "missing" / "s.ply", np.zeros((1, 3)))
    with pytest.raises(ValueError, match=r"sites must be finite; 1 of \d+ rows contain NaN"):
        write_seed_sites_ply(tmp_path / "s.ply", np.array([[0.0, np.nan, 0]]))
    with pytest.raises(ValueError, match=r"sites must be \(n, 3\) float; got shape"):
        write_seed_sites_ply(tmp_path / "s.ply", np.zeros((2, 2)))
    assert os.listdir(tmp_path) == []
