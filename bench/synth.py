"""Procedural sorghum panicles with full ground truth, written as dataset v1.

A panicle is a rachis (main axis, world +z up) with primary branches leaving
it along a golden-angle spiral; seeds (ellipsoids, ~3.3 mm mean diameter) are
packed along the branches and their spikelets, without interpenetration, up
to the panicle's envelope (conical, oval or cylindrical).  Glumes (husks) are
thin shells around seed bases, the stem carries an optional printed label.
Seeds close to the rachis are hidden behind outer seeds, as on real panicles.

Images are rendered off-screen with pyrender/OSMesa from a calibrated,
rectified stereo rig on a double ring of poses (about 5 cm between
neighbours), lit by a point light at the rig ("flash"; ``SynthConfig.lighting =
"ambient"`` lights it uniformly instead).  Ground truth
(instance masks, depth) is ray-cast exactly with Open3D/Embree on the same
triangles.  ``poses.json`` holds arm kinematics: the true poses corrupted by a
fixed hand-eye calibration error plus small per-pose jitter; the truth is in
``gt/poses_true.json``.

Everything random is drawn from ``numpy.random.default_rng`` seeded by
``SeedSequence([seed, panicle_index])``: the same seed gives the same bytes.
"""

from __future__ import annotations

import csv
import io
import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from reconstruct import camera as cam
from reconstruct.dataset import write_poses
from reconstruct.io import write_json, write_npy, write_png, write_text

log = logging.getLogger(__name__)

SEED_DIAMETER_MM = 3.3
"""Mean sorghum seed diameter from the paper (Introduction)."""


# ------------------------------------------------------------------ configs


