"""Seeded botany of one sorghum panicle: envelope, seed layers, branches, ellipsoid seeds and glumes.

A panicle is a rachis (main axis, world +z up) with primary branches leaving it along a golden-angle
spiral.  Seeds (ellipsoids of the variety's mean diameter, about 3.3 mm) sit in nested layers under
the panicle's envelope (conical, oval or cylindrical), each layer a relaxed phyllotactic lattice,
packed without interpenetration; seeds close to the rachis are hidden behind outer seeds, as on real
panicles.  Glumes (husks) are thin shells around seed bases.  Every draw comes from the one
generator passed to :func:`build_panicle`, in a fixed order, so a seed gives the same panicle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from bench.synthetic.config import Tier, Variety

_GOLDEN_ANGLE = np.pi * (3.0 - np.sqrt(5.0))
"""Divergence angle of a phyllotactic spiral, radians (about 137.5 degrees)."""


@dataclass(frozen=True)
class PanicleModel:
    """Geometry and ground truth of one panicle (world frame, metres, z up).

    seeds_xyz : (n, 3) seed centres; seeds_axes : (n, 3, 3) rows = the
    ellipsoid's principal directions scaled by its semi-axes; seeds_radius :
    (n,) equivalent-sphere radius; seeds_mass_mg : (n,); seeds_rgb : (n, 3).
    ``height`` and ``radius`` describe the envelope; ``z0`` is its base.
    """

    variety: Variety
    seeds_xyz: np.ndarray
    seeds_axes: np.ndarray
    seeds_radius: np.ndarray
    seeds_mass_mg: np.ndarray
    seeds_rgb: np.ndarray
    branches: list[tuple[np.ndarray, np.ndarray]]
    """(start (3,), end (3,)) of each primary branch, from the rachis to the envelope."""
    husks: list[tuple[np.ndarray, np.ndarray]]
    """(centre (3,), axes (3, 3)) of each glume."""
    height: float
    radius: float
    z0: float
    stem_length: float
    """Length of the stem below the panicle's base, metres."""
    label_text: str | None
    """The digit printed on the stem's label; ``None`` without a label."""


def _envelope(shape: str, h: np.ndarray) -> np.ndarray:
    """Relative envelope radius in [0, 1] at relative height h in [0, 1]."""
    h = np.clip(h, 0.0, 1.0)
    if shape == "conical":
        return np.clip(1.05 * (1.0 - h) ** 0.75, 0.0, 1.0) * np.clip(h / 0.08, 0.3, 1.0)
    if shape == "oval":
        return np.sin(np.pi * np.clip(h, 0.0, 1.0)) ** 0.6
    if shape == "cylindrical":
        return np.clip(np.minimum(h / 0.12, (1.0 - h) / 0.12), 0.25, 1.0) ** 0.5
    # The shapes come from the fixed VARIETIES table, not from the user: another one is a bug.
    raise ValueError(f"unknown panicle shape {shape!r}")


def orthonormal_frame(direction: np.ndarray) -> np.ndarray:
    """(3, 3) rows: two unit vectors orthogonal to ``direction`` (3,), then the unit direction."""
    d = direction / np.linalg.norm(direction)
    helper = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    a = np.cross(d, helper)
    a /= np.linalg.norm(a)
    b = np.cross(d, a)
    return np.stack([a, b, d])


