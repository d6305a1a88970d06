"""Off-screen point-cloud renderers: OSMesa/pyrender reference, torch splat and surfels, numpy oracle.

Every back end draws the same picture of a coloured cloud seen by an OpenCV pinhole
camera; that rasterisation contract (which pixels a point of size k covers, nearest wins,
depth 0 = empty) is stated with the interface in :mod:`metrics.render.base`.

Back ends (:func:`get_renderer`, :mod:`metrics.render.registry`):

``splat`` (:mod:`metrics.render.splat`)
    torch z-buffer splatting on the CPU or CUDA, the fast default of the scores.
``surfel`` (:mod:`metrics.render.surfel`)
    torch surface splatting: every point an oriented disc, every pixel decided at its
    centre by a ray-disc test, nearby discs blended (CPU or CUDA).
``osmesa`` (:mod:`metrics.render.osmesa`)
    pyrender's off-screen renderer through OSMesa (GL point primitives), sharing the
    process's GL context with the synthetic generator (:mod:`metrics.render.gl`).
``numpy`` (:mod:`metrics.render.reference`)
    A plain float64 projector, the reference the others are tested against.
"""

import lazy_loader as _lazy

# The back ends are imported on first use: ``splat`` and ``surfel`` need torch, ``osmesa`` pyrender
# and OpenGL.
__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submod_attrs={
        "base": [
            "NEAR_M",
            "PreparedCloud",
            "Render",
            "Renderer",
            "crop_image",
            "crop_window",
            "has_label",
            "label_words",
            "prepare_cloud",
        ],
        "registry": ["BACKENDS", "RENDERERS", "get_renderer"],
        "reference": ["NumpyRenderer"],
        "blocks": [
            "BlockBounds",
            "BlockTree",
            "block_positions",
            "block_tree",
            "blocks_hitting",
            "blocks_reaching",
            "group_bounds",
            "morton_order",
            "sphere_bounds",
        ],
        "splat": ["SPLAT_BLOCK", "SPLAT_GROUP", "SplatRenderer", "torch_device", "torch_threads"],
        "surfel": ["SurfelConfig", "SurfelRenderer", "Surfels", "surfels"],
        "osmesa": ["OSMESA_SUBPIXEL_SHIFT_PX", "OsmesaRenderer", "osmesa_sample_buffers"],
        "gl": ["import_pyrender", "offscreen_renderer", "release"],
    },
)
