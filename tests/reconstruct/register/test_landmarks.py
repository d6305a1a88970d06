"""Tests of reconstruct.register.landmarks, .silhouette and .matching against closed-form geometry and a
naive ray-cast oracle."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

import reconstruct.register as lmk
from reconstruct import camera as cam

R_SEED = 0.00165


# ------------------------------------------------------------------ a naive ray-cast scene (the oracle)


def _sphere_scene(
    rng, *, n_rings=7, per_ring=9, cyl_radius=0.008, distance=0.05, f=180.0, size=(120, 160), jitter=0.0002
):
    """Spheres of radius R_SEED on the camera-facing half of a vertical cylinder, ray-cast per pixel.

    Returns (points (n, 3), instance (n,), pixels (n, 2), K, width, height, centres (s, 3) camera frame,
    ids (s,)).  Depth is exact: the first sphere each pixel's ray hits.
    """
    h, w = size
    K = cam.make_K(f, f, (w - 1) / 2.0, (h - 1) / 2.0)
    centres = []
    for k in range(n_rings):
        y = (k - (n_rings - 1) / 2) * 2.05 * R_SEED
        for m in range(per_ring):
            phi = (m - (per_ring - 1) / 2) * 2.1 * R_SEED / cyl_radius + (k % 2) * R_SEED / cyl_radius
            centres.append([cyl_radius * np.sin(phi), y, distance - cyl_radius * np.cos(phi)])
    C = np.array(centres) + rng.normal(0, jitter, (len(centres), 3))
    v, u = np.mgrid[0:h, 0:w]
    d = np.stack([(u - K[0, 2]) / f, (v - K[1, 2]) / f, np.ones_like(u, dtype=float)], -1).reshape(-1, 3)
    dn = d / np.linalg.norm(d, axis=1, keepdims=True)
    b = dn @ C.T  # (p, s): ray parameter of the closest approach
    disc = b**2 - (np.sum(C**2, axis=1)[None] - R_SEED**2)
    t = np.where(disc > 0, b - np.sqrt(np.maximum(disc, 0)), np.inf)
    first = np.argmin(t, axis=1)
    tmin = t[np.arange(len(t)), first]
    hit = np.isfinite(tmin)
    pts = dn[hit] * tmin[hit, None]
    pix = np.stack([v.ravel()[hit], u.ravel()[hit]], 1).astype(np.int64)
    ids = np.arange(1, len(C) + 1)
    return pts, ids[first[hit]], pix, K, w, h, C, ids


# ------------------------------------------------------------------ per-seed fit


def test_fit_seed_recovers_a_sphere_from_a_cap_and_silhouette_rays():
    rng = np.random.default_rng(0)
    c_true = np.array([0.002, -0.001, 0.05])
    # The visible cap: points whose normal faces the camera (the origin).
    n = rng.normal(size=(600, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    n = n[(n @ -c_true) > 0.3 * np.linalg.norm(c_true)]
    pts = c_true + R_SEED * n
    # Silhouette rays: tangent rays from the origin (the cone around the centre's ray).
    a = c_true / np.linalg.norm(c_true)
    e1 = np.cross(a, [0, 1, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    half = np.arcsin(R_SEED / np.linalg.norm(c_true))
    phis = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    rays = np.cos(half) * a + np.sin(half) * (np.cos(phis)[:, None] * e1 + np.sin(phis)[:, None] * e2)
    for radius_sigma in (0.0, 0.25 * R_SEED):
        c, r = lmk.fit_seed(
            pts, rays, radius=R_SEED, depth_sigma=1e-4, ray_sigma=1e-4, radius_sigma=radius_sigma
        )
        np.testing.assert_allclose(c, c_true, atol=1e-8)
        assert r == pytest.approx(R_SEED, abs=1e-8)
    # A radius prior 10 % off: free, the exact data win; fixed, the centre moves to keep the wrong radius.
    c, r = lmk.fit_seed(
        pts, rays, radius=1.1 * R_SEED, depth_sigma=1e-5, ray_sigma=1e-5, radius_sigma=0.25 * R_SEED
    )
    assert r == pytest.approx(R_SEED, rel=1e-3) and np.linalg.norm(c - c_true) < 2e-6
    with pytest.raises(ValueError, match="at least 3 points and rays; got 1 points and 1 rays"):
        lmk.fit_seed(pts[:1], rays[:1], radius=R_SEED, depth_sigma=1e-4, ray_sigma=1e-4)


def _fit_seed_reference(
    points: np.ndarray,
    rays: np.ndarray,
    *,
    radius: float,
    depth_sigma: float,
    ray_sigma,
    radius_sigma: float = 0.0,
    huber: float = 2.0,
    iterations: int = 12,
) -> tuple[np.ndarray, float]:
    """The per-seed Gauss-Newton loop fit_seeds batches (kept as written before batching)."""
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    D = np.asarray(rays, dtype=np.float64).reshape(-1, 3)
    if len(P) + len(D) < 3:
        raise ValueError(f"fit_seed needs at least 3 points and rays; got {len(P)} points and {len(D)} rays")
    sr = np.broadcast_to(np.asarray(ray_sigma, dtype=np.float64), (len(D),))
    c = P.mean(axis=0) if len(P) else D.mean(axis=0)
    if not len(P):
        raise ValueError("fit_seed needs at least one surface point to fix the depth")
    c = c + c / np.linalg.norm(c) * radius * 0.7
    r = float(radius)
    free = radius_sigma > 0
    npts, nr = len(P), len(D)
    J = np.empty((npts + nr, 4))
    J[:npts, 3] = -1.0 / depth_sigma
    J[npts:, 3] = -1.0 / sr
    res = np.empty(npts + nr)
    for _ in range(int(iterations)):
        d = P - c
        n = np.sqrt(np.einsum("ij,ij->i", d, d))
        res[:npts] = (n - r) / depth_sigma
        J[:npts, :3] = d / (-n * depth_sigma)[:, None]
        if nr:
            perp = c - (D @ c)[:, None] * D
            m = np.sqrt(np.einsum("ij,ij->i", perp, perp))
            res[npts:] = (m - r) / sr
            J[npts:, :3] = perp / (m * sr)[:, None]
        wgt = 1.0 / np.maximum(1.0, np.abs(res) / huber)
        Jw = J if free else J[:, :3]
        H = Jw.T @ (Jw * wgt[:, None])
        g = Jw.T @ (wgt * res)
        if free:
            H[3, 3] += 1.0 / radius_sigma**2
            g[3] += (r - radius) / radius_sigma**2
        dx = -np.linalg.solve(H + 1e-9 * np.trace(H) * np.eye(len(H)), g)
        c = c + dx[:3]
        if free:
            r += float(dx[3])
        if dx[:3] @ dx[:3] < (1e-4 * radius) ** 2:
            break
    return c, r


def test_fit_seeds_matches_the_seed_by_seed_loop():
    rng = np.random.default_rng(7)
    pts, psd, rays, rsd, want = [], [], [], [], []
    for k in range(25):
        c = np.array([rng.normal(0, 0.01), rng.normal(0, 0.01), rng.uniform(0.04, 0.07)])
        n = rng.normal(size=(int(rng.integers(5, 80)), 3))
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        n[(n @ -c) < 0] *= -1  # the cap facing the camera
        P = c + R_SEED * n + rng.normal(0, 1e-4, n.shape)
        P[: max(1, len(P) // 10)] += rng.normal(0, 1e-3, (max(1, len(P) // 10), 3))  # outliers: Huber at work
        q = int(rng.integers(0, 30))
        D = c + rng.normal(0, R_SEED, (q, 3))
        D /= np.linalg.norm(D, axis=1, keepdims=True)
        pts.append(P), psd.append(np.full(len(P), k)), rays.append(D), rsd.append(np.full(q, k))
        want.append(
            _fit_seed_reference(
                P,
                D,
                radius=R_SEED,
                depth_sigma=1.5e-4,
                ray_sigma=1e-4 * (1 + k % 3),
                radius_sigma=0.25 * R_SEED if k % 2 else 0.0,
            )
        )
    for free in (0, 1):  # fit_seeds takes one radius prior for all seeds: compare each half on its own
        ks = [k for k in range(25) if k % 2 == free]
        slot = {k: i for i, k in enumerate(ks)}
        C, r = lmk.fit_seeds(
            np.concatenate([pts[k] for k in ks]),
            np.concatenate([[slot[k]] * len(pts[k]) for k in ks]),
            np.concatenate([rays[k] for k in ks]).reshape(-1, 3),
            np.concatenate([[slot[k]] * len(rays[k]) for k in ks]).astype(np.int64),
            len(ks),
            radius=R_SEED,
            depth_sigma=1.5e-4,
            ray_sigma=np.array([1e-4 * (1 + k % 3) for k in ks]),
            radius_sigma=0.25 * R_SEED if free else 0.0,
        )
        np.testing.assert_allclose(C, np.array([want[k][0] for k in ks]), rtol=0, atol=1e-12)
        np.testing.assert_allclose(r, np.array([want[k][1] for k in ks]), rtol=0, atol=1e-12)


# ------------------------------------------------------------------ label image and silhouettes


def test_label_image_fills_isolated_missing_pixels_but_not_the_background():
    labels = np.zeros((7, 7), np.int64)
    labels[1:6, 1:6] = 4
    rows, cols = np.nonzero(labels > 0)
    keep = ~((rows == 3) & (cols == 3))  # one pixel without depth inside the seed
    pix = np.c_[rows[keep], cols[keep]]
    lab, z = lmk.label_image(pix, np.full(len(pix), 4), np.full(len(pix), 0.05), (7, 7), fill_px=2)
    assert lab[3, 3] == 4 and np.isnan(z[3, 3])
    assert lab[0, 0] == -1  # corners of the background have < 3 labelled neighbours
    lab0, _ = lmk.label_image(pix, np.full(len(pix), 4), np.full(len(pix), 0.05), (7, 7), fill_px=0)
    assert lab0[3, 3] == -1


def test_silhouette_edges_skip_the_boundary_to_a_seed_in_front():
    labels = np.full((12, 20), -1, np.int64)
    labels[2:10, 2:10] = 1  # behind
    labels[2:10, 10:18] = 2  # in front, sharing the column boundary 9 | 10
    zimg = np.where(labels > 0, 0.05, np.nan)
    zmed = np.array([np.inf, 0.052, 0.050])
    lab, uv = lmk.silhouette_edges(labels, zimg, zmed)
    e1 = uv[lab == 1]
    e2 = uv[lab == 2]
    assert not np.any(np.isclose(e1[:, 0], 9.5))  # seed 1's right side is seed 2's occluding contour
    assert np.sum(np.isclose(e2[:, 0], 9.5)) == 8  # ... and a silhouette of seed 2
    assert len(e1) == 8 * 3 and len(e2) == 8 * 4
    assert np.all(np.diff(lab) >= 0)  # grouped by instance


def test_silhouette_incidence_of_a_cylinder():
    # A vertical band of seed pixels 41 px wide (u = 40..80); rows 0..29.
    labels = np.full((30, 120), -1, np.int64)
    labels[:, 40:81] = 1
    K = cam.make_K(200.0, 200.0, 60.0, 15.0)
    z = 0.05
    rpx = 200.0 * R_SEED / z  # 6.6 px
    half = 0.5 * 41 - rpx
    us = np.array([60.0, 60.0 + 0.5 * half, 60.0 + half, 60.0 - 0.8 * half])
    centres = np.c_[(us - 60.0) / 200.0 * z, np.zeros(4), np.full(4, z)]
    inc = lmk.silhouette_incidence(labels, centres, K, R_SEED)
    np.testing.assert_allclose(inc, np.arcsin([0.0, 0.5, 1.0, 0.8]), atol=1e-9)
    # A crop of the label image with its origin gives the same angles (frame_landmarks works on crops).
    crop = labels[3:27, 30:100]
    np.testing.assert_array_equal(
        lmk.silhouette_incidence(crop, centres, K, R_SEED, origin=(3, 30)),
        lmk.silhouette_incidence(np.pad(crop, ((3, 3), (30, 20)), constant_values=-1), centres, K, R_SEED),
    )


def _fill_reference(lab, fill_px):
    """Hole filling over the whole array, as label_image did before it looked only at fillable holes."""
    lab = lab.copy()
    hh, ww = lab.shape
    for _ in range(fill_px):
        holes = lab < 0
        P = np.pad(lab, 1, constant_values=-1)
        nb = np.stack(
            [
                P[1 + dr : 1 + dr + hh, 1 + dc : 1 + dc + ww]
                for dr in (-1, 0, 1)
                for dc in (-1, 0, 1)
                if dr or dc
            ]
        )
        best = np.full((hh, ww), -1, np.int64)
        best_n = np.zeros((hh, ww), np.int64)
        for k in range(8):
            cand = nb[k]
            cnt = (nb == cand[None]).sum(axis=0)
            better = (cand >= 0) & ((cnt > best_n) | ((cnt == best_n) & (cand < best)))
            best = np.where(better, cand, best)
            best_n = np.where(better, cnt, best_n)
        fill = holes & (best_n >= 5)
        lab[fill] = best[fill]
    return lab


@pytest.mark.parametrize("seed", range(4))
def test_label_image_fill_matches_filling_the_whole_array(seed):
    rng = np.random.default_rng(seed)
    h, w = 40, 50
    truth = np.full((h, w), -1, np.int64)
    for _ in range(12):  # touching discs of a few labels, some of them non-seed (0)
        r, c, rad = rng.integers(5, h - 5), rng.integers(5, w - 5), rng.integers(3, 8)
        yy, xx = np.ogrid[:h, :w]
        truth[(yy - r) ** 2 + (xx - c) ** 2 <= rad**2] = rng.integers(0, 5)
    rows, cols = np.nonzero(truth >= 0)
    keep = rng.random(len(rows)) > 0.3  # 30 % of the pixels without depth
    pix = np.c_[rows[keep], cols[keep]]
    lab, _ = lmk.label_image(pix, truth[rows[keep], cols[keep]], np.full(keep.sum(), 0.05), (h, w), fill_px=3)
    start = np.full((h, w), -1, np.int64)
    start[pix[:, 0], pix[:, 1]] = truth[pix[:, 0], pix[:, 1]]
    np.testing.assert_array_equal(lab, _fill_reference(start, 3))


# ------------------------------------------------------------------ landmarks of a frame


def test_frame_landmarks_on_exact_depth_of_a_sphere_cylinder():
    """Ray-cast spheres, exact depth: the landmarks sit on the true centres.

    Measured when written (seed 1): 59 of 63 seeds are visible, 37 become landmarks (the others lie
    beyond 73 deg incidence on this half cylinder), centre error median 0.018 mm, max 0.074 mm.
    """
    rng = np.random.default_rng(1)
    pts, inst, pix, K, w, h, C, ids = _sphere_scene(rng)
    lm = lmk.frame_landmarks(pts, inst, pix, K, w, h, seed_radius=R_SEED)
    assert 30 <= len(lm) <= 45
    err = np.linalg.norm(lm.centres - C[lm.instance - 1], axis=1)
    assert np.median(err) < 0.035e-3 and err.max() < 0.15e-3
    assert lm.cov.shape == (len(lm), 3, 3) and np.all(np.linalg.eigvalsh(lm.cov) > 0)
    # Along the viewing ray the covariance is wider than across it.
    ray = lm.centres / np.linalg.norm(lm.centres, axis=1, keepdims=True)
    along = np.einsum("ni,nij,nj->n", ray, lm.cov, ray)
    assert np.all(along > np.trace(lm.cov, axis1=1, axis2=2) / 3)
    # The rounded projections of the points are their pixels: None gives the same landmarks.
    lm2 = lmk.frame_landmarks(pts, inst, None, K, w, h, seed_radius=R_SEED)
    np.testing.assert_allclose(lm2.centres, lm.centres)
    # keep= restricts which instances become landmarks.
    keep = inst <= 20
    lm3 = lmk.frame_landmarks(pts, inst, pix, K, w, h, seed_radius=R_SEED, keep=keep)
    assert set(lm3.instance) <= set(range(1, 21)) and len(lm3) > 0
    # Instance ids are arbitrary positive integers.
    lm4 = lmk.frame_landmarks(pts, inst * 100003, pix, K, w, h, seed_radius=R_SEED)
    np.testing.assert_array_equal(lm4.instance, lm.instance * 100003)
    np.testing.assert_allclose(lm4.centres, lm.centres)
    with pytest.raises(ValueError, match=r"pixels must be \(n, 2\)"):
        lmk.frame_landmarks(pts, inst, pix[:, :1], K, w, h, seed_radius=R_SEED)


def test_landmark_config_validation():
    with pytest.raises(ValueError, match=r"min_cos_incidence must be in \[0, 1\); got 1.5"):
        lmk.LandmarkConfig(min_cos_incidence=1.5)
    with pytest.raises(ValueError, match="must be > 0"):
        lmk.LandmarkConfig(lateral_sigma_factor=0.0)


# ------------------------------------------------------------------ matching and rigid fit


def _cloud(rng, n=60):
    """Seed-like centres: a jittered lattice 3.4 mm apart on a plane 50 mm in front of the camera."""
    g = np.stack(np.meshgrid(np.arange(10), np.arange(6)), -1).reshape(-1, 2)[:n] * 0.0034
    P = np.c_[g - g.mean(axis=0), np.full(len(g), 0.05)] + rng.normal(0, 0.0003, (len(g), 3))
    P[:, 2] += 0.004 * np.sin(P[:, 0] / 0.006)  # some relief
    return P


def test_mutual_matches_and_translation_vote():
    rng = np.random.default_rng(2)
    a = _cloud(rng)
    t = np.array([0.0012, -0.0007, 0.0004])  # 1.4 mm: more than a third of the spacing
    b = a + t
    assert len(lmk.mutual_matches(a, b, 0.5 * R_SEED)) < len(a) // 2
    t_est, n = lmk.translation_vote(a, b, radius=R_SEED, gate=0.3 * R_SEED)
    np.testing.assert_allclose(t_est, t, atol=1e-12)
    assert n == len(a)
    pairs = lmk.mutual_matches(a + t_est, b, 0.3 * R_SEED)
    np.testing.assert_array_equal(pairs[:, 0], pairs[:, 1])
    assert lmk.translation_vote(a, b, radius=0.5 * np.linalg.norm(t), gate=0.3 * R_SEED)[1] < len(a) // 2


def _vote_reference(a, b, *, radius, gate, axis=None, axial_radius=0.0):
    """The vote scored naively: every candidate in order of length, the first best kept."""
    cand = np.array([bl - ak for ak in a for bl in b], dtype=np.float64).reshape(-1, 3)
    if axis is None:
        cand = cand[np.linalg.norm(cand, axis=1) <= radius]
    else:
        ax = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
        along = cand @ ax
        across = np.linalg.norm(cand - along[:, None] * ax, axis=1)
        cand = cand[(across <= radius) & (np.abs(along) <= axial_radius)]
    cand = cand[np.argsort(np.linalg.norm(cand, axis=1), kind="stable")]
    best_t, best_n = np.zeros(3), 0
    for t in cand:
        da, ia = cKDTree(b).query(a + t)
        _, ib = cKDTree(a).query(b - t)
        n = int(np.count_nonzero((ib[ia] == np.arange(len(a))) & (da < gate)))
        if n > best_n:
            best_t, best_n = t, n
    return best_t, best_n


@pytest.mark.parametrize("case", range(12))
def test_translation_vote_equals_scoring_every_candidate(case):
    rng = np.random.default_rng(100 + case)
    a = _cloud(rng, n=int(rng.integers(8, 40)))
    if case % 3 == 0:  # a lattice moved by exactly one spacing: many tied candidates
        a = np.round(a / 0.0034) * 0.0034
        b = a + np.array([0.0034, 0.0, 0.0])
    else:
        b = cam.transform(
            cam.rigid(cam.rotation_from_rotvec(rng.normal(0, 0.02, 3)), rng.normal(0, 0.0015, 3)), a
        )
        b = b[rng.permutation(len(b))[: max(3, int(0.8 * len(b)))]] + rng.normal(
            0, 0.0002, (max(3, int(0.8 * len(b))), 3)
        )
    kw = dict(radius=float(rng.uniform(0.5, 2.0)) * R_SEED, gate=float(rng.uniform(0.2, 0.6)) * R_SEED)
    if case % 2:
        kw.update(axis=np.array([0.0, 0.2, 1.0]), axial_radius=float(rng.uniform(0.5, 3.0)) * R_SEED)
    t_ref, n_ref = _vote_reference(a, b, **kw)
    t, n = lmk.translation_vote(a, b, **kw)
    assert n == n_ref
    np.testing.assert_array_equal(t, t_ref)


@pytest.mark.parametrize("seed", [1009, 1032, 1102, 1155])
def test_translation_vote_breaks_ties_like_scoring_every_candidate(seed):
    """Clouds where a longer candidate with a higher bound ties a shorter one: the shorter must win."""
    rng = np.random.default_rng(seed)
    a = _cloud(rng, n=int(rng.integers(8, 40)))
    a = np.round(a / 0.0034) * 0.0034 + rng.normal(0, 0.0004, a.shape) * (seed % 2)
    m = max(3, int(0.7 * len(a)))
    b = a[rng.permutation(len(a))[:m]] + np.array([0.0034, 0, 0]) + rng.normal(0, 0.0004, (m, 3))
    kw = dict(radius=2.5 * R_SEED, gate=0.5 * R_SEED)
    t_ref, n_ref = _vote_reference(a, b, **kw)
    t, n = lmk.translation_vote(a, b, **kw)
    assert n == n_ref
    np.testing.assert_array_equal(t, t_ref)


def _fit_cost(T, a, b, cov_a, cov_b):
    R = T[:3, :3]
    e = a @ R.T + T[:3, 3] - b
    W = np.linalg.inv(np.einsum("ij,njk,lk->nil", R, cov_a, R) + cov_b)
    return float(np.einsum("ni,nij,nj->", e, W, e))


def test_rigid_fit_recovers_motion_and_its_information_is_the_source_frame_hessian():
    rng = np.random.default_rng(3)
    a = _cloud(rng)
    ray = a / np.linalg.norm(a, axis=1, keepdims=True)
    cov = (0.05e-3) ** 2 * np.eye(3)[None] + ((0.15e-3) ** 2 - (0.05e-3) ** 2) * np.einsum(
        "ni,nj->nij", ray, ray
    )
    G = cam.small_transform(np.deg2rad([5.0, -20.0, 3.0]), [0.012, 0.001, 0.004])  # a 45-deg-like neighbour
    b = cam.transform(G, a)
    T0 = cam.small_transform(np.deg2rad([0.3, 0.2, -0.1]), [0.001, -0.0005, 0.0008]) @ G
    T, H, e, m = lmk.rigid_fit(a, b, cov, cov, T0)  # a RigidFit NamedTuple
    np.testing.assert_allclose(T, G, atol=1e-9)
    assert np.max(m) < 1e-5
    # Convention: cost(T exp(xi)) = xi^T H xi for a perturbation xi = (rotation, translation) in frame i
    # (Open3D's pose-graph residual log(inv(T_edge) @ T_i_to_j)); a left (frame j) perturbation differs.
    # Measured: the right-perturbation cost matches to 1e-5 relative, a left one is 4-9 % off.
    for xi in (
        np.array([1e-4, 0, 0, 0, 0, 0]),
        np.array([0, 0, 2e-4, 1e-6, -2e-6, 3e-6]),
        np.array([0, 0, 0, 0, 0, 5e-6]),
    ):
        right = _fit_cost(T @ cam.small_transform(xi[:3], xi[3:]), a, b, cov, cov)
        assert right == pytest.approx(xi @ H @ xi, rel=1e-3)
    for xi in (np.array([1e-4, 0, 0, 0, 0, 0]), np.array([0, 1e-4, 0, 0, 0, 0])):
        left = _fit_cost(cam.small_transform(xi[:3], xi[3:]) @ T, a, b, cov, cov)
        assert abs(left - xi @ H @ xi) > 0.02 * (xi @ H @ xi)


def test_rigid_fit_information_predicts_the_scatter_of_the_fit():
    """Monte Carlo over 200 noise draws: the fit's covariance is inv(information) within 25 %."""
    rng = np.random.default_rng(4)
    a = _cloud(rng)
    ray = a / np.linalg.norm(a, axis=1, keepdims=True)
    cov = (0.05e-3) ** 2 * np.eye(3)[None] + ((0.15e-3) ** 2 - (0.05e-3) ** 2) * np.einsum(
        "ni,nj->nij", ray, ray
    )
    L = np.linalg.cholesky(cov)
    G = cam.small_transform(np.deg2rad([0.0, -15.0, 0.0]), [0.010, 0.0, 0.002])
    xis, H = [], None
    for _ in range(200):
        na = a + np.einsum("nij,nj->ni", L, rng.normal(size=a.shape))
        nb = cam.transform(G, a) + np.einsum("nij,nj->ni", L, rng.normal(size=a.shape))
        T, H, _, _ = lmk.rigid_fit(na, nb, cov, cov, G, huber=1e9)
        D = cam.invert(G) @ T
        xis.append(np.r_[cam.rotvec_from_rotation(D[:3, :3]), D[:3, 3]])
    emp = np.cov(np.array(xis).T)
    pred = np.linalg.inv(H)
    np.testing.assert_allclose(np.diag(emp), np.diag(pred), rtol=0.25)


