"""One vocabulary of input checks, shared by every stage.

Each ``check_*`` helper validates one kind of argument and returns it converted (float64 arrays,
plain ints and floats); on bad input it raises :class:`InputError` with one line that names the
argument (and, with ``where``, the file or frame it came from), what was expected and what arrived::

    centres must be (n, 3) float; got shape (5, 4)
    p000/007: points must be finite; 2 of 5 rows contain NaN or inf (first: row 3)

:class:`InputError` is a ``ValueError``, so callers that catch ``ValueError`` keep working; the
``panicle`` command turns it (and :class:`DatasetError`, a subclass for input files) into one line on
stderr and exit code 2, while any other exception is a bug and surfaces as a traceback.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

RIGID_TOL = 1e-6
"""Largest allowed deviation of ``R.T @ R`` from identity (and of det R from 1)."""


def rigidity_error(T: np.ndarray) -> float:
    """How far a (4, 4) matrix is from a rigid transform (0 for an exact one).

    The maximum of ``|R.T R - I|``, ``|det R - 1|`` and ``|last row - [0, 0, 0, 1]|``;
    ``inf`` for a non-finite matrix.
    """
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return float("inf")
    R = T[:3, :3]
    ortho = np.abs(R.T @ R - np.eye(3)).max()
    det = abs(np.linalg.det(R) - 1.0)
    last = np.abs(T[3] - np.array([0.0, 0.0, 0.0, 1.0])).max()
    return float(max(ortho, det, last))


class InputError(ValueError):
    """Bad input from the user: ``str(err)`` is one line saying what, where, and what was expected."""


class DatasetError(InputError):
    """A problem with input files; ``str(err)`` is one line naming the file.

    ``problems`` holds every line found when several were collected.
    """

    def __init__(self, message: str, problems: list[str] | None = None):
        super().__init__(message)
        self.problems = problems or [message]


class EnvironmentProblem(RuntimeError):
    """The machine, not the input, failed (an unreachable scheduler, a worker pool that died):
    ``str(err)`` is one line saying what and what to check."""


def _prefix(where: str | None) -> str:
    return f"{where}: " if where else ""


def shape_text(shape: tuple[int, ...]) -> str:
    """``(5, 4)``: a shape as the messages print it."""
    return str(tuple(int(s) for s in shape))


def _finite_float64(arr: np.ndarray, expected: str, what: str, where: str | None) -> np.ndarray:
    """``arr`` (already of the right shape) as C-contiguous float64, refusing non-numbers and NaN / inf.

    ``expected`` names the shape in the dtype message; a non-finite value is reported by its row
    (the first axis), as the count of rows that hold one.
    """
    if arr.dtype.kind not in "fiu":
        raise InputError(f"{_prefix(where)}{what} must be {expected}; got dtype {arr.dtype}")
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    bad = ~np.isfinite(arr).all(axis=tuple(range(1, arr.ndim)))
    if bad.any():
        rows = "rows contain" if arr.ndim > 1 else "are"
        first = "row" if arr.ndim > 1 else "index"
        raise InputError(
            f"{_prefix(where)}{what} must be finite; {int(bad.sum())} of {arr.shape[0]} {rows} "
            f"NaN or inf (first: {first} {int(np.flatnonzero(bad)[0])})"
        )
    return arr


def check_points(points: Any, *, what: str = "points", dims: int = 3, where: str | None = None) -> np.ndarray:
    """Validate an (n, dims) array of finite coordinates (metres); returns it as C-contiguous float64.

    Integer coordinates are accepted (and converted); booleans, strings and objects are not.
    """
    arr = np.asarray(points)
    expected = f"(n, {dims}) float"
    if arr.ndim != 2 or arr.shape[1] != dims:
        raise InputError(f"{_prefix(where)}{what} must be {expected}; got shape {shape_text(arr.shape)}")
    return _finite_float64(arr, expected, what, where)


def check_values(values: Any, n: int, *, what: str = "values", where: str | None = None) -> np.ndarray:
    """Validate ``n`` finite numbers, one per point; returns them as a C-contiguous (n,) float64 array."""
    arr = np.asarray(values)
    if arr.ndim != 1 or arr.shape[0] != n:
        raise InputError(
            f"{_prefix(where)}{what} must be (n,) = ({n},), one per point; got shape {shape_text(arr.shape)}"
        )
    return _finite_float64(arr, "numbers", what, where)


def check_positive(value: Any, *, what: str, where: str | None = None) -> float:
    """Validate a positive finite number; returns it as a float."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{_prefix(where)}{what} must be a positive finite number; got {value!r}") from None
    if not math.isfinite(v) or v <= 0.0:
        raise InputError(f"{_prefix(where)}{what} must be a positive finite number; got {value!r}")
    return v


def check_labels(
    labels: Any, n: int, *, what: str = "labels", where: str | None = None, upper: int | None = None
) -> np.ndarray:
    """Validate one integer label per point (a frame index, a cluster, an instance); returns (n,) int64.

    ``upper``: the labels must then index something of that length, ``0 <= label < upper``.
    """
    arr = np.asarray(labels)
    if arr.shape != (n,) or arr.dtype.kind not in "iu":
        raise InputError(
            f"{_prefix(where)}{what} must be (n,) = ({n},) integers; got shape {shape_text(arr.shape)}, "
            f"dtype {arr.dtype}"
        )
    arr = arr.astype(np.int64, copy=False)
    if upper is not None and arr.size and (arr.min() < 0 or arr.max() >= upper):
        raise InputError(
            f"{_prefix(where)}{what} must lie in [0, {upper}); got range [{arr.min()}, {arr.max()}]"
        )
    return arr


