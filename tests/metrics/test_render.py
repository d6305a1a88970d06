"""Renderers (metrics.render).

Oracles: a naive per-point loop written here (independent of metrics.render),
closed-form projections of single points, and the back ends against each other.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from metrics import render as R
from metrics.render import RENDERERS, get_renderer, prepare_cloud
from reconstruct.camera import look_at, make_K, rigid

SQUARE = tuple(n for n in RENDERERS if n != "surfel")
"""The back ends that keep the point-square contract (surfels draw discs: tests/metrics/test_surfel.py)."""

W, H = 160, 120
K = make_K(150.0, 155.0, 79.3, 60.2)


def naive_render(points, colors, K, T, w, h, k=1):
    """Literal z-buffer: for each point (in index order) paint its k x k square where strictly nearer."""
    Tcw = np.linalg.inv(T)
    rgb = np.zeros((h, w, 3), np.uint8)
    depth = np.zeros((h, w), np.float64)
    for p, c in zip(points, colors):
        x, y, z = Tcw[:3, :3] @ p + Tcw[:3, 3]
        if z <= R.NEAR_M:
            continue
        u = K[0, 0] * x / z + K[0, 2]
        v = K[1, 1] * y / z + K[1, 2]
        if not (0 <= math.floor(u + 0.5) < w and 0 <= math.floor(v + 0.5) < h):
            continue  # GL clips a point by its centre
        last_u, last_v = math.floor(u + k / 2), math.floor(v + k / 2)  # u - k/2 < i <= u + k/2
        for row in range(last_v - k + 1, last_v + 1):
            for col in range(last_u - k + 1, last_u + 1):
                if 0 <= row < h and 0 <= col < w and (depth[row, col] == 0 or z < depth[row, col]):
                    depth[row, col] = z
                    rgb[row, col] = c
    return rgb, depth.astype(np.float32)


def random_scene(n=2500, seed=0):
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(n, 3)) * [0.05, 0.05, 0.08] + [0.2, -0.1, 0.3]
    cols = rng.integers(0, 256, (n, 3), dtype=np.uint8)
    T = look_at([0.2 + 0.45, -0.1 + 0.1, 0.35], [0.2, -0.1, 0.3])
    return pts, cols, T


def agreement(a, b):
    """Fraction of pixels covered by both renders whose depth agrees to 1e-4 relative and colour exactly."""
    both = (a[1] > 0) & (b[1] > 0)
    ok = (np.abs(a[1] - b[1]) <= 1e-4 * np.abs(b[1])) & (a[0] == b[0]).all(axis=-1)
    return (ok & both).sum() / max(both.sum(), 1), both.sum()


@pytest.fixture(scope="module")
def scene():
    return random_scene()


# ---------------------------------------------------------------- factory and validation


def test_unknown_renderer_lists_valid_names():
    with pytest.raises(
        ValueError, match="unknown renderer 'vulkan'; valid names: osmesa, splat, surfel, numpy"
    ):
        get_renderer("vulkan")


@pytest.mark.parametrize("bad", [0, -1, 1.5, True])
def test_bad_point_size(bad):
    with pytest.raises(ValueError, match="point_size must be an integer >= 1"):
        get_renderer("numpy", point_size=bad)


def test_device_only_for_torch_backends():
    with pytest.raises(ValueError, match=r"applies to the torch renderers \(splat, surfel\) only"):
        get_renderer("numpy", device="cuda")


@pytest.mark.parametrize("name", RENDERERS)
def test_input_validation(name):
    r = get_renderer(name)
    T = np.eye(4)
    with pytest.raises(ValueError, match=r"points must be \(n, 3\) float; got shape \(5, 4\)"):
        r.render(np.zeros((5, 4)), np.zeros((5, 3), np.uint8), K, T, W, H)
    with pytest.raises(ValueError, match=r"points must be finite"):
        r.render(np.full((2, 3), np.nan), np.zeros((2, 3), np.uint8), K, T, W, H)
    with pytest.raises(ValueError, match=r"colors must be \(5, 3\)"):
        r.render(np.zeros((5, 3)), np.zeros((4, 3), np.uint8), K, T, W, H)
    with pytest.raises(ValueError, match=r"float colors must lie in \[0, 1\]"):
        r.render(np.zeros((1, 3)), np.full((1, 3), 2.0), K, T, W, H)
    with pytest.raises(ValueError, match="no skew"):
        r.render(np.zeros((1, 3)), np.zeros((1, 3), np.uint8), K + [[0, 1, 0], [0, 0, 0], [0, 0, 0]], T, W, H)
    with pytest.raises(ValueError, match="rigid"):
        r.render(np.zeros((1, 3)), np.zeros((1, 3), np.uint8), K, 2 * np.eye(4), W, H)
    with pytest.raises(ValueError, match="width must be a positive integer"):
        r.render(np.zeros((1, 3)), np.zeros((1, 3), np.uint8), K, T, 0, H)


def test_labels_validated_once_per_cloud():
    pts, cols = np.zeros((4, 3)), np.zeros((4, 3), np.uint8)
    assert prepare_cloud(pts, cols, np.arange(4, dtype=np.int32)).labels.dtype == np.int64
    with pytest.raises(
        ValueError, match=r"labels must be \(n,\) = \(4,\) integers; got shape \(3,\), dtype int64"
    ):
        prepare_cloud(pts, cols, np.arange(3))
    with pytest.raises(
        ValueError, match=r"labels must be \(n,\) = \(4,\) integers; got shape \(4,\), dtype float64"
    ):
        prepare_cloud(pts, cols, np.zeros(4))


# ---------------------------------------------------------------- closed form


@pytest.mark.parametrize("name", SQUARE)
def test_single_point_lands_at_rounded_projection(name):
    r = get_renderer(name)
    X, Y, Z = 0.031, -0.017, 0.42
    T = rigid(None, [0.1, 0.2, -0.3])  # camera translated, no rotation
    world = np.array([[X + 0.1, Y + 0.2, Z - 0.3]])
    color = np.array([[200, 31, 7]], np.uint8)
    rgb, depth = r.render(world, color, K, T, W, H)
    u = round(K[0, 0] * X / Z + K[0, 2])
    v = round(K[1, 1] * Y / Z + K[1, 2])
    assert np.argwhere(depth > 0).tolist() == [[v, u]]
    assert depth[v, u] == pytest.approx(Z, rel=1e-5)
    assert rgb[v, u].tolist() == [200, 31, 7]
    assert rgb.sum() == 200 + 31 + 7  # nothing else painted, background black


@pytest.mark.parametrize("name", SQUARE)
@pytest.mark.parametrize("k", [1, 2, 3, 4])
@pytest.mark.parametrize("frac", [(0.2, 0.3), (0.7, 0.8), (0.45, 0.55)])
def test_point_square_matches_rule(name, k, frac):
    """Size k covers the k x k square of pixels i with u - k/2 < i <= u + k/2 (even k: anchored on
    floor(u))."""
    r = get_renderer(name, point_size=k)
    u, v = 50 + frac[0], 40 + frac[1]
    Z = 0.5
    pt = np.array([[(u - K[0, 2]) / K[0, 0] * Z, (v - K[1, 2]) / K[1, 1] * Z, Z]])
    _, depth = r.render(pt, np.array([[255, 255, 255]], np.uint8), K, np.eye(4), W, H)
    cols = list(range(math.floor(u + k / 2) - k + 1, math.floor(u + k / 2) + 1))
    rows = list(range(math.floor(v + k / 2) - k + 1, math.floor(v + k / 2) + 1))
    assert sorted(set(np.nonzero(depth)[1].tolist())) == cols
    assert sorted(set(np.nonzero(depth)[0].tolist())) == rows
    assert (depth > 0).sum() == k * k
    if k == 3:
        assert cols == [49, 50, 51] if frac[0] < 0.5 else [50, 51, 52]  # centred on round(u)


@pytest.mark.parametrize("name", SQUARE)
def test_point_size_3_covers_3x3(name):
    r = get_renderer(name, point_size=3)
    pt = np.array([[0.0, 0.0, 1.0]])  # projects to (cx, cy) = (79.3, 60.2) -> pixel (79, 60)
    rgb, depth = r.render(pt, np.array([[9, 8, 7]], np.uint8), K, np.eye(4), W, H)
    assert np.array_equal(
        np.argwhere(depth > 0), np.argwhere(np.pad(np.ones((3, 3)), ((59, H - 62), (78, W - 81))) > 0)
    )
    assert (rgb[59:62, 78:81] == [9, 8, 7]).all()


@pytest.mark.parametrize("name", SQUARE)
@pytest.mark.parametrize("k", [1, 3])
def test_nearest_point_wins(name, k):
    r = get_renderer(name, point_size=k)
    ray = np.array([0.01, 0.02, 1.0])
    pts = np.stack([ray * 0.8, ray * 0.5, ray * 0.9])  # the middle one is nearest
    cols = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255]], np.uint8)
    for order in ([0, 1, 2], [2, 1, 0], [1, 0, 2]):
        rgb, depth = r.render(pts[order], cols[order], K, np.eye(4), W, H)
        lit = depth > 0
        assert lit.sum() == k * k
        assert (rgb[lit] == [0, 255, 0]).all()
        assert np.allclose(depth[lit], 0.5, rtol=1e-5)


@pytest.mark.parametrize("name", SQUARE)
def test_equal_depth_lower_index_wins(name):
    r = get_renderer(name)
    pts = np.array([[0.01, 0.02, 0.7], [0.01, 0.02, 0.7]])
    rgb, _ = r.render(pts, np.array([[1, 2, 3], [4, 5, 6]], np.uint8), K, np.eye(4), W, H)
    assert rgb.reshape(-1, 3).max(axis=0).tolist() == [1, 2, 3]


@pytest.mark.parametrize("name", SQUARE)
def test_hidden_and_clipped_points_not_drawn(name):
    r = get_renderer(name, point_size=5)
    pts = np.array(
        [
            [0.0, 0.0, -1.0],  # behind the camera
            [0.0, 0.0, R.NEAR_M / 2],  # in front of the near plane
            [
                (-0.6 - K[0, 2]) / K[0, 0],
                0.0,
                1.0,
            ],  # centre left of pixel 0: clipped even though size 5 would reach it
            [(W - 0.4 - K[0, 2]) / K[0, 0], 0.0, 1.0],  # centre right of the last column
        ]
    )
    _, depth = r.render(pts, np.full((4, 3), 255, np.uint8), K, np.eye(4), W, H)
    assert not depth.any()


@pytest.mark.parametrize("name", SQUARE)
def test_empty_cloud_and_float_colours(name):
    r = get_renderer(name)
    rgb, depth = r.render(np.zeros((0, 3)), np.zeros((0, 3), np.uint8), K, np.eye(4), W, H)
    assert rgb.shape == (H, W, 3) and rgb.dtype == np.uint8 and not rgb.any()
    assert depth.shape == (H, W) and depth.dtype == np.float32 and not depth.any()
    rgb, depth = r.render(np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.5, 0.0]]), K, np.eye(4), W, H)
    assert rgb[depth > 0].tolist() == [[255, 128, 0]]


# ---------------------------------------------------------------- back ends agree


def test_numpy_backend_equals_naive(scene):
    pts, cols, T = scene
    for k in (1, 2, 3):
        ref = naive_render(pts, cols, K, T, W, H, k)
        got = get_renderer("numpy", point_size=k).render(pts, cols, K, T, W, H)
        frac, n = agreement(got, ref)
        assert n > 500 and frac == 1.0
        assert np.array_equal(got.depth > 0, ref[1] > 0)


@pytest.mark.parametrize("k", [1, 2, 3])
def test_backends_agree_on_random_cloud(scene, k):
    """Depth agrees (1e-4 relative) and colours match on >= 99 % of pixels covered by both."""
    pts, cols, T = scene
    ref = naive_render(pts, cols, K, T, W, H, k)
    osm = get_renderer("osmesa", point_size=k).render(pts, cols, K, T, W, H)
    spl = get_renderer("splat", point_size=k).render(pts, cols, K, T, W, H)
    for a, b in ((osm, ref), (spl, ref), (osm, spl)):
        frac, n = agreement(a, b)
        assert n > 500
        assert frac >= 0.99
        # coverage itself agrees too (only pixels whose point sits within float error of a pixel edge differ)
        assert np.mean((a[1] > 0) == (b[1] > 0)) >= 0.99
    # in practice splat matches the oracle exactly and osmesa (sub-pixel shift cancelled) nearly so
    assert agreement(spl, ref)[0] >= 0.999
    assert agreement(osm, ref)[0] >= 0.995


def test_osmesa_is_single_sample_and_colours_exact(scene):
    """pyrender enables GL_MULTISAMPLE, but OSMesa's default buffer has no sample buffers: nothing blends."""
    pts, cols, T = scene
    rgb, depth = get_renderer("osmesa").render(pts, cols, K, T, W, H)
    assert R.osmesa_sample_buffers() == 0
    palette = {tuple(c) for c in cols.tolist()}
    assert all(tuple(c) in palette for c in rgb[depth > 0].tolist())
    assert not rgb[depth == 0].any()


