"""The surfel renderer (metrics.render.surfel).

Oracles: a brute-force float64 ray-disc intersection at every pixel centre written here (it
shares only the discs, normals and radii, with the back end, and those are checked on their
own against a brute-force neighbour search); closed-form planes and spheres; the synthetic
ground truth of the tiny tier.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from metrics.render import NEAR_M, get_renderer, prepare_cloud
from metrics.render.surfel import SurfelConfig, SurfelRenderer, surfels
from reconstruct import camera as cam
from reconstruct.camera import look_at, make_K

W, H = 64, 48
K = make_K(70.0, 72.0, 31.6, 23.4)


DEFAULT = SurfelConfig()


def reference_render(cloud, K, T, w, h, config=DEFAULT, exclude_label=None):
    """Every pixel centre against every disc, in float64 (the rule of the module docstring)."""
    disc = surfels(cloud, config)
    keep = np.ones(len(cloud), bool) if exclude_label is None else cloud.labels != exclude_label
    Tcw = np.linalg.inv(T)
    p = cloud.points[keep] @ Tcw[:3, :3].T + Tcw[:3, 3]
    n = disc.normals[keep] @ Tcw[:3, :3].T
    r = disc.radii[keep]
    col = cloud.colors[keep].astype(np.float64)
    to_cam = -p / np.linalg.norm(p, axis=1, keepdims=True)
    n = np.where(disc.facing[keep][:, None], to_cam, n)
    towards = (n * to_cam).sum(axis=1)
    ok = p[:, 2] - r > NEAR_M
    if disc.oriented and config.cull_back_faces:
        ok &= (towards > 0) | disc.facing[keep]
    else:
        n = np.where((towards < 0)[:, None], -n, n)
    p, n, r, col = p[ok], n[ok], r[ok], col[ok]
    rgb = np.zeros((h, w, 3), np.uint8)
    depth = np.zeros((h, w), np.float32)
    for v in range(h):
        d = np.stack([(np.arange(w) - K[0, 2]) / K[0, 0], np.full(w, (v - K[1, 2]) / K[1, 1]), np.ones(w)], 1)
        nd = d @ n.T  # (w, m)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (n * p).sum(axis=1)[None, :] / nd
        hitp = t[:, :, None] * d[:, None, :]
        q = ((hitp - p[None]) ** 2).sum(axis=2) / r[None] ** 2
        hit = (nd < 0) & (t > NEAR_M) & (q <= 1.0)
        t = np.where(hit, t, np.inf)
        zmin = t.min(axis=1)
        blend = hit & (t <= zmin[:, None] + config.depth_tolerance * r[None])
        wgt = np.where(blend, np.exp(-0.5 * q / config.falloff**2), 0.0)
        covered = np.isfinite(zmin)
        mean = (wgt @ col) / np.maximum(wgt.sum(axis=1), 1e-300)[:, None]
        rgb[v] = np.where(covered[:, None], np.floor(mean + 0.5), 0).astype(np.uint8)
        depth[v] = np.where(covered, zmin, 0.0)
    return rgb, depth


def compare(got, want):
    """Share of pixels whose coverage differs, and of pixels covered by both whose depth differs
    by more than 1e-5 relative."""
    (grgb, gd), (wrgb, wd) = got, want
    both = (gd > 0) & (wd > 0)
    cover = ((gd > 0) != (wd > 0)).mean()
    bad_depth = (np.abs(gd - wd) > 1e-5 * wd)[both].mean() if both.any() else 0.0
    colour = (
        (np.abs(grgb.astype(int) - wrgb.astype(int)).max(axis=-1) > 1)[both].mean() if both.any() else 0.0
    )
    return cover, bad_depth, colour


def blob_scene(n=300, seed=0):
    """Ellipsoid-surface points seen by a camera in front, with the camera as every point's viewpoint."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    centre = np.array([0.01, -0.005, 0.25])
    pts = centre + d * [0.03, 0.02, 0.025]
    cols = rng.integers(0, 256, (n, 3), dtype=np.uint8)
    T = look_at(centre + [0.03, 0.02, -0.09], centre)
    return pts, cols, T