@dataclass(frozen=True)
class Tier:
    """Scale of a synthetic benchmark tier (see DESIGN.md, "Tiers").

    The camera geometry is derived so that a seed spans ``seed_px`` pixels:
    ring radius from the 5 cm spacing between neighbouring poses, focal length
    from the seed size at the panicle's near surface.
    """

    name: str
    n_panicles: int
    """Default number of panicles."""
    seeds_range: tuple[int, int]
    """Target seed count per panicle is drawn uniformly from this range."""
    n_views: int
    """Total number of stereo pairs (two rings of ``n_views // 2``)."""
    width: int
    height: int
    pose_spacing_m: float = 0.05
    """Distance between neighbouring poses along a ring (the paper: 5 cm)."""
    ring_dz_m: float = 0.05
    """Vertical distance between the two rings."""
    seed_px: float = 15.0
    """Target image diameter of a seed on the near side of the panicle, pixels."""
    baseline_ratio: float = 0.125
    """Stereo baseline as a fraction of the camera-to-axis distance.

    0.125 gives a near-surface disparity of about f/8 (tiny 29 px, small 95 px,
    paper 170 px): with SGBM's 1/16 px sub-pixel steps that is a depth step of
    0.05-0.2 mm, far below a seed, while the two views stay close enough that
    few seed flanks are seen by one camera only.
    """
    aspect_range: tuple[float, float] = (2.2, 3.2)
    """Panicle height / maximum diameter."""
    label: bool = True
    """Draw a printed label on the stem."""

    @property
    def ring_radius_m(self) -> float:
        return (self.n_views // 2) * self.pose_spacing_m / (2 * np.pi)


TIERS: dict[str, Tier] = {
    "tiny": Tier("tiny", 3, (100, 250), 16, 320, 240, ring_dz_m=0.02),
    "small": Tier("small", 10, (400, 1200), 48, 640, 480, ring_dz_m=0.04),
    "paper": Tier("paper", 100, (1000, 4000), 86, 1440, 1080, ring_dz_m=0.05),
}


@dataclass(frozen=True)
class Variety:
    """Traits of one sorghum variety."""

    name: str
    shape: str
    """Envelope along the height: ``conical`` (widest at the base), ``oval`` (widest mid-way) or ``cylindrical``."""
    packing: float
    """Fraction of the envelope volume filled by seeds: compact ~0.35, loose ~0.18."""
    height_scale: float
    """Multiplies the aspect ratio (taller, narrower panicles > 1)."""
    seed_diameter_mm: float
    """Mean seed diameter (equivalent sphere)."""
    seed_rgb: tuple[int, int, int]
    """Mean seed colour."""
    husk_density: float
    """Fraction of seeds with glumes around their base."""
    husk_rgb: tuple[int, int, int]
    seed_mass_mg: float
    """Mean mass of one seed (milligrams)."""


VARIETIES: tuple[Variety, ...] = (
    Variety("redlan", "oval", 0.33, 1.0, 3.3, (170, 72, 40), 0.35, (120, 90, 60), 26.0),
    Variety("btx623", "conical", 0.30, 1.1, 3.2, (215, 180, 120), 0.25, (190, 160, 110), 24.0),
    Variety("sc170", "cylindrical", 0.34, 1.2, 3.4, (200, 150, 90), 0.45, (90, 70, 50), 27.0),
    Variety("pi533", "oval", 0.20, 0.9, 3.1, (140, 60, 35), 0.55, (70, 50, 35), 21.0),
    Variety("tx430", "conical", 0.36, 0.8, 3.5, (225, 200, 150), 0.20, (200, 180, 130), 29.0),
    Variety("pi655", "oval", 0.24, 1.3, 3.0, (185, 110, 60), 0.40, (140, 110, 80), 20.0),
    Variety("rio", "cylindrical", 0.22, 1.0, 3.6, (160, 95, 55), 0.30, (110, 80, 55), 31.0),
    Variety("sc35", "conical", 0.18, 1.2, 3.2, (205, 160, 80), 0.60, (150, 120, 70), 25.0),
    Variety("kafir", "oval", 0.38, 0.85, 3.4, (230, 215, 170), 0.15, (180, 170, 140), 28.0),
    Variety("hegari", "cylindrical", 0.28, 1.15, 3.3, (120, 55, 40), 0.50, (60, 45, 35), 23.0),
)


@dataclass(frozen=True)
class SynthConfig:
    """Everything that decides a synthetic dataset."""

    tier: Tier
    n_panicles: int
    seed: int = 0
    """Master seed: panicle i uses ``SeedSequence([seed, i])``."""
    hand_eye_trans_m: float = 0.003
    """Norm of the fixed hand-eye translation error (camera frame), metres."""
    hand_eye_rot_rad: float = float(np.deg2rad(0.3))
    """Angle of the fixed hand-eye rotation error, radians."""
    jitter_trans_m: float = 0.0003
    """Per-pose translation jitter, standard deviation per axis, metres."""
    jitter_rot_rad: float = float(np.deg2rad(0.03))
    """Per-pose rotation jitter, standard deviation per axis, radians."""
    image_noise: float = 2.0
    """Standard deviation of additive sensor noise, 8-bit grey levels."""
    light_intensity: float = 1.6
    """Flash intensity relative to the working distance squared (pyrender candela / m²)."""
    lighting: str = "flash"
    """``"flash"``: a point light on the rig, as on the paper's flash stereo camera, so shading moves
    with the camera (a seed's bright side faces whichever camera took the photo).  ``"ambient"``:
    uniform light only, so a surface point looks the same from every view and a reconstruction with
    the true poses and depths reprojects one photo onto another exactly; for separating geometric
    error from view-dependent appearance (``bench/metric_bias.py``)."""
    ambient_level: float = 0.5
    """Ambient light of ``lighting="ambient"`` (pyrender units; 0.5 gives seed pixels about the flash's brightness)."""
    seed_subdivisions: int = 2
    """Icosphere subdivisions of a seed mesh (2 = 162 vertices)."""

    def __post_init__(self) -> None:
        if self.lighting not in LIGHTINGS:
            raise ValueError(f"unknown lighting {self.lighting!r}; choose one of {', '.join(LIGHTINGS)}")


LIGHTINGS = ("flash", "ambient")
"""Valid values of :attr:`SynthConfig.lighting`."""


def make_config(tier: str = "tiny", n_panicles: int | None = None, seed: int = 0, **overrides) -> SynthConfig:
    """A :class:`SynthConfig` for a named tier."""
    if tier not in TIERS:
        raise ValueError(f"unknown tier {tier!r}; choose one of {', '.join(TIERS)}")
    t = TIERS[tier]
    n = t.n_panicles if n_panicles is None else int(n_panicles)
    if n < 1:
        raise ValueError(f"--panicles must be >= 1; got {n}")
    return SynthConfig(tier=t, n_panicles=n, seed=int(seed), **overrides)


# ------------------------------------------------------------------ geometry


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
    husks: list[tuple[np.ndarray, np.ndarray]]
    """(centre (3,), axes (3, 3)) of each glume."""
    height: float
    radius: float
    z0: float
    stem_length: float
    label_text: str | None


def _envelope(shape: str, h: np.ndarray) -> np.ndarray:
    """Relative envelope radius in [0, 1] at relative height h in [0, 1]."""
    h = np.clip(h, 0.0, 1.0)
    if shape == "conical":
        return np.clip(1.05 * (1.0 - h) ** 0.75, 0.0, 1.0) * np.clip(h / 0.08, 0.3, 1.0)
    if shape == "oval":
        return np.sin(np.pi * np.clip(h, 0.0, 1.0)) ** 0.6
    if shape == "cylindrical":
        return np.clip(np.minimum(h / 0.12, (1.0 - h) / 0.12), 0.25, 1.0) ** 0.5
    raise ValueError(f"unknown panicle shape {shape!r}")


def _shape_factor(shape: str) -> float:
    """Envelope volume / enclosing cylinder volume (numerically)."""
    h = np.linspace(0, 1, 2001)
    return float(np.mean(_envelope(shape, h) ** 2))


def _orthonormal_frame(direction: np.ndarray) -> np.ndarray:
    """(3, 3) rows: two unit vectors orthogonal to ``direction``, then the direction."""
    d = direction / np.linalg.norm(direction)
    helper = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    a = np.cross(d, helper)
    a /= np.linalg.norm(a)
    b = np.cross(d, a)
    return np.stack([a, b, d])


def _shell_profile(
    shape: str, R: float, H: float, inset: float, nz: int = 400
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Surface of revolution ``inset`` inside the envelope: (z_rel (nz,), rho (nz,), cumulative area (nz,))."""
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
    """
    r_seed = variety.seed_diameter_mm / 2000.0  # metres
    aspect = rng.uniform(*tier.aspect_range) * variety.height_scale
    # Centre spacing on a layer: touching seeds (2 r) on compact varieties, gaps on loose ones.
    spacing = 2.0 * r_seed * (0.86 + 0.4 * max(0.0, 0.38 - variety.packing))
    lo, hi = 3 * r_seed, 200 * r_seed
    for _ in range(40):  # bisection on the envelope radius for the target count
        R = 0.5 * (lo + hi)
        n = sum(c for _, c in _shells(variety.shape, R, aspect * 2 * R, r_seed, spacing))
        lo, hi = (R, hi) if n < target_seeds else (lo, R)
    R = hi
    H = aspect * 2.0 * R
    z0 = -H / 2.0
    golden = np.pi * (3.0 - np.sqrt(5.0))
    pts, layer = [], []
    for k, (inset, count) in enumerate(_shells(variety.shape, R, H, r_seed, spacing)):
        h, rho, area = _shell_profile(variety.shape, R, H, inset)
        a_i = (np.arange(count) + rng.uniform(0.3, 0.7, count)) / count * area[-1]
        hz = np.interp(a_i, area, h)
        rz = np.interp(hz, h, rho)
        phi = (
            np.arange(count) * golden
            + rng.uniform(0, 2 * np.pi)
            + rng.normal(0, 0.1 * r_seed, count) / np.maximum(rz, r_seed)
        )
        keep = rz >= 1.2 * r_seed
        p = np.stack([rz * np.cos(phi), rz * np.sin(phi), z0 + hz * H], axis=1)[keep]
        p = _relax_layer(p, spacing, h, rho, z0, H)
        p += rng.normal(0, 0.05 * r_seed, size=p.shape)
        pts.append(p)
        layer.append(np.full(len(p), k))
    cand = np.concatenate(pts)
    cand_layer = np.concatenate(layer)
    radii_all = np.exp(rng.normal(0.0, 0.07, size=len(cand))) * r_seed
    accepted = _pack(cand, radii_all, len(cand), factor=0.85 * spacing / (2.0 * r_seed))
    if len(accepted) > target_seeds:
        # Too many: thin the innermost layers (random seeds), never the outer surface.
        order = np.lexsort((rng.uniform(size=len(accepted)), -cand_layer[accepted]))
        accepted = np.sort(accepted[order[len(accepted) - target_seeds :]])
    xyz = cand[accepted]
    radius = radii_all[accepted]
    # Primary branches along a golden-angle spiral, from the rachis to the envelope.
    n_nodes = max(8, int(H / (1.5 * r_seed)))
    branches: list[tuple[np.ndarray, np.ndarray]] = []
    for j in range(n_nodes):
        hz_j = (j + 0.5) / n_nodes
        env = _envelope(variety.shape, hz_j) * R
        if env < 1.2 * r_seed:
            continue
        phi_j = j * golden + rng.normal(0, 0.15)
        elev = np.deg2rad(rng.uniform(25, 55))
        out = np.array([np.cos(phi_j) * np.cos(elev), np.sin(phi_j) * np.cos(elev), np.sin(elev)])
        base = np.array([0.0, 0.0, z0 + hz_j * H])
        branches.append((base, base + out * (env - 0.5 * r_seed) / np.cos(elev)))
    # Spikelets point outward and upward from the rachis.
    radial = xyz[:, :2] / np.linalg.norm(xyz[:, :2], axis=1, keepdims=True)
    dirs = np.concatenate([radial * 0.85, np.full((len(xyz), 1), 0.5)], axis=1) + rng.normal(
        0, 0.25, size=(len(xyz), 3)
    )
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    n = len(xyz)
    # Ellipsoid axes: long axis along the spikelet direction, c = 1.25 a, equal volume.
    a = radius / 1.25 ** (1.0 / 3.0)
    c = a * 1.25
    axes = np.zeros((n, 3, 3))
    for i in range(n):
        f = _orthonormal_frame(dirs[i])
        spin = rng.uniform(0, 2 * np.pi)
        e0 = np.cos(spin) * f[0] + np.sin(spin) * f[1]
        e1 = np.cross(f[2], e0)
        axes[i] = np.stack([e0 * a[i] * rng.uniform(0.92, 1.0), e1 * a[i], f[2] * c[i]])
    mass = variety.seed_mass_mg * (radius / r_seed) ** 3 * np.exp(rng.normal(0, 0.05, size=n))
    base_rgb = np.asarray(variety.seed_rgb, dtype=np.float64)
    rgb = np.clip(base_rgb * np.exp(rng.normal(0, 0.08, size=(n, 1))) + rng.normal(0, 8, size=(n, 3)), 0, 255)

    husks: list[tuple[np.ndarray, np.ndarray]] = []
    for i in np.nonzero(rng.uniform(size=n) < variety.husk_density)[0]:
        for side in (1.0, -1.0)[: 1 + int(rng.uniform() < 0.5)]:
            d = axes[i][2] / np.linalg.norm(axes[i][2])
            e0 = axes[i][0] / np.linalg.norm(axes[i][0])
            e1 = np.cross(d, e0)
            centre = xyz[i] - d * 0.45 * c[i] + side * e0 * 0.55 * a[i]
            tilt = d * 0.9 + side * e0 * 0.45
            tilt /= np.linalg.norm(tilt)
            n_vec = np.cross(tilt, e1)
            husks.append((centre, np.stack([tilt * c[i] * 0.95, e1 * a[i] * 0.75, n_vec * a[i] * 0.12])))

    label = None
    if tier.label:
        label = str(int(rng.integers(1, 10)))
    return PanicleModel(variety, xyz, axes, radius, mass, rgb, branches, husks, H, R, z0, 0.6 * H, label)


def _relax_layer(
    p: np.ndarray, spacing: float, h: np.ndarray, rho: np.ndarray, z0: float, H: float, iters: int = 40
) -> np.ndarray:
    """Push points on a layer apart until neighbours are about ``spacing`` apart.

    A few steps of pairwise repulsion (each pair closer than ``spacing`` moves
    apart by half the overlap), re-projected onto the layer's surface of
    revolution after each step: the golden-angle lattice becomes close to
    hexagonal, as pressed-together seeds are.
    """
    from scipy.spatial import cKDTree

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
    much), until ``limit`` are accepted.
    """
    cell = 2.0 * float(radii.max())
    grid: dict[tuple[int, int, int], list[int]] = {}
    keys = np.floor(xyz / cell).astype(np.int64)
    accepted: list[int] = []
    for i in range(len(xyz)):
        k = keys[i]
        ok = True
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                for dz in (-1, 0, 1):
                    for j in grid.get((k[0] + dx, k[1] + dy, k[2] + dz), ()):
                        if np.sum((xyz[i] - xyz[j]) ** 2) < (factor * (radii[i] + radii[j])) ** 2:
                            ok = False
                            break
                    if not ok:
                        break
                if not ok:
                    break
            if not ok:
                break
        if ok:
            accepted.append(i)
            grid.setdefault((int(k[0]), int(k[1]), int(k[2])), []).append(i)
            if len(accepted) >= limit:
                break
    return np.asarray(accepted, dtype=np.int64)


# ------------------------------------------------------------------ meshes


def _icosphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(s.vertices, dtype=np.float64), np.asarray(s.faces, dtype=np.int64)


def _smooth_vertex_noise(
    rng: np.random.Generator, n: int, faces: np.ndarray, n_vert: int, steps: int = 1
) -> np.ndarray:
    """(n, n_vert) per-seed vertex noise, smoothed over the mesh by averaging with neighbours."""
    noise = rng.normal(0, 1, size=(n, n_vert))
    if steps:
        import scipy.sparse as sp

        e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
        A = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n_vert, n_vert)).tocsr()
        A = ((A + A.T) > 0).astype(np.float64) + sp.eye(n_vert)
        A = sp.diags(1.0 / np.asarray(A.sum(axis=1)).ravel()) @ A
        for _ in range(steps):
            noise = (A @ noise.T).T
        noise /= noise.std(axis=1, keepdims=True) + 1e-12
    return noise


def _cylinder(
    p0: np.ndarray, p1: np.ndarray, radius: float, sections: int = 8
) -> tuple[np.ndarray, np.ndarray]:
    """Open cylinder mesh between two points."""
    d = p1 - p0
    f = _orthonormal_frame(d)
    ang = np.linspace(0, 2 * np.pi, sections, endpoint=False)
    ring = np.cos(ang)[:, None] * f[0] + np.sin(ang)[:, None] * f[1]
    v = np.concatenate([p0 + radius * ring, p1 + radius * ring])
    i = np.arange(sections)
    j = (i + 1) % sections
    faces = np.concatenate([np.stack([i, j, i + sections], 1), np.stack([j, j + sections, i + sections], 1)])
    return v, faces


@dataclass
class SceneMesh:
    """All triangles of a panicle, with a per-vertex colour and a per-triangle owner.

    owner : (m,) int64, the seed_id (1-based) of a seed triangle, 0 for husk/stem/branch.
    """

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray
    owner: np.ndarray
    parts: list = field(default_factory=list)


def build_scene_mesh(rng: np.random.Generator, model: PanicleModel, subdivisions: int = 2) -> SceneMesh:
    """Triangulate every part of the panicle; seeds get smooth per-vertex texture."""
    sv, sf = _icosphere(subdivisions)
    n = len(model.seeds_xyz)
    verts = [
        np.einsum("vk,nkj->nvj", sv, model.seeds_axes).reshape(-1, 3)
        + np.repeat(model.seeds_xyz, len(sv), axis=0)
    ]
    faces = [(sf[None] + (np.arange(n) * len(sv))[:, None, None]).reshape(-1, 3)]
    owner = [np.repeat(np.arange(1, n + 1), len(sf))]
    # Seed texture: smooth mottling plus a darker attachment pole (the hilum side).
    noise = _smooth_vertex_noise(rng, n, sf, len(sv))
    pole = sv[:, 2]  # template +z maps onto the spikelet direction (outward)
    shade = 1.0 + 0.22 * noise - 0.25 * np.clip(-pole, 0, 1)[None] ** 2
    cols = model.seeds_rgb[:, None, :] * shade[:, :, None]
    colors = [np.clip(cols, 0, 255).reshape(-1, 3)]
    base = n * len(sv)

    def add(v: np.ndarray, f: np.ndarray, rgb: np.ndarray) -> None:
        nonlocal base
        verts.append(v)
        faces.append(f + base)
        owner.append(np.zeros(len(f), dtype=np.int64))
        colors.append(np.broadcast_to(rgb, (len(v), 3)).astype(np.float64) if rgb.ndim == 1 else rgb)
        base += len(v)

    # Husks: flattened ellipsoids, low subdivision.
    hv, hf = _icosphere(1)
    husk_rgb = np.asarray(model.variety.husk_rgb, dtype=np.float64)
    for centre, axes in model.husks:
        v = hv @ axes + centre
        col = np.clip(husk_rgb * np.exp(rng.normal(0, 0.1)) + rng.normal(0, 10, size=(len(hv), 3)), 0, 255)
        add(v, hf, col)
    stem_rgb = np.array([95.0, 120.0, 60.0])
    for p0, p1 in model.branches:
        v, f = _cylinder(p0, p1, 0.0004, 6)
        add(v, f, stem_rgb * 1.1)
    # Rachis through the panicle and the stem below it.
    top = np.array([0.0, 0.0, model.z0 + model.height * 0.98])
    bottom = np.array([0.0, 0.0, model.z0 - model.stem_length])
    v, f = _cylinder(bottom, top, _stem_radius(model), 16)
    add(v, f, stem_rgb)
    if model.label_text is not None:
        lv, lf, lc = _label_mesh(model)
        add(lv, lf, lc)
    return SceneMesh(
        np.concatenate(verts), np.concatenate(faces), np.concatenate(colors), np.concatenate(owner)
    )


def _stem_radius(model: PanicleModel) -> float:
    """Stem (and rachis) radius, metres: thicker for larger panicles."""
    return 0.0015 if model.height < 0.08 else 0.003


def _label_mesh(model: PanicleModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A printed paper label wrapped half-way around the stem, with a digit on it."""
    import cv2

    stem_r = _stem_radius(model) * 1.15
    h = min(0.25 * model.stem_length, 6 * stem_r * 2)
    nu, nv = 48, 32
    bitmap = np.full((nv, nu), 235, dtype=np.uint8)
    cv2.putText(
        bitmap, model.label_text, (nu // 2 - 9, nv - 7), cv2.FONT_HERSHEY_SIMPLEX, 0.9, 20, 2, cv2.LINE_AA
    )
    ang = np.linspace(-np.pi / 2, np.pi / 2, nu)
    zs = np.linspace(
        model.z0 - 0.3 * model.stem_length + h / 2, model.z0 - 0.3 * model.stem_length - h / 2, nv
    )
    A, Z = np.meshgrid(ang, zs)
    v = np.stack([stem_r * np.cos(A), stem_r * np.sin(A), Z], axis=-1).reshape(-1, 3)
    idx = np.arange(nu * nv).reshape(nv, nu)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    f = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)])
    col = np.repeat(bitmap.reshape(-1, 1).astype(np.float64), 3, axis=1)
    return v, f, col


