"""One triangle mesh of a panicle: ellipsoid seeds, glumes, branches, the rachis and stem, a label.

Every part is triangulated into a single :class:`SceneMesh` with a colour per vertex and an owner
per triangle (the seed id, or 0), so that the photos (:func:`bench.synthetic.views.render_views`)
and the exact ground truth (:func:`bench.synthetic.views.raycast_views`) come from the same triangles.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import scipy.sparse as sp
import trimesh

from bench.synthetic.botany import PanicleModel, orthonormal_frame

_STEM_RGB = np.array([95.0, 120.0, 60.0])
"""Colour of the stem and rachis; branches are 10 % lighter."""


def _icosphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit icosphere: ((v, 3) float64 vertices, (f, 3) int64 faces)."""
    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(s.vertices, dtype=np.float64), np.asarray(s.faces, dtype=np.int64)


def _smooth_vertex_noise(
    rng: np.random.Generator, n: int, faces: np.ndarray, n_vert: int, steps: int = 1
) -> np.ndarray:
    """(n, n_vert) per-seed vertex noise, smoothed over the mesh by averaging with neighbours."""
    noise = rng.normal(0, 1, size=(n, n_vert))
    if steps:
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
    """Open cylinder mesh between two points (3,), metres: ((2 sections, 3) vertices, faces)."""
    d = p1 - p0
    f = orthonormal_frame(d)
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

    vertices : (v, 3) float64, metres; faces : (m, 3) int64; colors : (v, 3) float64 RGB in [0, 255];
    owner : (m,) int64, the seed_id (1-based) of a seed triangle, 0 for husk/stem/branch.
    """

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray
    owner: np.ndarray


def build_scene_mesh(rng: np.random.Generator, model: PanicleModel, subdivisions: int = 2) -> SceneMesh:
    """Triangulate every part of the panicle; seeds get smooth per-vertex texture.

    Parameters
    ----------
    rng : the texture generator: seed mottling first, then each glume's colour.
    model : the panicle.
    subdivisions : icosphere subdivisions of a seed (2 = 162 vertices).
    """
    verts, faces, colors, owner = _seed_triangles(rng, model, subdivisions)
    base = len(verts)
    parts_v, parts_f, parts_c, parts_o = [verts], [faces], [colors], [owner]
    for v, f, rgb in _other_parts(rng, model):
        parts_v.append(v)
        parts_f.append(f + base)
        parts_o.append(np.zeros(len(f), dtype=np.int64))
        parts_c.append(np.broadcast_to(rgb, (len(v), 3)).astype(np.float64) if rgb.ndim == 1 else rgb)
        base += len(v)
    return SceneMesh(
        np.concatenate(parts_v), np.concatenate(parts_f), np.concatenate(parts_c), np.concatenate(parts_o)
    )


def _seed_triangles(
    rng: np.random.Generator, model: PanicleModel, subdivisions: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every seed as a deformed icosphere: (vertices, faces, (v, 3) colours, (m,) owner = seed id)."""
    sv, sf = _icosphere(subdivisions)
    n = len(model.seeds_xyz)
    verts = np.einsum("vk,nkj->nvj", sv, model.seeds_axes).reshape(-1, 3) + np.repeat(
        model.seeds_xyz, len(sv), axis=0
    )
    faces = (sf[None] + (np.arange(n) * len(sv))[:, None, None]).reshape(-1, 3)
    owner = np.repeat(np.arange(1, n + 1), len(sf))
    # Seed texture: smooth mottling plus a darker attachment pole (the hilum side).
    noise = _smooth_vertex_noise(rng, n, sf, len(sv))
    pole = sv[:, 2]  # template +z maps onto the spikelet direction (outward)
    shade = 1.0 + 0.22 * noise - 0.25 * np.clip(-pole, 0, 1)[None] ** 2
    cols = model.seeds_rgb[:, None, :] * shade[:, :, None]
    return verts, faces, np.clip(cols, 0, 255).reshape(-1, 3), owner


def _other_parts(
    rng: np.random.Generator, model: PanicleModel
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Glumes, branches, rachis + stem and the label, in that order: (vertices, faces, colour) each.

    The colour is (3,) for a uniform part or (v, 3) per vertex.
    """
    parts = []
    # Husks: flattened ellipsoids, low subdivision.
    hv, hf = _icosphere(1)
    husk_rgb = np.asarray(model.variety.husk_rgb, dtype=np.float64)
    for centre, axes in model.husks:
        col = np.clip(husk_rgb * np.exp(rng.normal(0, 0.1)) + rng.normal(0, 10, size=(len(hv), 3)), 0, 255)
        parts.append((hv @ axes + centre, hf, col))
    for p0, p1 in model.branches:
        v, f = _cylinder(p0, p1, 0.0004, 6)
        parts.append((v, f, _STEM_RGB * 1.1))
    # Rachis through the panicle and the stem below it.
    top = np.array([0.0, 0.0, model.z0 + model.height * 0.98])
    bottom = np.array([0.0, 0.0, model.z0 - model.stem_length])
    v, f = _cylinder(bottom, top, stem_radius(model), 16)
    parts.append((v, f, _STEM_RGB))
    if model.label_text is not None:
        parts.append(_label_mesh(model))
    return parts


def stem_radius(model: PanicleModel) -> float:
    """Stem (and rachis) radius, metres: thicker for larger panicles."""
    return 0.0015 if model.height < 0.08 else 0.003


def _label_mesh(model: PanicleModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A printed paper label wrapped half-way around the stem, with a digit on it.

    Returns (vertices, faces, (v, 3) colours): a 48 x 32 grid whose grey levels are the label's
    bitmap, so the digit is texture, not geometry.
    """
    stem_r = stem_radius(model) * 1.15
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