# ---------------------------------------------------------------- discs


def test_normals_and_radii_match_brute_force():
    rng = np.random.default_rng(1)
    pts = (
        np.c_[rng.uniform(-0.01, 0.01, (400, 2)), np.zeros(400)]
        @ cam.rotation_from_rotvec(np.array([0.4, 0.0, 0.0])).T
    )
    cloud = prepare_cloud(pts, np.zeros((400, 3), np.uint8), None, np.tile([0.0, 0.0, -1.0], (400, 1)))
    cfg = SurfelConfig(radius_k=5, radius_factor=1.3)
    disc = surfels(cloud, cfg)
    dist = np.sort(np.linalg.norm(pts[:, None] - pts[None], axis=2), axis=1)
    np.testing.assert_allclose(disc.radii, 1.3 * dist[:, 5], rtol=1e-12)
    plane_normal = cam.rotation_from_rotvec(np.array([0.4, 0.0, 0.0])) @ [0, 0, 1]
    assert np.allclose(np.abs(disc.normals @ plane_normal), 1.0, atol=1e-9)
    assert (np.einsum("ij,ij->i", disc.normals, cloud.viewpoints - pts) > 0).all()  # towards the viewpoint
    assert not disc.facing.any()


def test_degenerate_neighbourhoods_face_the_camera():
    line = np.c_[np.linspace(-0.01, 0.01, 50), np.zeros(50), np.full(50, 0.2)]
    cloud = prepare_cloud(line, np.full((50, 3), 90, np.uint8))
    assert surfels(cloud).facing.all()
    rgb, depth = get_renderer("surfel").render(cloud, None, K, np.eye(4), W, H)
    assert np.isfinite(depth).all() and (depth > 0).any()
    # discs facing the camera centre: within a radius of the line's depth
    assert np.abs(depth[depth > 0] - 0.2).max() <= surfels(cloud).radii.max()
    assert set(np.unique(rgb[depth > 0])) == {90}


def test_duplicates_take_the_median_radius():
    rng = np.random.default_rng(2)
    base = np.c_[rng.uniform(-0.01, 0.01, (200, 2)), np.full(200, 0.2)]
    pts = np.concatenate([base, np.repeat(base[:3], 12, axis=0)])  # three points repeated 12 times
    cloud = prepare_cloud(pts, np.zeros((len(pts), 3), np.uint8))
    disc = surfels(cloud)
    assert (disc.radii > 0).all() and np.isfinite(disc.normals).all()
    _, depth = get_renderer("surfel").render(cloud, None, K, np.eye(4), W, H)
    assert np.isfinite(depth).all()


@pytest.mark.parametrize(
    "pts,match",
    [
        (np.zeros((1, 3)) + [0, 0, 0.2], "got 1 point"),
        (np.zeros((5, 3)) + [0, 0, 0.2], "all 5 points coincide"),
    ],
)
def test_clouds_without_spacing_are_refused(pts, match):
    with pytest.raises(ValueError, match=match):
        get_renderer("surfel").render(pts, np.zeros((len(pts), 3), np.uint8), K, np.eye(4), W, H)


def test_config_and_point_size_are_checked():
    with pytest.raises(ValueError, match="normal_k must be an integer >= 2"):
        SurfelConfig(normal_k=1)
    with pytest.raises(ValueError, match="radius_factor must be a finite number > 0"):
        SurfelConfig(radius_factor=float("nan"))
    with pytest.raises(ValueError, match="sizes its discs from the cloud's spacing"):
        get_renderer("surfel", point_size=2)
    with pytest.raises(ValueError, match=r"viewpoints must be \(n, 3\) = \(4, 3\)"):
        prepare_cloud(np.zeros((4, 3)), np.zeros((4, 3), np.uint8), None, np.zeros((3, 3)))


# ---------------------------------------------------------------- against the brute force