# ------------------------------------------------------------------ cameras


@dataclass(frozen=True)
class Rig:
    """Calibrated stereo rig and the capture trajectory."""

    K: np.ndarray
    width: int
    height: int
    baseline: float
    poses_true: np.ndarray
    """(n, 4, 4) left-camera poses, camera-to-world."""

    @property
    def T_left_right(self) -> np.ndarray:
        return cam.rigid(None, np.array([self.baseline, 0.0, 0.0]))


def make_rig(tier: Tier, model: PanicleModel) -> Rig:
    """Double ring of left-camera poses around the panicle axis, looking at it."""
    R_ring = tier.ring_radius_m
    near = R_ring - model.radius
    f = tier.seed_px * near / (SEED_DIAMETER_MM / 1000.0)
    K = cam.make_K(f, f, (tier.width - 1) / 2.0, (tier.height - 1) / 2.0)
    b = tier.baseline_ratio * R_ring
    per_ring = tier.n_views // 2
    zc = model.z0 + model.height / 2.0
    poses = []
    for ring, dz in enumerate((-tier.ring_dz_m / 2.0, tier.ring_dz_m / 2.0)):
        for k in range(per_ring):
            phi = 2 * np.pi * (k + 0.5 * ring) / per_ring
            eye_rig = np.array([R_ring * np.cos(phi), R_ring * np.sin(phi), zc + dz])
            target = np.array([0.0, 0.0, zc + 0.3 * dz])
            T = cam.look_at(eye_rig, target)
            # The rig centre sits on the ring; the left camera is half a baseline to its left.
            T[:3, 3] = eye_rig - T[:3, 0] * (b / 2.0)
            poses.append(T)
    return Rig(K, tier.width, tier.height, b, np.stack(poses))


