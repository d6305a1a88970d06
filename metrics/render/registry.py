"""The renderer registry: back ends by name, imported when first asked for."""

from __future__ import annotations

import importlib

from metrics.render.base import Renderer
from reconstruct.check import InputError

BACKENDS = {
    "osmesa": "metrics.render.osmesa:OsmesaRenderer",
    "splat": "metrics.render.splat:SplatRenderer",
    "surfel": "metrics.render.surfel:SurfelRenderer",
    "numpy": "metrics.render.reference:NumpyRenderer",
}
"""Back-end class of each renderer name, as ``module:class``.  A back end's module is imported only when
:func:`get_renderer` is asked for it, so that scoring with one back end never loads another's heavy
library (torch for ``splat`` and ``surfel``, pyrender and OpenGL for ``osmesa``)."""

RENDERERS = tuple(BACKENDS)
"""Valid names for :func:`get_renderer`."""


TORCH_BACKENDS = ("splat", "surfel")
"""The back ends that run on a torch device (``device=``)."""


def get_renderer(name: str, *, point_size: int = 1, device: str = "cpu") -> Renderer:
    """A renderer by name: ``"osmesa"``, ``"splat"``, ``"surfel"`` or ``"numpy"`` (see :data:`RENDERERS`).

    ``point_size`` is the side of each point's square in pixels (same meaning for every
    square-point back end; ``surfel`` sizes its discs from the cloud and takes only 1);
    ``device`` is a torch device and applies to ``splat`` and ``surfel``.
    """
    if name not in BACKENDS:
        raise InputError(f"unknown renderer {name!r}; valid names: {', '.join(RENDERERS)}")
    if name not in TORCH_BACKENDS and str(device) != "cpu":
        raise InputError(
            f"device={device!r} applies to the torch renderers ({', '.join(TORCH_BACKENDS)}) only; "
            f"{name!r} runs on the CPU"
        )
    module, cls = BACKENDS[name].split(":")
    backend = getattr(importlib.import_module(module), cls)
    return backend(point_size, device=device) if name in TORCH_BACKENDS else backend(point_size)