def test_osmesa_survives_resize(scene):
    pts, cols, T = scene
    r = get_renderer("osmesa")
    cloud = prepare_cloud(pts, cols)
    a = r.render(cloud, None, K, T, W, H)
    b = r.render(cloud, None, K, T, W + 20, H + 10)  # new GL context, mesh rebuilt
    c = r.render(cloud, None, K, T, W, H)
    assert np.array_equal(a.depth, c.depth) and np.array_equal(a.rgb, c.rgb)
    assert agreement(a, R.Render(b.rgb[:H, :W], b.depth[:H, :W]))[0] >= 0.99  # same K: the top-left part


@pytest.mark.parametrize("name", ["splat", "numpy", "osmesa"])
@pytest.mark.parametrize("k", [1, 2, 3])
def test_render_patches_equal_crops(scene, name, k):
    pts, cols, T = scene
    r = get_renderer(name, point_size=k)
    cloud = prepare_cloud(pts, cols)
    full = r.render(cloud, None, K, T, W, H)
    centres = np.array([[80, 60], [3, 4], [W - 2, H - 1], [100, 30], [-10, 50], [80, 60]])
    halves = np.array([10, 6, 5, 0, 8, 3])
    for (x, y), s, win in zip(centres, halves, r.render_patches(cloud, None, K, T, W, H, centres, halves)):
        expect_rgb = np.zeros((2 * s + 1, 2 * s + 1, 3), np.uint8)
        expect_d = np.zeros((2 * s + 1, 2 * s + 1), np.float32)
        for dy in range(-s, s + 1):
            for dx in range(-s, s + 1):
                if 0 <= y + dy < H and 0 <= x + dx < W:
                    expect_rgb[dy + s, dx + s] = full.rgb[y + dy, x + dx]
                    expect_d[dy + s, dx + s] = full.depth[y + dy, x + dx]
        assert np.array_equal(win.rgb, expect_rgb)
        assert np.array_equal(win.depth, expect_d)


