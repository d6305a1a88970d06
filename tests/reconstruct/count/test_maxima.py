"""Algorithm 1 (`reconstruct.count.maxima`) against its literal transcription.

The oracle is `reconstruct.count.algorithm1_literal`: a line-by-line transcription of the paper's
pseudocode (a ``while U`` loop), O(n^2).  The fast `local_maxima_indices` must return the same
indices in the same order on random clouds, ties, duplicates, boundary distances, far offsets and
groups.
"""

from __future__ import annotations

import numpy as np
import pytest

from reconstruct.constants import SEED_RADIUS_M as R
from reconstruct.count import algorithm1_literal, local_maxima, local_maxima_indices


def _sphere_points(rng, centre, n, radius=R):
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return centre + radius * v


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
    with pytest.raises(
        ValueError, match=r"groups must be \(n,\) = \(3,\) integers; got shape \(3,\), dtype float64"
    ):
        local_maxima_indices(np.zeros((3, 3)), np.zeros(3), 1.0, groups=np.zeros(3))
