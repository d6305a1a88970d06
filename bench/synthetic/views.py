"""TODO: module docstring."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from bench.synthetic.mesh import SceneMesh
from bench.synthetic.rig import Rig
from reconstruct import camera as cam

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

    from metrics.render import import_pyrender, offscreen_renderer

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
