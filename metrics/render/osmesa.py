"""TODO: module docstring."""

from __future__ import annotations

import os
import sys

import numpy as np

from metrics.render.base import NEAR_M, PreparedCloud, Render, Renderer
from reconstruct.camera import invert

OSMESA_SUBPIXEL_SHIFT_PX = 1.0 / 512.0
"""llvmpipe's measured point-placement offset, pixels; added to cx and subtracted from cy for pyrender."""


# ---------------------------------------------------------------- OSMesa / pyrender


def _import_pyrender():
    """pyrender for OSMesa via :mod:`metrics.gl`; refuses a platform that would multisample."""
    platform = os.environ.get("PYOPENGL_PLATFORM")
    if platform is None and "OpenGL" in sys.modules:
        raise RuntimeError(
            "the osmesa renderer needs PYOPENGL_PLATFORM=osmesa set before OpenGL is imported; "
            "OpenGL was already imported without it (set it in the environment)"
        )
    if platform not in (None, "osmesa"):
        raise RuntimeError(
            f"the osmesa renderer needs PYOPENGL_PLATFORM=osmesa; found {platform!r} "
            "(other platforms draw through pyrender's 4x multisample buffer)"
        )
    from metrics.render.gl import import_pyrender

    try:
        return import_pyrender()
    except ImportError as exc:
        raise RuntimeError(str(exc)) from None


def _offscreen(width: int, height: int):
    """pyrender and the process's shared OffscreenRenderer (:func:`metrics.gl.offscreen_renderer`) at this size.

    pyrender's OSMesa platform has no framebuffer objects, so a size change makes
    ``OffscreenRenderer.render`` delete and recreate the GL context; meshes are freed
    with it and uploaded again on their next draw.
    """
    pyrender = _import_pyrender()
    from metrics.render.gl import offscreen_renderer

    return pyrender, offscreen_renderer(width, height)


def osmesa_sample_buffers() -> int:
    """``GL_SAMPLE_BUFFERS`` of the shared OSMesa context (0: no multisampling)."""
    _, r = _offscreen(8, 8)
    from OpenGL import GL

    r._platform.make_current()
    return int(GL.glGetIntegerv(GL.GL_SAMPLE_BUFFERS))


class OsmesaRenderer(Renderer):
    """pyrender + OSMesa reference renderer (see the module docstring)."""

    name = "osmesa"

    def _mesh(self, pyrender, cloud: PreparedCloud):
        """The cloud's pyrender point mesh, built once per process (pyrender re-uploads it as needed)."""
        cached = cloud.cache.get("osmesa")
        if cached is None or cached[0] != os.getpid():
            cached = (
                os.getpid(),
                pyrender.Mesh.from_points(cloud.points.astype(np.float32), colors=cloud.colors),
            )
            cloud.cache["osmesa"] = cached
        return cached[1]

    def _render(self, cloud: PreparedCloud, K: np.ndarray, T: np.ndarray, w: int, h: int) -> Render:
        empty = Render(np.zeros((h, w, 3), np.uint8), np.zeros((h, w), np.float32))
        if len(cloud) == 0:
            return empty
        # Near and far planes from the cloud's bounding sphere: tight planes keep the
        # 24-bit depth buffer precise (relative error ~ 6e-8 z / znear).
        Tcw = invert(T)
        if "bbox" not in cloud.cache:
            cloud.cache["bbox"] = (cloud.points.min(axis=0), cloud.points.max(axis=0))
        lo, hi = cloud.cache["bbox"]
        centre = (lo + hi) / 2.0
        radius = float(np.linalg.norm(hi - lo) / 2.0)
        zc = float((Tcw[:3, :3] @ centre + Tcw[:3, 3])[2])
        if zc + radius <= NEAR_M:
            return empty
        znear = max(zc - radius, NEAR_M) * 0.999
        zfar = (zc + radius) * 1.001 + 1e-6
        pyrender, r = _offscreen(w, h)
        r.point_size = float(self.point_size)
        scene = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 0.0], ambient_light=[1.0, 1.0, 1.0])
        scene.add(self._mesh(pyrender, cloud))
        camera = pyrender.IntrinsicsCamera(
            fx=K[0, 0],
            fy=K[1, 1],
            cx=K[0, 2] + 0.5 + OSMESA_SUBPIXEL_SHIFT_PX,  # pyrender puts pixel centres at +0.5
            cy=K[1, 2] + 0.5 - OSMESA_SUBPIXEL_SHIFT_PX,
            znear=znear,
            zfar=zfar,
        )
        scene.add(camera, pose=T @ np.diag([1.0, -1.0, -1.0, 1.0]))  # OpenCV -> GL camera axes
        rgb, depth = r.render(scene, flags=pyrender.RenderFlags.FLAT)
        rgb = np.ascontiguousarray(rgb[..., :3])
        depth = np.ascontiguousarray(depth, dtype=np.float32)
        rgb[depth == 0] = 0
        return Render(rgb, depth)
