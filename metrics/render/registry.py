"""The renderer registry: back ends by name, imported when first asked for."""

from __future__ import annotations

import importlib

from metrics.render.base import Renderer
from reconstruct.check import InputError

BACKENDS = {
    "osmesa": "metrics.render.osmesa:OsmesaRenderer",
    "splat": "metrics.render.splat:SplatRenderer",
    "numpy": "metrics.render.reference:NumpyRenderer",
}
"""Back-end class of each renderer name, as ``module:class``.  A back end's module is imported only when
:func:`get_renderer` is asked for it, so that scoring with one back end never loads another's heavy
library (torch for ``splat``, pyrender and OpenGL for ``osmesa``)."""

RENDERERS = tuple(BACKENDS)
"""Valid names for :func:`get_renderer`."""


def get_renderer(name: str, *, point_size: int = 1, device: str = "cpu") -> Renderer:
    """A renderer by name: ``"osmesa"``, ``"splat"`` or ``"numpy"`` (see :data:`RENDERERS`).

    ``point_size`` is the side of each point's square in pixels (same meaning for every
    back end); ``device`` is a torch device and applies to ``splat`` only.
    """
    if name not in BACKENDS:
        raise InputError(f"unknown renderer {name!r}; valid names: {', '.join(RENDERERS)}")
    if name != "splat" and str(device) != "cpu":
        raise InputError(f"device={device!r} applies to the splat renderer only; {name!r} runs on the CPU")
    module, cls = BACKENDS[name].split(":")
    backend = getattr(importlib.import_module(module), cls)
    return backend(point_size, device=device) if name == "splat" else backend(point_size)