def test_register_landmarks_recovers_a_motion_from_a_poor_initial_guess():
    rng = np.random.default_rng(5)
    a = _cloud(rng)
    ray = a / np.linalg.norm(a, axis=1, keepdims=True)
    cov = (0.08e-3) ** 2 * np.eye(3)[None] + ((0.2e-3) ** 2 - (0.08e-3) ** 2) * np.einsum(
        "ni,nj->nij", ray, ray
    )
    G = cam.small_transform(np.deg2rad([2.0, 22.5, 0.0]), [-0.02, 0.001, 0.004])
    b = cam.transform(G, a) + rng.normal(0, 0.05e-3, a.shape)
    la = lmk.Landmarks(a, np.arange(len(a)), cov, np.zeros(len(a)))
    lb = lmk.Landmarks(b[::-1], np.arange(len(a))[::-1], cov[::-1], np.zeros(len(a)))  # order must not matter
    T0 = cam.rigid(None, [0.0011, 0.0008, -0.0006]) @ G  # 1.5 mm off: beyond a 1 mm gate
    fit = lmk.register_landmarks(la, lb, T0, vote_radius=R_SEED, gates=(0.6 * R_SEED,) * 3)
    assert fit is not None and len(fit.pairs) >= 55
    np.testing.assert_array_equal(la.instance[fit.pairs[:, 0]], lb.instance[fit.pairs[:, 1]])
    dt, dr = cam.pose_difference(fit.T, G)
    assert dt < 0.1e-3 and dr < np.deg2rad(0.2)  # measured: 0.031 mm, 0.095 deg
    assert 0.3 < fit.mahalanobis_rms < 1.5
    # Without the vote the same guess matches too few, or wrongly.
    none = lmk.register_landmarks(la, lb, T0, vote_radius=0.0, gates=(0.6 * R_SEED,) * 3)
    assert none is None or cam.pose_difference(none.T, G)[0] > 0.5e-3
    assert lmk.register_landmarks(la, lmk.empty_landmarks(), T0, vote_radius=R_SEED, gates=(R_SEED,)) is None
