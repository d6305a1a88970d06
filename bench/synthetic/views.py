"""The views of a synthetic panicle: photos rendered with pyrender/OSMesa, ground truth ray-cast with Open3D.

:func:`render_views` draws the stereo photos off-screen, lit by a point light on the rig ("flash")
or uniformly ("ambient"); :func:`raycast_views` casts one ray per pixel through the same triangles
with Open3D/Embree, which gives exact instance masks and depth; :func:`centres_seen` decides from a
mask which seeds a view shows.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np
import open3d as o3d
import trimesh

from bench.synthetic.mesh import SceneMesh
from bench.synthetic.rig import Rig
from metrics.render.gl import import_pyrender, offscreen_renderer
from reconstruct import camera as cam

_FLIP_YZ = np.diag([1.0, -1.0, -1.0, 1.0])
"""OpenCV camera (y down, z forward) to OpenGL camera (y up, z backward)."""


def render_views(
    mesh: SceneMesh,
    rig: Rig,
    light_intensity: float,
    progress: Callable[[], None] | None = None,
    lighting: str = "flash",
    ambient_level: float = 0.5,
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Yield ``(left_rgb, right_rgb)`` float images in [0, 255] for each pose (pyrender/OSMesa).

    ``lighting="flash"``: a point light half a baseline right of the left camera (the rig centre) plus
    a faint ambient; ``"ambient"``: ``ambient_level`` ambient light only (see :class:`SynthConfig`).

    Parameters
    ----------
    mesh : the panicle's triangles and vertex colours.
    rig : intrinsics, image size, baseline and the true left-camera poses.
    light_intensity : flash intensity relative to the working distance squared.
    progress : called once per pose, after its pair is yielded.
    lighting, ambient_level : as :attr:`SynthConfig.lighting` and :attr:`SynthConfig.ambient_level`.

    Yields
    ------
    left_rgb, right_rgb : (h, w, 3) float64.
    """
    # pyrender is imported here, not at the top: OpenGL must not load before PYOPENGL_PLATFORM is
    # set (import_pyrender sets it), and only rendering needs it.
    pyrender = import_pyrender()
    renderer = offscreen_renderer(rig.width, rig.height)
    pm = _pyrender_mesh(pyrender, mesh)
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
    for T_left in rig.poses_true:
        T_right = T_left @ rig.T_left_right
        flash = T_left @ cam.rigid(None, np.array([rig.baseline / 2.0, 0.0, 0.0]))
        scene.set_pose(light_node, flash)
        imgs = []
        for T in (T_left, T_right):
            scene.set_pose(cam_node, T @ _FLIP_YZ)
            color, _ = renderer.render(scene, flags=pyrender.RenderFlags.NONE)
            imgs.append(color.astype(np.float64))
        yield imgs[0], imgs[1]
        if progress:
            progress()
    scene.clear()


def _pyrender_mesh(pyrender, mesh: SceneMesh):
    """The scene mesh as one matte, vertex-coloured ``pyrender.Mesh`` (smooth vertex normals from trimesh)."""
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    colors = np.concatenate([np.clip(mesh.colors, 0, 255) / 255.0, np.ones((len(mesh.colors), 1))], axis=1)
    material = pyrender.MetallicRoughnessMaterial(metallicFactor=0.0, roughnessFactor=0.6, alphaMode="OPAQUE")
    prim = pyrender.Primitive(
        positions=mesh.vertices.astype(np.float32),
        normals=np.asarray(tm.vertex_normals, dtype=np.float32),
        indices=mesh.faces.astype(np.uint32),
        color_0=colors.astype(np.float32),
        material=material,
        mode=4,  # GL_TRIANGLES
    )
    return pyrender.Mesh([prim])


def raycast_views(
    mesh: SceneMesh, K: np.ndarray, poses: np.ndarray, width: int, height: int
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Yield ``(mask (h, w) int64 seed ids, depth (h, w) float32 metres, 0 = nothing)`` per pose.

    Parameters
    ----------
    mesh : the panicle's triangles and their owners.
    K : (3, 3) intrinsics, pixels.
    poses : (n, 4, 4) camera-to-world poses.
    width, height : image size, pixels.
    """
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


def centres_seen(
    seeds_xyz: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray, mask: np.ndarray
) -> np.ndarray:
    """(n,) bool: the seeds whose centre's own pixel shows that seed in ``mask``.

    Parameters
    ----------
    seeds_xyz : (n, 3) seed centres, metres; seed ``k`` has mask id ``k + 1``.
    K : (3, 3) intrinsics, pixels.
    T_world_cam : (4, 4) camera-to-world pose of the view.
    mask : (h, w) seed ids of the view (:func:`raycast_views`).
    """
    height, width = mask.shape
    uv, _ = cam.project_world(seeds_xyz, K, T_world_cam)
    px = np.rint(uv)
    ok = (
        np.isfinite(px).all(axis=1)
        & (px[:, 0] >= 0)
        & (px[:, 0] < width)
        & (px[:, 1] >= 0)
        & (px[:, 1] < height)
    )
    sid = np.nonzero(ok)[0]
    seen = np.zeros(len(seeds_xyz), dtype=bool)
    seen[sid[mask[px[sid, 1].astype(int), px[sid, 0].astype(int)] == sid + 1]] = True
    return seen