@pytest.mark.parametrize("cull", [True, False])
@pytest.mark.parametrize("oriented", [True, False])
@pytest.mark.parametrize("seed", [0, 1])
def test_equals_brute_force(oriented, seed, cull):
    pts, cols, T = blob_scene(seed=seed)
    vp = np.tile(T[:3, 3], (len(pts), 1)) if oriented else None
    cloud = prepare_cloud(pts, cols, None, vp)
    cfg = SurfelConfig(cull_back_faces=cull)
    got = SurfelRenderer(config=cfg).render(cloud, None, K, T, W, H)
    want = reference_render(cloud, K, T, W, H, cfg)
    cover, bad_depth, colour = compare(got, want)
    assert (want[1] > 0).mean() > 0.2  # the scene fills a good part of the image
    assert cover <= 0.005 and bad_depth <= 0.005 and colour <= 0.005


def test_leave_one_out_equals_brute_force_and_patches_equal_crops():
    pts, cols, T = blob_scene(n=500, seed=3)
    labels = np.arange(len(pts)) % 3
    cloud = prepare_cloud(pts, cols, labels, np.tile(T[:3, 3], (len(pts), 1)))
    r = get_renderer("surfel")
    got = r.render(cloud, None, K, T, W, H, exclude_label=1)
    cover, bad_depth, colour = compare(got, reference_render(cloud, K, T, W, H, exclude_label=1))
    assert cover <= 0.005 and bad_depth <= 0.005 and colour <= 0.005
    centres, halves = np.array([[30, 20], [2, 45], [60, 3], [200, 10]]), np.array([6, 4, 5, 3])
    for label in (None, 1):
        full = r.render(cloud, None, K, T, W, H, exclude_label=label)
        for (x, y), s, win in zip(
            centres, halves, r.render_patches(cloud, None, K, T, W, H, centres, halves, exclude_label=label)
        ):
            want_rgb = np.zeros((2 * s + 1, 2 * s + 1, 3), np.uint8)
            want_depth = np.zeros((2 * s + 1, 2 * s + 1), np.float32)
            for i in range(2 * s + 1):
                for j in range(2 * s + 1):
                    if 0 <= y - s + i < H and 0 <= x - s + j < W:
                        want_rgb[i, j] = full.rgb[y - s + i, x - s + j]
                        want_depth[i, j] = full.depth[y - s + i, x - s + j]
            assert np.array_equal(win.rgb, want_rgb) and np.array_equal(win.depth, want_depth)


def test_same_bytes_twice():
    pts, cols, T = blob_scene(n=800, seed=4)
    a = get_renderer("surfel").render(pts, cols, K, T, W, H)
    b = get_renderer("surfel").render(pts, cols, K, T, W, H)
    assert a.rgb.tobytes() == b.rgb.tobytes() and a.depth.tobytes() == b.depth.tobytes()


# ---------------------------------------------------------------- closed form


def test_tilted_plane_renders_closed_at_the_analytic_depth():
    rng = np.random.default_rng(5)
    n = np.array([0.3, -0.2, -1.0])
    n /= np.linalg.norm(n)
    e1 = np.cross(n, [0, 1, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    o = np.array([0.0, 0.0, 0.1])
    g = np.arange(-0.06, 0.06, 0.0015)
    ab = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2) + rng.uniform(-0.0004, 0.0004, (g.size**2, 2))
    pts = o + ab[:, :1] * e1 + ab[:, 1:] * e2
    cloud = prepare_cloud(pts, np.full((len(pts), 3), 128, np.uint8), None, np.zeros((len(pts), 3)))
    _, depth = get_renderer("surfel").render(cloud, None, K, np.eye(4), W, H)
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1)
    t = (n @ o) / (d @ n)
    hitp = t[..., None] * d
    local = np.stack([(hitp - o) @ e1, (hitp - o) @ e2], -1)
    inside = (np.abs(local) < 0.05).all(-1)  # 1 cm inside the sampled square
    assert inside.mean() > 0.5
    assert (depth[inside] > 0).all()  # closed: no hole
    np.testing.assert_allclose(depth[inside], t[inside], rtol=1e-5)