def _shell_profile(
    shape: str, R: float, H: float, inset: float, nz: int = 400
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Surface of revolution ``inset`` (metres) inside the envelope.

    Returns (relative height (nz,), radius rho (nz,) metres, cumulative area from the base (nz,) m²).
    """
    h = np.linspace(0.0, 1.0, nz)
    rho = np.clip(_envelope(shape, h) * R - inset, 0.0, None)
    dz = H / (nz - 1)
    ds = np.sqrt(dz**2 + np.diff(rho) ** 2)
    dA = 2 * np.pi * 0.5 * (rho[1:] + rho[:-1]) * ds
    return h, rho, np.concatenate([[0.0], np.cumsum(dA)])


def _shells(shape: str, R: float, H: float, r_seed: float, spacing: float) -> list[tuple[float, int]]:
    """(inset, number of seeds) of each seed layer: phyllotactic shells 1.8 seed radii apart."""
    # Area per seed: a hexagonal cell at this spacing, enlarged by 1/0.88 since a
    # relaxed disordered layer reaches ~88 % of the hexagonal density.
    cell = np.sqrt(3.0) / 2.0 * spacing**2 / 0.88
    out = []
    k = 0
    while True:
        inset = r_seed + k * 1.8 * r_seed
        _, rho, area = _shell_profile(shape, R, H, inset)
        if rho.max() < 2.2 * r_seed:
            break
        out.append((inset, int(area[-1] / cell)))
        k += 1
    return out


def build_panicle(rng: np.random.Generator, tier: Tier, variety: Variety, target_seeds: int) -> PanicleModel:
    """Grow a panicle of about ``target_seeds`` seeds (exact count is in the result).

    Seeds sit in nested layers under the envelope, each a phyllotactic
    (golden-angle) lattice, as spikelets are arranged on real panicles: the
    outer layer is nearly closed on compact varieties and hides the inner
    ones; loose varieties space their seeds wider and show more of the inside.

    Parameters
    ----------
    rng : the panicle's geometry generator; the steps below draw from it in this order.
    tier : sets the aspect range and whether the stem carries a label.
    variety : shape, packing, seed size, colour, mass and glume density.
    target_seeds : the seed count the envelope is sized for.
    """
    r_seed = variety.seed_diameter_mm / 2000.0  # metres
    aspect = rng.uniform(*tier.aspect_range) * variety.height_scale
    spacing = _layer_spacing(variety, r_seed)
    R = _envelope_radius(variety.shape, aspect, r_seed, spacing, target_seeds)
    H = aspect * 2.0 * R
    z0 = -H / 2.0
    cand, cand_layer = _layer_candidates(rng, variety.shape, R, H, z0, r_seed, spacing)
    xyz, radius = _place_seeds(rng, cand, cand_layer, r_seed, spacing, target_seeds)
    branches = _branches(rng, variety.shape, R, H, z0, r_seed)
    axes = _seed_axes(rng, xyz, radius)
    n = len(xyz)
    mass = variety.seed_mass_mg * (radius / r_seed) ** 3 * np.exp(rng.normal(0, 0.05, size=n))
    rgb = _seed_colours(rng, variety, n)
    husks = _husks(rng, xyz, axes, radius, variety.husk_density)
    label = None
    if tier.label:
        label = str(int(rng.integers(1, 10)))
    return PanicleModel(variety, xyz, axes, radius, mass, rgb, branches, husks, H, R, z0, 0.6 * H, label)


def _layer_spacing(variety: Variety, r_seed: float) -> float:
    """Centre spacing on a layer, metres: touching seeds (2 r) on compact varieties, gaps on loose ones."""
    return 2.0 * r_seed * (0.86 + 0.4 * max(0.0, 0.38 - variety.packing))


def _envelope_radius(shape: str, aspect: float, r_seed: float, spacing: float, target_seeds: int) -> float:
    """Envelope radius R (metres) whose layers hold about ``target_seeds``: 40 bisection steps."""
    lo, hi = 3 * r_seed, 200 * r_seed
    for _ in range(40):
        R = 0.5 * (lo + hi)
        n = sum(c for _, c in _shells(shape, R, aspect * 2 * R, r_seed, spacing))
        lo, hi = (R, hi) if n < target_seeds else (lo, R)
    return hi


def _layer_candidates(
    rng: np.random.Generator, shape: str, R: float, H: float, z0: float, r_seed: float, spacing: float
) -> tuple[np.ndarray, np.ndarray]:
    """Candidate seed centres of every layer, outermost first: ((m, 3) metres, (m,) layer index).

    Each layer is a golden-angle spiral with equal area per seed, randomly phased, relaxed
    towards a hexagonal lattice (:func:`_relax_layer`) and jittered by 0.05 seed radii.
    """
    pts, layer = [], []
    for k, (inset, count) in enumerate(_shells(shape, R, H, r_seed, spacing)):
        h, rho, area = _shell_profile(shape, R, H, inset)
        a_i = (np.arange(count) + rng.uniform(0.3, 0.7, count)) / count * area[-1]
        hz = np.interp(a_i, area, h)
        rz = np.interp(hz, h, rho)
        phi = (
            np.arange(count) * _GOLDEN_ANGLE
            + rng.uniform(0, 2 * np.pi)
            + rng.normal(0, 0.1 * r_seed, count) / np.maximum(rz, r_seed)
        )
        keep = rz >= 1.2 * r_seed
        p = np.stack([rz * np.cos(phi), rz * np.sin(phi), z0 + hz * H], axis=1)[keep]
        p = _relax_layer(p, spacing, h, rho, z0, H)
        p += rng.normal(0, 0.05 * r_seed, size=p.shape)
        pts.append(p)
        layer.append(np.full(len(p), k))
    return np.concatenate(pts), np.concatenate(layer)


def _place_seeds(
    rng: np.random.Generator,
    cand: np.ndarray,
    cand_layer: np.ndarray,
    r_seed: float,
    spacing: float,
    target_seeds: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Seeds from the candidates: ((n, 3) centres, (n,) equivalent-sphere radii), metres.

    Each candidate draws a log-normal radius (7 %); :func:`_pack` drops overlapping ones.
    """
    radii_all = np.exp(rng.normal(0.0, 0.07, size=len(cand))) * r_seed
    accepted = _pack(cand, radii_all, len(cand), factor=0.85 * spacing / (2.0 * r_seed))
    if len(accepted) > target_seeds:
        # Too many: thin the innermost layers (random seeds), never the outer surface.
        order = np.lexsort((rng.uniform(size=len(accepted)), -cand_layer[accepted]))
        accepted = np.sort(accepted[order[len(accepted) - target_seeds :]])
    return cand[accepted], radii_all[accepted]


def _branches(
    rng: np.random.Generator, shape: str, R: float, H: float, z0: float, r_seed: float
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Primary branches along a golden-angle spiral, from the rachis to the envelope: (start, end) pairs."""
    n_nodes = max(8, int(H / (1.5 * r_seed)))
    branches: list[tuple[np.ndarray, np.ndarray]] = []
    for j in range(n_nodes):
        hz_j = (j + 0.5) / n_nodes
        env = _envelope(shape, hz_j) * R
        if env < 1.2 * r_seed:
            continue
        phi_j = j * _GOLDEN_ANGLE + rng.normal(0, 0.15)
        elev = np.deg2rad(rng.uniform(25, 55))
        out = np.array([np.cos(phi_j) * np.cos(elev), np.sin(phi_j) * np.cos(elev), np.sin(elev)])
        base = np.array([0.0, 0.0, z0 + hz_j * H])
        branches.append((base, base + out * (env - 0.5 * r_seed) / np.cos(elev)))
    return branches


def _semi_axes(radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ellipsoid semi-axes (a, c) of equal volume to spheres of ``radius`` (n,): c = 1.25 a."""
    a = radius / 1.25 ** (1.0 / 3.0)
    return a, a * 1.25


def _seed_axes(rng: np.random.Generator, xyz: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """(n, 3, 3) ellipsoid axes: the long axis along the spikelet, which points outward and upward."""
    radial = xyz[:, :2] / np.linalg.norm(xyz[:, :2], axis=1, keepdims=True)
    dirs = np.concatenate([radial * 0.85, np.full((len(xyz), 1), 0.5)], axis=1) + rng.normal(
        0, 0.25, size=(len(xyz), 3)
    )
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    n = len(xyz)
    a, c = _semi_axes(radius)
    axes = np.zeros((n, 3, 3))
    for i in range(n):
        f = orthonormal_frame(dirs[i])
        spin = rng.uniform(0, 2 * np.pi)
        e0 = np.cos(spin) * f[0] + np.sin(spin) * f[1]
        e1 = np.cross(f[2], e0)
        axes[i] = np.stack([e0 * a[i] * rng.uniform(0.92, 1.0), e1 * a[i], f[2] * c[i]])
    return axes


def _seed_colours(rng: np.random.Generator, variety: Variety, n: int) -> np.ndarray:
    """(n, 3) float64 RGB in [0, 255]: the variety's colour, a brightness per seed and noise per channel."""
    base_rgb = np.asarray(variety.seed_rgb, dtype=np.float64)
    return np.clip(
        base_rgb * np.exp(rng.normal(0, 0.08, size=(n, 1))) + rng.normal(0, 8, size=(n, 3)), 0, 255
    )


def _husks(
    rng: np.random.Generator, xyz: np.ndarray, axes: np.ndarray, radius: np.ndarray, density: float
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Glumes, (centre (3,), axes (3, 3)) each: one or two thin shells at the base of some seeds.

    A seed has glumes with probability ``density``, a second one (the other side) with probability 1/2.
    """
    a, c = _semi_axes(radius)
    husks: list[tuple[np.ndarray, np.ndarray]] = []
    for i in np.nonzero(rng.uniform(size=len(xyz)) < density)[0]:
        for side in (1.0, -1.0)[: 1 + int(rng.uniform() < 0.5)]:
            d = axes[i][2] / np.linalg.norm(axes[i][2])
            e0 = axes[i][0] / np.linalg.norm(axes[i][0])
            e1 = np.cross(d, e0)
            centre = xyz[i] - d * 0.45 * c[i] + side * e0 * 0.55 * a[i]
            tilt = d * 0.9 + side * e0 * 0.45
            tilt /= np.linalg.norm(tilt)
            n_vec = np.cross(tilt, e1)
            husks.append((centre, np.stack([tilt * c[i] * 0.95, e1 * a[i] * 0.75, n_vec * a[i] * 0.12])))
    return husks


def _relax_layer(
    p: np.ndarray, spacing: float, h: np.ndarray, rho: np.ndarray, z0: float, H: float, iters: int = 40
) -> np.ndarray:
    """Push points on a layer apart until neighbours are about ``spacing`` apart.

    A few steps of pairwise repulsion (each pair closer than ``spacing`` moves
    apart by half the overlap), re-projected onto the layer's surface of
    revolution after each step: the golden-angle lattice becomes close to
    hexagonal, as pressed-together seeds are.

    Parameters
    ----------
    p : (m, 3) points on the layer, metres.
    spacing : target distance between neighbours, metres.
    h, rho : (nz,) the layer's profile: relative height and radius (metres), from :func:`_shell_profile`.
    z0, H : the envelope's base and height, metres.
    iters : at most this many steps (fewer when no pair is closer than ``spacing``).
    """
    p = p.copy()
    for _ in range(iters):
        pairs = cKDTree(p).query_pairs(spacing, output_type="ndarray")
        if len(pairs) == 0:
            break
        d = p[pairs[:, 1]] - p[pairs[:, 0]]
        dist = np.linalg.norm(d, axis=1, keepdims=True)
        push = 0.5 * (spacing - dist) * d / np.maximum(dist, 1e-12)
        delta = np.zeros_like(p)
        np.add.at(delta, pairs[:, 0], -push)
        np.add.at(delta, pairs[:, 1], push)
        p += delta
        z = np.clip(p[:, 2], z0, z0 + H)
        r = np.interp((z - z0) / H, h, rho)
        phi = np.arctan2(p[:, 1], p[:, 0])
        p = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    return p


def _pack(xyz: np.ndarray, radii: np.ndarray, limit: int, factor: float = 0.75) -> np.ndarray:
    """Greedy non-overlap packing: indices (in input order) of accepted spheres.

    A candidate is accepted when its distance to every accepted centre is at
    least ``factor`` x the sum of radii (ellipsoids may touch, not interpenetrate
    much), until ``limit`` are accepted.  Accepted centres are binned on a grid
    of the largest diameter, so a candidate is compared with its 27 cells only.

    Parameters
    ----------
    xyz : (m, 3) candidate centres, metres, in order of preference.
    radii : (m,) their radii, metres.
    limit : stop after this many are accepted.
    factor : fraction of the sum of radii two centres must keep apart.
    """
    cell = 2.0 * float(radii.max())
    grid: dict[tuple[int, int, int], list[int]] = {}
    keys = np.floor(xyz / cell).astype(np.int64)
    accepted: list[int] = []
    for i in range(len(xyz)):
        k = keys[i]
        if _overlaps_accepted(i, xyz, radii, factor, grid, k):
            continue
        accepted.append(i)
        grid.setdefault((int(k[0]), int(k[1]), int(k[2])), []).append(i)
        if len(accepted) >= limit:
            break
    return np.asarray(accepted, dtype=np.int64)


def _overlaps_accepted(
    i: int,
    xyz: np.ndarray,
    radii: np.ndarray,
    factor: float,
    grid: dict[tuple[int, int, int], list[int]],
    k: np.ndarray,
) -> bool:
    """Whether candidate ``i`` (in grid cell ``k``) comes closer than allowed to an accepted centre."""
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                for j in grid.get((k[0] + dx, k[1] + dy, k[2] + dz), ()):
                    if np.sum((xyz[i] - xyz[j]) ** 2) < (factor * (radii[i] + radii[j])) ** 2:
                        return True
    return False
