"""The process-wide OSMesa context (pyrender OffscreenRenderer).

OSMesa contexts are costly to create and a pyrender ``Mesh`` binds to the
context it was first drawn in, so every user in a process shares one
renderer, resized on demand.  ``PYOPENGL_PLATFORM`` must be set before
OpenGL is imported: this module sets it to ``osmesa`` when unset, and imports
pyrender (and with it OpenGL) only inside :func:`import_pyrender`, so that importing
the module has no effect on the platform.
"""

from __future__ import annotations

import atexit
import os
import warnings

import numpy as np

_RENDERER = None
_PID = None


def import_pyrender():
    """Import pyrender for off-screen use (sets PYOPENGL_PLATFORM, numpy-2 shim)."""
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    if not hasattr(np, "infty"):
        np.infty = np.inf  # pyrender's Mesh.bounds uses np.infty, removed in numpy 2
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            # Here, not at the top: OpenGL reads PYOPENGL_PLATFORM once, when pyrender first imports it.
            import pyrender
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError(
            "the osmesa renderer needs pyrender with PyOpenGL>=3.1.7 and Debian's libosmesa6 "
            f"({exc}); run `make setup`"
        ) from exc
    return pyrender


def offscreen_renderer(width: int, height: int):
    """The shared ``pyrender.OffscreenRenderer``, with its viewport set to ``width`` x ``height``."""
    global _RENDERER, _PID
    pyrender = import_pyrender()
    if _RENDERER is None or _PID != os.getpid():
        _RENDERER = pyrender.OffscreenRenderer(int(width), int(height))
        if _PID is None:
            atexit.register(release)
        _PID = os.getpid()
    if _RENDERER.viewport_width != width or _RENDERER.viewport_height != height:
        _RENDERER.viewport_width = int(width)
        _RENDERER.viewport_height = int(height)
    return _RENDERER


def release() -> None:
    """Free the shared renderer's GL resources now (registered with atexit).

    At exit this runs while OpenGL is still importable; left to the garbage collector
    at interpreter shutdown, pyrender's ``__del__`` would call into a torn-down
    PyOpenGL and log "Platform import failed" once per GL object.
    """
    global _RENDERER
    if _RENDERER is not None and _PID == os.getpid():
        _RENDERER.delete()
    _RENDERER = None