def check_int(value: Any, *, what: str, minimum: int, where: str | None = None) -> int:
    """Validate an integer (not a bool) of at least ``minimum``; returns it as an int."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise InputError(f"{_prefix(where)}{what} must be an integer >= {minimum}; got {value!r}")
    return int(value)


def check_colors(colors: Any, n: int, *, what: str = "colors") -> np.ndarray:
    """Validate (n, 3) RGB colours: uint8, or float in [0, 1] (scaled by 255 and rounded).  Returns uint8."""
    arr = np.asarray(colors)
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] != n:
        raise InputError(f"{what} must be ({n}, 3) (one RGB row per point); got {shape_text(arr.shape)}")
    if arr.dtype == np.uint8:
        return arr
    if np.issubdtype(arr.dtype, np.floating):
        if arr.size and not (np.all(np.isfinite(arr)) and arr.min() >= 0.0 and arr.max() <= 1.0):
            raise InputError(
                f"float {what} must lie in [0, 1]; got range [{np.nanmin(arr):.3g}, {np.nanmax(arr):.3g}]"
            )
        return np.rint(arr * 255.0).astype(np.uint8)
    raise InputError(f"{what} must be uint8 or float in [0, 1]; got dtype {arr.dtype}")


def check_camera(
    K: Any, T_world_cam: Any, width: Any, height: Any
) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Validate a zero-skew pinhole K (3, 3), a rigid pose (4, 4) and a positive image size."""
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise InputError(f"K must be a finite (3, 3) camera matrix; got {shape_text(K.shape)}")
    if K[0, 0] <= 0 or K[1, 1] <= 0 or K[0, 1] != 0 or K[1, 0] != 0 or np.any(K[2] != (0.0, 0.0, 1.0)):
        raise InputError("K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0 (no skew)")
    T = np.asarray(T_world_cam, dtype=np.float64)
    if T.shape != (4, 4):
        raise InputError(f"T_world_cam must be (4, 4); got {shape_text(T.shape)}")
    err = rigidity_error(T)
    if err > RIGID_TOL:
        raise InputError(f"T_world_cam must be a rigid camera-to-world transform; deviation {err:.2g}")
    for name, val in (("width", width), ("height", height)):
        if isinstance(val, bool) or int(val) != val or int(val) <= 0:
            raise InputError(f"{name} must be a positive integer; got {val!r}")
    return K, T, int(width), int(height)


def check_windows(centres: Any, half_sizes: Any) -> tuple[np.ndarray, np.ndarray]:
    """Validate pixel windows: centres (m, 2) integer (column, row), half_sizes (m,) or scalar int >= 0."""
    c = np.asarray(centres)
    if c.ndim != 2 or c.shape[1] != 2:
        raise InputError(f"centres must be (m, 2) integer pixels (column, row); got {shape_text(c.shape)}")
    if c.size and not np.all(np.rint(c) == c):
        raise InputError("centres must be integer pixel positions (round them first)")
    c = c.astype(np.int64)
    h = np.broadcast_to(np.asarray(half_sizes), (c.shape[0],))
    if h.size and (not np.all(np.rint(h) == h) or h.min() < 0):
        raise InputError("half_sizes must be integers >= 0")
    return c, h.astype(np.int64)


NAME_PATTERN = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+=@,() -]*")
"""Safe panicle and frame ids: ASCII letters, digits, ``_ . + = @ , ( ) -`` and spaces, first a letter,
digit or ``_`` (so never ``.``, ``..`` or a hidden or option-like name), with no ``..`` inside.
Ids become file and folder names (``RUN/<panicle>/``, ``left/<frame>.png``); a separator, a parent
reference or a control character in one would name a file elsewhere."""
MAX_NAME_LENGTH = 128
"""Longest id, characters (file systems allow 255 bytes per name; ids get suffixes)."""


def name_problem(name: Any) -> str | None:
    """Why ``name`` is not a safe id (:data:`NAME_PATTERN`, :data:`MAX_NAME_LENGTH`), or None."""
    if not isinstance(name, str) or not name:
        return "is empty" if name == "" else f"is not text ({type(name).__name__})"
    if len(name) > MAX_NAME_LENGTH:
        return f"is {len(name)} characters long (at most {MAX_NAME_LENGTH})"
    if not NAME_PATTERN.fullmatch(name) or ".." in name or name != name.strip():
        return (
            "is not a safe name (letters, digits, _ . + = @ , ( ) - and inner spaces; "
            "no path separator, no '..', no control character, not starting with '.' or '-')"
        )
    return None


def check_name(name: Any, *, what: str, where: str | None = None) -> str:
    """``name`` when it is a safe id, else :class:`DatasetError` naming ``where`` (the file it came from).

    what : what the name is, for the message (``"frame id"``, ``"panicle id"``).
    """
    problem = name_problem(name)
    if problem is not None:
        raise DatasetError(f"{_prefix(where)}{what} {name!r} {problem}")
    return name


def check_inside(path: Any, root: Any, *, what: str) -> Path:
    """``path`` when it lies in ``root`` or below once ``..`` segments are resolved lexically, else
    :class:`DatasetError`: a name read from a file (a COLMAP image name, an id) may not lead a read or
    a write out of its folder.  Symbolic links are not followed: a link the user put in a folder is
    their choice, a ``..`` in a file is not.

    what : what the path is, for the message (``"image"``, ``"output folder"``).
    """
    p, r = Path(path), Path(root)
    if not Path(os.path.normpath(os.path.abspath(p))).is_relative_to(os.path.normpath(os.path.abspath(r))):
        raise DatasetError(f"{p}: {what} lies outside {r}")
    return p
