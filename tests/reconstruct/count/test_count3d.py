"""The 3D seed count (`reconstruct.count.count_seeds`): known arrangements, a brute-force pipeline.

`_reference_count` below is the documented pipeline with brute force everywhere (sklearn's
DBSCAN, nearest centres by full distance matrices, `gaussian_density_brute`,
`algorithm1_literal` per cluster); `count_seeds` must give the same labels and sites.  The
lattice sweep that chose the `CountConfig` defaults is recorded in docs/notes/counting.md.
"""

from __future__ import annotations

import dataclasses
import json
import logging

import numpy as np
import pytest
from sklearn.cluster import DBSCAN

from reconstruct.constants import SEED_RADIUS_M as R
from reconstruct.count import (
    CountConfig,
    SeedCount,
    algorithm1_literal,
    count_seeds,
    gaussian_density_brute,
)


# --------------------------------------------------------------------------- #
# Oracle
# --------------------------------------------------------------------------- #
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
        D = gaussian_density_brute(M, np.full(len(M), k), kc, kl, cfg.sigma_m, cfg.truncate)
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
        (np.array([0, 1]), r"mask_owner must be \(n,\) = \(1,\) integers; got shape \(2,\), dtype int64"),
        (np.array([0.0]), r"mask_owner must be \(n,\) = \(1,\) integers; got shape \(1,\), dtype float64"),
        (np.array([13]), r"mask_owner must lie in \[0, 13\); got range \[13, 13\]"),
        (np.array([-1]), r"mask_owner must lie in \[0, 13\); got range \[-1, -1\]"),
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