def kinematic_poses(
    rng: np.random.Generator, poses_true: np.ndarray, config: SynthConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Arm-kinematics poses: ``T_kin = T_true @ E @ J_i``.

    E is a fixed hand-eye error (a rotation of exactly ``hand_eye_rot_rad``
    about a random axis and a translation of norm ``hand_eye_trans_m`` in a
    random direction, camera frame); J_i is per-pose jitter with per-axis
    standard deviations ``jitter_rot_rad`` / ``jitter_trans_m``.
    Returns ``(poses_kin (n, 4, 4), E (4, 4))``.
    """
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    tdir = rng.normal(size=3)
    tdir /= np.linalg.norm(tdir)
    E = cam.small_transform(axis * config.hand_eye_rot_rad, tdir * config.hand_eye_trans_m)
    out = []
    for T in poses_true:
        J = cam.small_transform(
            rng.normal(0, config.jitter_rot_rad, 3), rng.normal(0, config.jitter_trans_m, 3)
        )
        out.append(T @ E @ J)
    return np.stack(out), E


# ------------------------------------------------------------------ rendering


def render_views(
    mesh: SceneMesh,
    rig: Rig,
    light_intensity: float,
    progress: Callable[[], None] | None = None,
    lighting: str = "flash",
    ambient_level: float = 0.5,
):
    """Yield ``(left_rgb, right_rgb)`` float images in [0, 255] for each pose (pyrender/OSMesa).

    ``lighting="flash"``: a point light half a baseline right of the left camera (the rig centre) plus
    a faint ambient; ``"ambient"``: ``ambient_level`` ambient light only (see :class:`SynthConfig`).
    """
    import trimesh

    from metrics.gl import import_pyrender, offscreen_renderer

    pyrender = import_pyrender()
    renderer = offscreen_renderer(rig.width, rig.height)
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    colors = np.concatenate([np.clip(mesh.colors, 0, 255) / 255.0, np.ones((len(mesh.colors), 1))], axis=1)
    material = pyrender.MetallicRoughnessMaterial(metallicFactor=0.0, roughnessFactor=0.6, alphaMode="OPAQUE")
    prim = pyrender.Primitive(
        positions=mesh.vertices.astype(np.float32),
        normals=np.asarray(tm.vertex_normals, dtype=np.float32),
        indices=mesh.faces.astype(np.uint32),
        color_0=colors.astype(np.float32),
        material=material,
        mode=4,
    )
    pm = pyrender.Mesh([prim])
    flash_on = lighting == "flash"
    ambient = 0.03 if flash_on else float(ambient_level)
    scene = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 1.0], ambient_light=[ambient] * 3)
    scene.add(pm)
    K = rig.K
    camera = pyrender.IntrinsicsCamera(K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5, znear=0.005, zfar=5.0)
    cam_node = scene.add(camera, pose=np.eye(4))
    dist = float(np.linalg.norm(rig.poses_true[0][:3, 3][:2]))
    light = pyrender.PointLight(color=np.ones(3), intensity=light_intensity * dist**2 if flash_on else 0.0)
    light_node = scene.add(light, pose=np.eye(4))
    flip = np.diag([1.0, -1.0, -1.0, 1.0])
    for T_left in rig.poses_true:
        T_right = T_left @ rig.T_left_right
        flash = T_left @ cam.rigid(None, np.array([rig.baseline / 2.0, 0.0, 0.0]))
        scene.set_pose(light_node, flash)
        imgs = []
        for T in (T_left, T_right):
            scene.set_pose(cam_node, T @ flip)
            color, _ = renderer.render(scene, flags=pyrender.RenderFlags.NONE)
            imgs.append(color.astype(np.float64))
        yield imgs[0], imgs[1]
        if progress:
            progress()
    scene.clear()


def raycast_views(mesh: SceneMesh, K: np.ndarray, poses: np.ndarray, width: int, height: int):
    """Yield ``(mask (h, w) int64 seed ids, depth (h, w) float32 metres, 0 = nothing)`` per pose."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32))
    )
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    d_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
    owner_ext = np.concatenate([mesh.owner, [0]])
    for T in poses:
        d_world = d_cam @ T[:3, :3].T  # camera z component is 1 -> t_hit is z-depth
        rays = np.concatenate([np.broadcast_to(T[:3, 3], d_world.shape), d_world], axis=-1).astype(np.float32)
        ans = scene.cast_rays(o3d.core.Tensor(rays), nthreads=0)
        t = ans["t_hit"].numpy()
        prim = ans["primitive_ids"].numpy().astype(np.int64)
        hit = np.isfinite(t)
        prim[~hit] = len(mesh.owner)
        mask = owner_ext[prim]
        depth = np.where(hit, t, 0.0).astype(np.float32)
        yield mask, depth