@pytest.mark.parametrize("k", [1, 2, 3, 4])
def test_splat_single_windows_at_the_border(k):
    """One window per call (a small key buffer): points whose centre is just outside the image stay
    clipped."""
    rng = np.random.default_rng(k)
    n = 6000
    u, v, z = rng.uniform(-4, W + 4, n), rng.uniform(-4, H + 4, n), rng.uniform(0.5, 1.0, n)
    pts = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=1)
    cols = rng.integers(0, 256, (n, 3), dtype=np.uint8)
    r = get_renderer("splat", point_size=k)
    cloud = prepare_cloud(pts, cols)
    full = r.render(cloud, None, K, np.eye(4), W, H)
    for x, y, s in [
        (0, 0, 4),
        (W - 1, H - 1, 4),
        (W // 2, 0, 3),
        (0, H // 2, 2),
        (W // 2, H // 2, 6),
        (3, 3, 2),
        (W - 4, H - 4, 2),
    ]:
        (win,) = r.render_patches(cloud, None, K, np.eye(4), W, H, [[x, y]], s)
        ref = R.crop_window(full, x, y, s)
        assert np.array_equal(win.depth, ref.depth) and np.array_equal(win.rgb, ref.rgb), (x, y, s)


@pytest.mark.parametrize("name", ["splat", "numpy"])
def test_exclude_label_equals_render_without_those_points(scene, name):
    pts, cols, T = scene
    labels = np.arange(len(pts)) % 4
    r = get_renderer(name, point_size=2)
    cloud = prepare_cloud(pts, cols, labels)
    centres, halves = np.array([[80, 60], [40, 70]]), np.array([20, 12])
    got = r.render_patches(cloud, None, K, T, W, H, centres, halves, exclude_label=1)
    keep = labels != 1
    want = r.render_patches(pts[keep], cols[keep], K, T, W, H, centres, halves)
    for g, w_ in zip(got, want):
        assert np.array_equal(g.rgb, w_.rgb) and np.allclose(g.depth, w_.depth, rtol=1e-6)
    with pytest.raises(ValueError, match="prepared with labels"):
        r.render_patches(pts, cols, K, T, W, H, centres, halves, exclude_label=1)
    with pytest.raises(ValueError, match="prepared with labels"):  # refused before any window is drawn
        r.render_patches(pts, cols, K, T, W, H, np.zeros((0, 2)), 3, exclude_label=1)
    with pytest.raises(ValueError, match="prepared with labels"):
        r.render(pts, cols, K, T, W, H, exclude_label=1)


@pytest.mark.parametrize("x,y,s", [(5, 4, 2), (0, 0, 3), (9, 7, 4), (-6, 2, 2), (30, 30, 1), (3, 3, 0)])
def test_crop_image_is_a_zero_padded_square(x, y, s):
    img = np.arange(8 * 10 * 3, dtype=np.uint16).reshape(8, 10, 3) + 1
    for a in (img, img[..., 0].astype(np.float32)):
        got = R.crop_image(a, x, y, s)
        assert got.shape == (2 * s + 1, 2 * s + 1) + a.shape[2:] and got.dtype == a.dtype
        for r in range(2 * s + 1):
            for c in range(2 * s + 1):
                v, u = y - s + r, x - s + c
                inside = 0 <= v < a.shape[0] and 0 <= u < a.shape[1]
                assert np.array_equal(got[r, c], a[v, u] if inside else np.zeros_like(a[0, 0]))


def test_render_many_equals_single(scene):
    pts, cols, T = scene
    r = get_renderer("splat", point_size=2)
    T2 = look_at([0.2, 0.4, 0.3], [0.2, -0.1, 0.3])
    many = r.render_many(pts, cols, K, np.stack([T, T2]), W, H)
    assert many.rgb.shape == (2, H, W, 3) and many.depth.shape == (2, H, W)
    for i, t in enumerate((T, T2)):
        one = r.render(pts, cols, K, t, W, H)
        assert np.array_equal(many.rgb[i], one.rgb) and np.array_equal(many.depth[i], one.depth)


def test_splat_culling_keeps_everything_needed():
    """Many clouds and windows: the block culling never drops a point that reaches a window."""
    rng = np.random.default_rng(5)
    r = get_renderer("splat", point_size=3)
    for trial in range(4):
        pts, cols, T = random_scene(4000, seed=10 + trial)
        pts = np.concatenate([pts, pts[:50] * [1, 1, -1]])  # some points behind or beside the camera
        cols = np.concatenate([cols, cols[:50]])
        full = r.render(pts, cols, K, T, W, H)
        centres = np.stack([rng.integers(0, W, 8), rng.integers(0, H, 8)], axis=1)
        halves = rng.integers(2, 15, 8)
        for (x, y), s, win in zip(centres, halves, r.render_patches(pts, cols, K, T, W, H, centres, halves)):
            ref = R.crop_window(full, int(x), int(y), int(s))
            assert np.array_equal(win.depth, ref.depth) and np.array_equal(win.rgb, ref.rgb)


def test_splat_cuda_matches_cpu(scene):
    torch = pytest.importorskip("torch")
    if not torch.cuda.is_available():
        pytest.skip("no CUDA device")
    pts, cols, T = scene
    a = get_renderer("splat", point_size=3).render(pts, cols, K, T, W, H)
    b = get_renderer("splat", point_size=3, device="cuda").render(pts, cols, K, T, W, H)
    assert agreement(a, b)[0] >= 0.999


def test_splat_cuda_unavailable_is_clear():
    torch = pytest.importorskip("torch")
    if torch.cuda.is_available():
        pytest.skip("CUDA is available here")
    with pytest.raises(ValueError, match="cuda.is_available"):
        get_renderer("splat", device="cuda")


def test_torch_threads_restores_the_setting():
    torch = pytest.importorskip("torch")
    before = torch.get_num_threads()
    with R.torch_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before
    with R.torch_threads(None):
        assert torch.get_num_threads() == before
    with pytest.raises(ValueError, match="thread count"):
        with R.torch_threads(0):
            pass


def test_morton_order_is_a_permutation():
    pts = np.random.default_rng(0).normal(size=(1000, 3))
    order = R.morton_order(pts)
    assert np.array_equal(np.sort(order), np.arange(1000))
    # consecutive points are close: mean step far below the mean distance of random pairs
    step = np.linalg.norm(np.diff(pts[order], axis=0), axis=1).mean()
    assert step < 0.3 * np.linalg.norm(pts[:500] - pts[500:], axis=1).mean()


def test_sphere_bounds_hold_every_point_of_the_sphere():
    """Closed form: points sampled in and on random spheres project inside their spheres' bounds."""
    from metrics.render.blocks import sphere_bounds

    rng = np.random.default_rng(7)
    T = look_at([0.12, -0.08, 0.04], [0.0, 0.0, 0.0])
    origin = np.array([0.01, -0.02, 0.03])
    m = 300
    centres = rng.normal(0, 0.1, (m, 3))
    radii = rng.uniform(0.001, 0.05, m)
    b = sphere_bounds(centres, radii, origin, K, T)
    d = rng.normal(size=(m, 200, 3))
    d *= (radii[:, None, None] * rng.uniform(0, 1, (m, 200, 1)) ** (1 / 3)) / np.linalg.norm(
        d, axis=2, keepdims=True
    )
    d[:, :50] *= radii[:, None, None] / np.linalg.norm(d[:, :50], axis=2, keepdims=True)  # on the surface
    world = centres[:, None] + d + origin
    cam = _to_camera(world.reshape(-1, 3), T).reshape(m, 200, 3)
    z = cam[..., 2]
    assert b.front.any() and not b.front.all()
    assert ((z > R.NEAR_M).all(axis=1) | ~b.front).all()
    u = K[0, 0] * cam[..., 0] / z + K[0, 2]
    v = K[1, 1] * cam[..., 1] / z + K[1, 2]
    f = b.front
    eps = 1e-9
    assert (u[f] >= b.umin[f, None] - eps).all() and (u[f] <= b.umax[f, None] + eps).all()
    assert (v[f] >= b.vmin[f, None] - eps).all() and (v[f] <= b.vmax[f, None] + eps).all()
    # the bound is not vacuous: spheres far from the camera get boxes a few times their projected size
    far = f & (_to_camera(centres + origin, T)[:, 2] > 10 * radii)
    span = (u.max(axis=1) - u.min(axis=1))[far]
    assert np.median((b.umax - b.umin)[far] / span) < 1.5
    # spheres reaching the near plane are unbounded (straddle) or behind it
    reach = (z > R.NEAR_M).any(axis=1) & ~b.front
    assert b.straddle[reach].all()


def test_blocks_reaching_keep_every_point_that_lands_in_a_box():
    """Brute force: every point whose projection lands in a box (grown by the margin) is in a block
    :func:`blocks_reaching` returns, for clouds in Morton order with groups of blocks."""
    from metrics.render.blocks import block_positions, block_tree, blocks_reaching, morton_order

    rng = np.random.default_rng(11)
    for trial in range(4):
        pts, _, T = random_scene(5000, seed=20 + trial)
        pts = np.concatenate([pts, pts[:80] * [1, 1, -1]])
        order = morton_order(pts)
        origin = pts.mean(axis=0)
        rel = pts[order] - origin
        tree = block_tree(rel, 16, 8)
        boxes = []
        for _ in range(3):
            x, y, s = int(rng.integers(0, W)), int(rng.integers(0, H)), int(rng.integers(2, 7))
            boxes.append((x - s, x + s, y - s, y + s))
        reached = set(block_positions(blocks_reaching(tree, origin, K, T, boxes, 1.5), 16, len(rel)).tolist())
        cam = _to_camera(rel + origin, T)
        z = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = K[0, 0] * cam[:, 0] / z + K[0, 2]
            v = K[1, 1] * cam[:, 1] / z + K[1, 2]
        lands = np.zeros(len(rel), bool)
        for x0, x1, y0, y1 in boxes:
            lands |= (z > R.NEAR_M) & (u >= x0 - 1.5) & (u <= x1 + 1.5) & (v >= y0 - 1.5) & (v <= y1 + 1.5)
        assert lands.any()
        assert set(np.flatnonzero(lands).tolist()) <= reached
        assert len(reached) < 0.6 * len(rel)  # and the culling culls


def _to_camera(world: np.ndarray, T: np.ndarray) -> np.ndarray:
    """World points into the camera of camera-to-world pose T (numpy's inverse, for the tests)."""
    Tcw = np.linalg.inv(T)
    return world @ Tcw[:3, :3].T + Tcw[:3, 3]
