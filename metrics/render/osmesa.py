"""The ``osmesa`` back end: pyrender's ``OffscreenRenderer`` through OSMesa (llvmpipe).

Points are drawn as GL point primitives with ``RenderFlags.FLAT`` (vertex colours, no
lighting), which is what the contract of :mod:`metrics.render.base` describes:

* One GL context per process, shared with the synthetic generator through
  :mod:`metrics.render.gl` (pyrender meshes bind to the context they were first drawn
  in); a cloud's mesh is built once and reused across cameras.
* Near and far planes hug the cloud's bounding sphere so the 24-bit depth buffer stays
  within ~1e-6 relative.
* No multisampling.  pyrender enables ``GL_MULTISAMPLE`` and, on platforms with
  framebuffer objects, draws into a 4x multisample buffer resolved with a linear blit,
  which would blend colours at point edges.  The OSMesa platform reports no framebuffer
  support, so pyrender draws straight into OSMesa's single-sample default buffer
  (``GL_SAMPLE_BUFFERS == 0``) and ``GL_MULTISAMPLE`` has no effect: colours and depths
  are exact (the tests check it with :func:`osmesa_sample_buffers`).  Any
  ``PYOPENGL_PLATFORM`` other than ``osmesa`` is refused (EGL would take the multisample
  path).
* llvmpipe snaps window coordinates so that points land ``1/512`` px off
  (``floor(u + 1/2 - 1/512)``, ``floor(v + 1/2 + 1/512)``); the principal point is
  shifted by :data:`OSMESA_SUBPIXEL_SHIFT_PX` to cancel it, so that pixels agree with
  the exact projector.

pyrender and OpenGL are imported on first use (:func:`metrics.render.gl.import_pyrender`):
``PYOPENGL_PLATFORM`` must be set before OpenGL is imported, and the other back ends do not
need them.
"""

from __future__ import annotations

import os
import sys

import numpy as np

from metrics.render.base import NEAR_M, PreparedCloud, Render, Renderer
from metrics.render.gl import import_pyrender, offscreen_renderer
from reconstruct.camera import invert

OSMESA_SUBPIXEL_SHIFT_PX = 1.0 / 512.0
"""llvmpipe's point-placement offset, pixels; added to cx and subtracted from cy for pyrender."""


def _import_pyrender():
    """pyrender for OSMesa via :mod:`metrics.render.gl`; refuses a platform that would multisample."""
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
    try:
        return import_pyrender()
    except ImportError as exc:
        raise RuntimeError(str(exc)) from None


def _offscreen(width: int, height: int):
    """pyrender and the process's shared OffscreenRenderer (:func:`metrics.render.gl.offscreen_renderer`).

    The renderer's viewport is set to ``width`` x ``height``.  pyrender's OSMesa platform has
    no framebuffer objects, so a size change makes ``OffscreenRenderer.render`` delete and
    recreate the GL context; meshes are freed with it and uploaded again on their next draw.
    """
    pyrender = _import_pyrender()
    return pyrender, offscreen_renderer(width, height)


def osmesa_sample_buffers() -> int:
    """``GL_SAMPLE_BUFFERS`` of the shared OSMesa context (0: no multisampling)."""
    _, r = _offscreen(8, 8)
    # OpenGL only now: _offscreen has checked PYOPENGL_PLATFORM and imported it through pyrender.
    from OpenGL import GL

    r._platform.make_current()  # pyrender has no public call to make its context current
    return int(GL.glGetIntegerv(GL.GL_SAMPLE_BUFFERS))


def _depth_planes(cloud: PreparedCloud, T: np.ndarray) -> tuple[float, float] | None:
    """GL near and far planes (metres) around the cloud's bounding sphere; None when it is behind the camera.

    Tight planes keep the 24-bit depth buffer precise (relative error ~ 6e-8 z / znear).
    """
    Tcw = invert(T)
    if "bbox" not in cloud.cache:
        cloud.cache["bbox"] = (cloud.points.min(axis=0), cloud.points.max(axis=0))
    lo, hi = cloud.cache["bbox"]
    centre = (lo + hi) / 2.0
    radius = float(np.linalg.norm(hi - lo) / 2.0)
    zc = float((Tcw[:3, :3] @ centre + Tcw[:3, 3])[2])
    if zc + radius <= NEAR_M:
        return None
    znear = max(zc - radius, NEAR_M) * 0.999
    zfar = (zc + radius) * 1.001 + 1e-6
    return znear, zfar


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
        """Draw the cloud's point mesh with a pyrender camera at the cloud's depth planes."""
        empty = Render(np.zeros((h, w, 3), np.uint8), np.zeros((h, w), np.float32))
        planes = _depth_planes(cloud, T) if len(cloud) else None
        if planes is None:
            return empty
        znear, zfar = planes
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