# ------------------------------------------------------------------ writer


def frame_id(i: int) -> str:
    return f"{i:03d}"


def synth_panicle(
    root: Path, index: int, config: SynthConfig, progress: Callable[[], None] | None = None
) -> dict:
    """Generate panicle ``index`` into ``root/<panicle_id>``; returns its panicles.csv row."""
    ss = np.random.SeedSequence([config.seed, index])
    rng_geom, rng_tex, rng_pose, rng_noise = (np.random.default_rng(s) for s in ss.spawn(4))
    tier = config.tier
    variety = (
        VARIETIES[index % len(VARIETIES)]
        if tier.name == "paper"
        else VARIETIES[int(rng_geom.integers(len(VARIETIES)))]
    )
    target = int(rng_geom.integers(tier.seeds_range[0], tier.seeds_range[1] + 1))
    model = build_panicle(rng_geom, tier, variety, target)
    mesh = build_scene_mesh(rng_tex, model, config.seed_subdivisions)
    rig = make_rig(tier, model)
    poses_kin, E = kinematic_poses(rng_pose, rig.poses_true, config)
    pid = f"p{index:03d}"
    out = root / pid
    ids = [frame_id(i) for i in range(len(rig.poses_true))]
    n_seeds = len(model.seeds_xyz)
    seen = np.zeros(n_seeds + 1, dtype=bool)
    seed_px: list[float] = []

    for i, ((left, right), (mask, depth)) in enumerate(
        zip(
            render_views(mesh, rig, config.light_intensity, progress, config.lighting, config.ambient_level),
            raycast_views(mesh, rig.K, rig.poses_true, rig.width, rig.height),
        )
    ):
        fid = ids[i]
        for side, img in (("left", left), ("right", right)):
            noisy = img + rng_noise.normal(0, config.image_noise, size=img.shape)
            write_png(out / side / f"{fid}.png", np.clip(np.rint(noisy), 0, 255).astype(np.uint8))
        write_png(out / "masks" / f"{fid}.png", mask.astype(np.uint16))
        present, areas = np.unique(mask, return_counts=True)
        areas = areas[present > 0]
        present = present[present > 0]
        seed_px.extend(
            (2.0 * np.sqrt(areas[areas >= 0.5 * np.percentile(areas, 90)] / np.pi)).tolist()
            if len(areas)
            else []
        )
        write_json(out / "scores" / f"{fid}.json", {str(int(k)): 1.0 for k in present})
        write_npy(out / "gt" / "depth" / f"{fid}.npy", depth)
        # A seed is visible when its centre's own pixel shows it in some left image.
        uv, z = cam.project_world(model.seeds_xyz, rig.K, rig.poses_true[i])
        px = np.rint(uv)
        ok = (
            np.isfinite(px).all(axis=1)
            & (px[:, 0] >= 0)
            & (px[:, 0] < rig.width)
            & (px[:, 1] >= 0)
            & (px[:, 1] < rig.height)
        )
        sid = np.nonzero(ok)[0]
        hit = mask[px[sid, 1].astype(int), px[sid, 0].astype(int)] == sid + 1
        seen[sid[hit] + 1] = True

    calib = {
        "width": rig.width,
        "height": rig.height,
        "K_left": rig.K.tolist(),
        "K_right": rig.K.tolist(),
        "T_left_right": rig.T_left_right.tolist(),
    }
    write_json(out / "calib.json", calib)
    write_poses(out / "poses.json", ids, poses_kin)
    write_poses(out / "gt" / "poses_true.json", ids, rig.poses_true, extra={"hand_eye_error": E.tolist()})
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["seed_id", "x", "y", "z", "radius", "mass_mg", "visible"])
    for k in range(n_seeds):
        x, y, zz = model.seeds_xyz[k]
        w.writerow(
            [
                k + 1,
                repr(float(x)),
                repr(float(y)),
                repr(float(zz)),
                repr(float(model.seeds_radius[k])),
                f"{model.seeds_mass_mg[k]:.4f}",
                int(seen[k + 1]),
            ]
        )
    write_text(out / "gt" / "seeds.csv", buf.getvalue())
    weight_g = float(np.round(model.seeds_mass_mg.sum() / 1000.0, 4))
    write_json(
        out / "gt" / "panicle.json",
        {
            "variety": variety.name,
            "shape": variety.shape,
            "height_m": model.height,
            "radius_m": model.radius,
            "n_seeds": n_seeds,
            "n_visible": int(seen.sum()),
            "seed_weight_g": weight_g,
            "label": model.label_text,
            "target_seeds": target,
            "z0_m": model.z0,
            "stem_radius_m": _stem_radius(model),
            "seed_px_median": float(np.median(seed_px)) if seed_px else 0.0,
            "lighting": config.lighting,
        },
    )
    return {
        "panicle_id": pid,
        "variety": variety.name,
        "gt_seed_count": n_seeds,
        "gt_seed_weight_g": f"{weight_g:.4f}",
    }


