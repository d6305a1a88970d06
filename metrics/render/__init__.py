"""Off-screen point-cloud renderers: OSMesa/pyrender reference, torch splat, numpy oracle.

Every back end draws the same picture of a coloured cloud seen by an OpenCV
pinhole camera (x right, y down, z forward; pose ``T_world_cam`` camera-to-world;
metres; the centre of the top-left pixel is ``(u, v) = (0, 0)``):

* A point at camera depth ``z > NEAR_M`` whose centre projects to ``(u, v)``
  is drawn only when its centre pixel ``(floor(u + 1/2), floor(v + 1/2))`` lies
  inside the image (OpenGL clips a point by its centre: a wide point whose
  centre is outside does not spill into the border).
* ``point_size = k`` pixels: the point covers the k x k square of pixels ``i``
  with ``u - k/2 < i <= u + k/2`` (rows likewise).  For odd ``k`` that is the
  square centred on ``round(u)``; for even ``k`` it is anchored on ``floor(u)``
  (pixels ``floor(u) - k/2 + 1 .. floor(u) + k/2``), which is what OpenGL's
  point rasterisation does (measured on llvmpipe, see ``tests/test_render.py``).
* Nearest depth wins; equal depths go to the lower point index.
* The depth image holds the camera z (metres, float32) of the winning point,
  0 where no point landed; the RGB image is the winner's colour, black where empty.

Back ends (:func:`get_renderer`):

``osmesa``
    pyrender's ``OffscreenRenderer`` through OSMesa (llvmpipe), points as GL
    point primitives with ``RenderFlags.FLAT`` (vertex colours, no lighting).
    One GL context per process, shared with the synthetic generator through
    :mod:`metrics.gl` (pyrender meshes bind to the context they were first
    drawn in); a cloud's mesh is built once and reused across cameras.  Near
    and far planes hug the cloud's bounding sphere so the 24-bit depth buffer
    stays within ~1e-6 relative.  MSAA: pyrender enables ``GL_MULTISAMPLE``
    and, on platforms with framebuffer objects, draws into a 4x multisample buffer
    resolved with a linear blit, which would blend colours at point edges.  The
    OSMesa platform reports no framebuffer support, so pyrender draws straight
    into OSMesa's single-sample default buffer (``GL_SAMPLE_BUFFERS == 0``) and
    ``GL_MULTISAMPLE`` has no effect: colours and depths are exact (verified by
    the tests).  We refuse any ``PYOPENGL_PLATFORM`` other than ``osmesa`` (EGL
    would take the multisample path).  llvmpipe snaps window coordinates so
    that points land ``1/512`` px off (``floor(u + 1/2 - 1/512)``,
    ``floor(v + 1/2 + 1/512)``); we shift the principal point by
    :data:`OSMESA_SUBPIXEL_SHIFT_PX` to cancel it, which takes pixel agreement
    with the exact projector from ~99.2 % to ~99.99 %.
``splat``
    torch z-buffer: project (float32, intrinsics folded into one 3x3 matrix),
    pack ``key = depth_bits << 32 | point_index`` into one int64 (positive
    float32 bit patterns order like the floats), ``scatter_reduce('amin')``
    the keys into a size-1 buffer, then a separable k x k minimum filter over
    the keys gives the k x k squares with the depth test (the square of a
    point is the k x k window ending at its anchor ``floor(u + k/2)``).
    Colour and depth are decoded from the winning key (ties: lower index).
    The cloud is kept in Morton order (coherent scatters) in blocks of
    :data:`SPLAT_BLOCK` points whose projected bounding boxes bound where they
    can land: a full render only fills, filters and decodes the bounding box
    of the cloud's projection, and :meth:`SplatRenderer.render_patches` only
    projects the blocks that can reach its windows.  CPU or CUDA (``device``).
``numpy``
    A plain float64 projector (the reference; the tests keep their own naive
    loop as a second oracle): it writes every point's k x k square explicitly
    and keeps the nearest per pixel with a lexicographic sort.

A cloud can be validated and converted once with :func:`prepare_cloud`; every
``render*`` method accepts either ``(points, colors)`` arrays or a
:class:`PreparedCloud` (with ``colors=None``), and back ends cache their
device copies on it.
"""

import lazy_loader as _lazy

# The back ends are imported on first use: ``splat`` needs torch, ``osmesa`` pyrender and OpenGL.
__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submod_attrs={
        "base": [
            "NEAR_M",
            "PreparedCloud",
            "Render",
            "Renderer",
            "camera_frame",
            "crop_window",
            "prepare_cloud",
            "without_label",
        ],
        "registry": ["BACKENDS", "RENDERERS", "get_renderer", "renderer_names"],
        "reference": ["NumpyRenderer"],
        "splat": ["SPLAT_BLOCK", "SplatRenderer", "morton_order", "torch_threads"],
        "osmesa": ["OSMESA_SUBPIXEL_SHIFT_PX", "OsmesaRenderer", "osmesa_sample_buffers"],
        "gl": ["import_pyrender", "offscreen_renderer", "release"],
    },
)