def test_sphere_silhouette_within_half_a_pixel():
    m = 20000
    i = np.arange(m) + 0.5
    phi, theta = np.arccos(1 - 2 * i / m), np.pi * (1 + 5**0.5) * i
    R, D = 0.01, 0.25
    pts = np.c_[np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)] * R + [0, 0, D]
    Kc = make_K(400.0, 400.0, 31.0, 23.0)
    cloud = prepare_cloud(pts, np.full((m, 3), 200, np.uint8), None, np.zeros((m, 3)))
    _, depth = get_renderer("surfel").render(cloud, None, Kc, np.eye(4), W, H)
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rho = np.hypot(u - 31.0, v - 23.0)
    silhouette = 400.0 * R / np.sqrt(D**2 - R**2)  # the cone tangent to the sphere
    assert (depth[rho <= silhouette - 0.5] > 0).all()
    assert not (depth[rho >= silhouette + 0.5] > 0).any()


def test_thinned_cloud_still_covers_the_seeds(tiny_panicle):
    p = tiny_panicle
    Kl = p.calib.K_left
    pts, cols, labs = [], [], []
    for i in range(0, len(p.frame_ids), 4):
        fid = p.frame_ids[i]
        xyz, pix = cam.backproject_depth(p.load_gt_depth(fid), Kl)
        pts.append(cam.transform(p.poses[i], xyz))
        cols.append(p.load_left(fid)[pix[:, 0], pix[:, 1]])
        labs.append(np.full(len(xyz), i))
    pts, cols, labs = np.concatenate(pts), np.concatenate(cols), np.concatenate(labs)
    vp = p.poses[labs][:, :3, 3]
    view = 2  # not one of the source frames
    mask = p.load_mask(p.frame_ids[view]) > 0
    w, h = int(p.calib.width), int(p.calib.height)
    r = get_renderer("surfel")
    full = r.render(prepare_cloud(pts, cols, None, vp), None, Kl, p.poses[view], w, h).depth > 0
    keep = np.random.default_rng(0).random(len(pts)) < 0.02
    thin = r.render(prepare_cloud(pts[keep], cols[keep], None, vp[keep]), None, Kl, p.poses[view], w, h)
    covered_full = (full & mask).sum()
    assert covered_full > 0.9 * mask.sum()
    # the default (4th neighbour, made for dense clouds) sits just under 95 % here (docs/notes/rendering.md)
    assert ((thin.depth > 0) & full & mask).sum() >= 0.94 * covered_full
    r5 = SurfelRenderer(config=SurfelConfig(radius_k=5))
    full5 = r5.render(prepare_cloud(pts, cols, None, vp), None, Kl, p.poses[view], w, h).depth > 0
    thin5 = r5.render(prepare_cloud(pts[keep], cols[keep], None, vp[keep]), None, Kl, p.poses[view], w, h)
    assert ((thin5.depth > 0) & full5 & mask).sum() >= 0.95 * (full5 & mask).sum()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_cpu():
    pts, cols, T = blob_scene(n=3000, seed=6)
    cloud = prepare_cloud(pts, cols, None, np.tile(T[:3, 3], (len(pts), 1)))
    a = SurfelRenderer().render(cloud, None, K, T, W, H)
    b = SurfelRenderer(device="cuda").render(cloud, None, K, T, W, H)
    np.testing.assert_allclose(b.depth, a.depth, rtol=1e-4)
    assert np.abs(a.rgb.astype(int) - b.rgb.astype(int)).max() <= 1


def test_leave_one_out_after_the_plain_windows_equals_a_fresh_render():
    pts, cols, T = blob_scene(n=600, seed=7)
    labels = np.arange(len(pts)) % 4
    centres, halves = np.array([[30, 20], [10, 30]]), np.array([6, 5])
    cloud = prepare_cloud(pts, cols, labels)
    r = SurfelRenderer()
    plain = r.render_patches(cloud, None, K, T, W, H, centres, halves)
    reused = r.render_patches(cloud, None, K, T, W, H, centres, halves, exclude_label=2)  # hits kept
    fresh = SurfelRenderer().render_patches(
        prepare_cloud(pts, cols, labels), None, K, T, W, H, centres, halves, exclude_label=2
    )
    assert any(not np.array_equal(a.depth, b.depth) for a, b in zip(plain, fresh))  # label 2 mattered
    for a, b in zip(reused, fresh):
        assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth)