def _check_resume(out: Path, config: SynthConfig) -> None:
    """Refuse to add to a folder synthesised with other settings (any but the panicle count)."""
    import json

    meta = out / "synth.json"
    if meta.is_file():
        try:
            old = json.loads(meta.read_text())["config"]
        except (ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"{meta}: unreadable ({exc}); synthesise into a new folder") from None
        old.setdefault("lighting", "flash")  # written before lighting was a setting
        from reconstruct.io import dumps_json

        new = json.loads(
            dumps_json({**asdict(config), "tier": asdict(config.tier)})
        )  # as synth.json holds it

        def show(d: dict, k: str):
            return d[k].get("name") if k == "tier" and isinstance(d[k], dict) else d[k]

        diff = [
            f"{k} {show(old, k)!r}, not {show(new, k)!r}"
            for k in new
            if k != "n_panicles" and k in old and old[k] != new[k]
        ]
        if diff:
            raise ValueError(
                f"{meta}: this dataset was synthesised with other settings ({'; '.join(diff)}); "
                "synthesise into a new folder"
            )
    for done in sorted(out.glob("p*/gt/panicle.json")):
        lighting = json.loads(done.read_text()).get(
            "lighting", "flash"
        )  # written before lighting was a setting
        if lighting != config.lighting:
            raise ValueError(
                f"{done}: this panicle was rendered with lighting {lighting!r}, not {config.lighting!r}; "
                "synthesise into a new folder"
            )


def synth_dataset(out: Path, config: SynthConfig, progress_factory=None) -> list[dict]:
    """Write a whole synthetic dataset (dataset v1 + gt/) to ``out``.

    Panicles already complete (their ``gt/panicle.json`` exists, which is
    written last) are kept, so an interrupted run resumes.  A folder written
    with other settings (a finished dataset's ``synth.json``, or a kept
    panicle's lighting) is refused with a ValueError instead of being mixed.
    """
    out = Path(out)
    _check_resume(out, config)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    total = config.n_panicles * config.tier.n_views
    bar = progress_factory(total) if progress_factory else None
    for i in range(config.n_panicles):
        pid = f"p{i:03d}"
        done = out / pid / "gt" / "panicle.json"
        if done.is_file() and (out / pid / "calib.json").is_file():
            import json

            info = json.loads(done.read_text())
            rows.append(
                {
                    "panicle_id": pid,
                    "variety": info["variety"],
                    "gt_seed_count": info["n_seeds"],
                    "gt_seed_weight_g": f"{info['seed_weight_g']:.4f}",
                }
            )
            if bar:
                bar.update(config.tier.n_views)
            continue
        rows.append(synth_panicle(out, i, config, progress=(lambda: bar.update(1)) if bar else None))
    if bar:
        bar.close()
    buf = io.StringIO()
    w = csv.DictWriter(
        buf, fieldnames=["panicle_id", "variety", "gt_seed_count", "gt_seed_weight_g"], lineterminator="\n"
    )
    w.writeheader()
    w.writerows(rows)
    write_text(out / "panicles.csv", buf.getvalue())
    tier = asdict(config.tier)
    write_json(
        out / "synth.json",
        {"format_version": 1, "generator": "panicle-bench synth", "config": {**asdict(config), "tier": tier}},
    )
    return rows
