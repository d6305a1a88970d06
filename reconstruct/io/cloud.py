"""Point-cloud files: one reader for every cloud format, one PLY writer.

:func:`read_cloud` reads ``.ply`` (ASCII or binary, either byte order),
``.pcd`` (through Open3D) and ``.npz`` clouds into a validated
:class:`Cloud`; every problem is a :class:`CloudError` of one line naming the
file.  :func:`write_ply` writes the PLY files of a run folder: binary clouds
(``cloud.ply``, ``seed_cloud.ply``) and, through :func:`write_seed_sites_ply`,
the ASCII seed sites of the count (``seed_sites.ply``).
"""

from __future__ import annotations

import os
import re
import zipfile
from pathlib import Path
from typing import NamedTuple

import numpy as np

from reconstruct.check import InputError, check_labels, check_points
from reconstruct.io.files import atomic_path

PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
"""PLY scalar type names -> numpy dtype codes (without byte order)."""


class CloudError(InputError):
    """A problem with a cloud file; ``str(err)`` is one line naming the file."""


class Tracks(NamedTuple):
    """The frames that observed each point of a cloud (a structure-from-motion track), in CSR form.

    offsets : (n + 1,) int64; point k's frames are ``frames[offsets[k]:offsets[k + 1]]``
        (frame indices >= 0, sorted, unique; a point may have none).
    frames : (m,) int64 frame indices.

    A cloud fused from per-frame depth has one frame per point (its ``frame``); a sparse model's
    point is seen by several, and leave-one-view-out must leave it out of every one of them.
    """

    offsets: np.ndarray
    frames: np.ndarray

    @property
    def pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """``(point, frame)`` index pairs, (m,) int64 each, sorted by point then frame."""
        counts = np.diff(self.offsets)
        return np.repeat(np.arange(counts.size, dtype=np.int64), counts), self.frames

    def first_frame(self) -> np.ndarray:
        """(n,) int64: each point's lowest frame index, -1 for a point without any."""
        counts = np.diff(self.offsets)
        out = np.full(counts.size, -1, np.int64)
        has = counts > 0
        out[has] = self.frames[self.offsets[:-1][has]]
        return out


def tracks_from_pairs(point, frame, n: int, *, where: str = "tracks") -> Tracks:
    """:class:`Tracks` of ``n`` points from ``(point, frame)`` index pairs (any order, duplicates merged).

    Raises :class:`CloudError` naming ``where`` for pairs that are not integers, a point outside
    ``[0, n)`` or a negative frame.
    """
    pt, fr = np.asarray(point), np.asarray(frame)
    if (
        pt.shape != fr.shape
        or pt.ndim != 1
        or (pt.size and (pt.dtype.kind not in "iu" or fr.dtype.kind not in "iu"))
    ):
        raise CloudError(f"{where}: track point and frame must be two (m,) integer arrays")
    pt, fr = pt.astype(np.int64), fr.astype(np.int64)
    if pt.size and (pt.min() < 0 or pt.max() >= n):
        raise CloudError(f"{where}: track point indices must lie in [0, {n}); got [{pt.min()}, {pt.max()}]")
    if fr.size and fr.min() < 0:
        raise CloudError(f"{where}: track frame indices must be >= 0")
    order = np.lexsort((fr, pt))
    pt, fr = pt[order], fr[order]
    keep = np.ones(pt.size, bool)
    keep[1:] = (pt[1:] != pt[:-1]) | (fr[1:] != fr[:-1])
    pt, fr = pt[keep], fr[keep]
    offsets = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(pt, minlength=n), out=offsets[1:])
    return Tracks(offsets, fr)


class Cloud(NamedTuple):
    """A coloured point cloud.

    points : (n, 3) float64, metres.  colors : (n, 3) uint8 RGB.
    frame : (n,) int64 source-frame index per point, or None.
    tracks : the frames that observed each point (:class:`Tracks`), or None.  A cloud with
        tracks has ``frame`` too: each point's first frame (-1 without any), for readers that
        know only ``frame``.
    """

    points: np.ndarray
    colors: np.ndarray
    frame: np.ndarray | None
    tracks: Tracks | None = None

    @property
    def sources(self) -> Tracks | np.ndarray | None:
        """What leave-one-view-out leaves out of each view: the tracks when known, else ``frame``."""
        return self.tracks if self.tracks is not None else self.frame


def _finish(
    path: Path, points, colors, frame, *, require_colors: bool, allow_empty: bool = False, tracks=None
) -> Cloud:
    """Validate and convert a cloud's arrays (any of the formats) into a :class:`Cloud`.

    ``path`` names the file in the errors; ``colors`` None gives black points
    unless ``require_colors``.  ``tracks``: ``(point, frame)`` pairs or :class:`Tracks`, or None;
    with tracks, ``frame`` is each point's first frame.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise CloudError(f"{path}: points must be (n, 3); got shape {pts.shape}")
    if pts.shape[0] == 0 and not allow_empty:
        raise CloudError(f"{path}: no points")
    bad = ~np.isfinite(pts).all(axis=1)
    if bad.any():
        raise CloudError(f"{path}: {int(bad.sum())} of {pts.shape[0]} points have NaN or inf coordinates")
    if colors is None:
        if require_colors:
            raise CloudError(f"{path}: no colours (need red, green, blue per point to render the cloud)")
        cols = np.zeros((pts.shape[0], 3), np.uint8)
    else:
        cols = _colors_uint8(path, colors, pts.shape)
    if tracks is not None:
        pairs = tracks.pairs if isinstance(tracks, Tracks) else tracks
        tr = tracks_from_pairs(*pairs, pts.shape[0], where=str(path))
        return Cloud(np.ascontiguousarray(pts), np.ascontiguousarray(cols), tr.first_frame(), tr)
    fr = None if frame is None else _frame_int64(path, frame, pts.shape[0])
    return Cloud(np.ascontiguousarray(pts), np.ascontiguousarray(cols), fr)


def _frame_int64(path: Path, frame, n: int) -> np.ndarray:
    """(n,) int64 source-frame indices >= 0 from ``frame`` (:func:`~reconstruct.check.check_labels`).

    The check's :class:`~reconstruct.check.InputError` becomes a :class:`CloudError`, as every problem
    with a cloud file is.
    """
    try:
        fr = check_labels(frame, n, what="frame", where=str(path))
    except InputError as exc:
        raise CloudError(str(exc)) from None
    if fr.size and fr.min() < 0:
        raise CloudError(f"{path}: frame indices must be >= 0")
    return fr


def _colors_uint8(path: Path, colors, shape: tuple[int, ...]) -> np.ndarray:
    """(n, 3) uint8 colours from uint8, integer 0-255 or float [0, 1] ``colors`` of ``shape``."""
    c = np.asarray(colors)
    if c.shape != shape:
        raise CloudError(f"{path}: colours must be ({shape[0]}, 3); got shape {c.shape}")
    if c.size == 0:
        return np.zeros((0, 3), np.uint8)
    if np.issubdtype(c.dtype, np.floating):
        if not (np.isfinite(c).all() and c.min() >= 0 and c.max() <= 1.0 + 1e-6):
            raise CloudError(f"{path}: float colours must lie in [0, 1]")
        return np.rint(np.clip(c, 0, 1) * 255).astype(np.uint8)
    if c.dtype == np.uint8:
        return c
    if np.issubdtype(c.dtype, np.integer) and c.min() >= 0 and c.max() <= 255:
        return c.astype(np.uint8)
    raise CloudError(f"{path}: colours must be uint8 (0-255) or float in [0, 1]; got {c.dtype}")


def read_cloud(path: str | os.PathLike, *, require_colors: bool = True, allow_empty: bool = False) -> Cloud:
    """Read a ``.ply`` (ascii, binary little/big endian), ``.pcd`` (via open3d) or ``.npz`` cloud.

    PLY: a ``vertex`` element with x, y, z (float or double), optional red, green, blue
    (uchar, or float in [0, 1]) and optional integer ``frame``; an optional ``track`` element
    after it (integer ``point`` and ``frame`` per row: point ``point`` was observed by frame
    ``frame``) gives the cloud :class:`Tracks`; other properties and elements are ignored.
    NPZ: arrays ``points`` (n, 3), ``colors`` (n, 3), optional ``frame`` (n,), and optional
    ``track_point`` / ``track_frame`` (m,) pairs.

    Parameters
    ----------
    path : str or PathLike
        The cloud file; its suffix picks the format.
    require_colors : bool
        Refuse a cloud without colours (the scorer renders them); False gives black points.
    allow_empty : bool
        Accept a cloud of no points.

    Returns
    -------
    Cloud
        points (n, 3) float64 metres, colors (n, 3) uint8, frame (n,) int64 or None, tracks or None.

    Raises
    ------
    CloudError
        One line naming the file: missing or corrupt, no points (unless ``allow_empty``), NaN or
        inf coordinates, bad colours or frame indices, or no colours when ``require_colors``.
    """
    path = Path(path)
    if not path.is_file():
        raise CloudError(f"{path}: file not found")
    suffix = path.suffix.lower()
    if suffix == ".ply":
        pts, cols, fr, tr = _read_ply(path)
    elif suffix == ".pcd":
        pts, cols, fr, tr = _read_pcd(path)
    elif suffix == ".npz":
        pts, cols, fr, tr = _read_npz(path)
    else:
        raise CloudError(f"{path}: unknown cloud format {path.suffix!r} (expected .ply, .pcd or .npz)")
    return _finish(path, pts, cols, fr, require_colors=require_colors, allow_empty=allow_empty, tracks=tr)


def _read_npz(path: Path):
    """(points, colours or None, frame or None, track pairs or None) of an ``.npz`` cloud, unchecked."""
    try:
        # opened here: numpy leaves its own file handle open when it refuses a damaged archive
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:
            keys = set(z.files)
            if "points" not in keys:
                raise CloudError(f"{path}: no 'points' array (has {sorted(keys)})")
            return (
                z["points"],
                (z["colors"] if "colors" in keys else None),
                (z["frame"] if "frame" in keys else None),
                ((z["track_point"], z["track_frame"]) if {"track_point", "track_frame"} <= keys else None),
            )
    except CloudError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, NotImplementedError, RuntimeError) as exc:
        # zipfile raises NotImplementedError for an unknown compression method and RuntimeError for
        # an encrypted member: a damaged header can claim either
        raise CloudError(f"{path}: corrupt NPZ ({exc})") from None


def _read_pcd(path: Path):
    """(points, colours (float [0, 1]) or None, None) of a ``.pcd`` cloud, read by Open3D."""
    # Open3D takes over a second to import and reads nothing else here: only .pcd files pay for it.
    import open3d as o3d

    problem = _pcd_header_problem(path.read_bytes())
    if problem is not None:
        raise CloudError(f"{path}: corrupt PCD ({problem})")
    level = o3d.utility.get_verbosity_level()
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)  # its warnings are not our one line
    try:
        pcd = o3d.io.read_point_cloud(str(path), format="pcd")
    except (MemoryError, RuntimeError) as exc:
        raise CloudError(f"{path}: corrupt PCD (open3d: {type(exc).__name__})") from None
    finally:
        o3d.utility.set_verbosity_level(level)
    pts = np.asarray(pcd.points)
    if pts.shape[0] == 0:
        raise CloudError(f"{path}: no points (or a PCD open3d cannot read)")
    cols = np.asarray(pcd.colors) if pcd.has_colors() else None
    return pts, cols, None, None


_PCD_KEYS = ("FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "POINTS", "DATA")


def _pcd_header_problem(raw: bytes) -> str | None:
    """What is wrong with a PCD file's header, or None.  Open3D allocates what a header claims before
    reading (a damaged ``WIDTH`` line ends in ``std::bad_alloc``) and prints warnings of its own, so
    the header is checked here first: every key present once, ``x y z`` among the fields, sizes,
    types and counts one per field, ``WIDTH x HEIGHT = POINTS``, and no more points than the file
    can hold."""
    end = raw.find(b"\nDATA ")
    if end < 0:
        return "no DATA line in the header"
    stop = raw.find(b"\n", end + 1)
    try:
        lines = raw[: stop if stop >= 0 else len(raw)].decode("ascii").splitlines()
    except UnicodeDecodeError:
        return "the header is not ASCII text"
    header: dict[str, list[str]] = {}
    for line in lines:
        words = line.split()
        if not words or words[0].startswith("#"):
            continue
        if words[0] in header:
            return f"{words[0]} appears twice"
        header[words[0]] = words[1:]
    missing = [k for k in _PCD_KEYS if k not in header]
    if missing:
        return f"no {missing[0]} line in the header"
    fields = header["FIELDS"]
    if not {"x", "y", "z"} <= set(fields):
        return "the fields do not include x, y and z"
    if not (len(header["SIZE"]) == len(header["TYPE"]) == len(header["COUNT"]) == len(fields)):
        return "SIZE, TYPE and COUNT must give one entry per field"
    try:
        sizes = [int(v) for v in header["SIZE"]]
        counts = [int(v) for v in header["COUNT"]]
        width, height, points = (int(header[k][0]) for k in ("WIDTH", "HEIGHT", "POINTS"))
    except (ValueError, IndexError):
        return "SIZE, COUNT, WIDTH, HEIGHT and POINTS must be integers"
    if any(v not in (1, 2, 4, 8) for v in sizes) or any(c < 1 for c in counts):
        return "sizes must be 1, 2, 4 or 8 bytes and counts at least 1"
    if any(t not in ("F", "I", "U") for t in header["TYPE"]):
        return "types must be F, I or U"
    if min(width, height, points) < 0 or width * height != points:
        return f"WIDTH x HEIGHT ({width} x {height}) is not POINTS ({points})"
    body = len(raw) - (stop + 1 if stop >= 0 else len(raw))
    row = sum(s * c for s, c in zip(sizes, counts))
    kind = header["DATA"][0] if header["DATA"] else ""
    if kind not in ("ascii", "binary", "binary_compressed"):
        return f"unknown DATA {kind!r}"
    if (kind == "binary" and points * row > body) or (kind == "ascii" and points > raw.count(b"\n") + 1):
        return f"POINTS {points} is more than the file holds"
    if points * row > 2**32:
        return f"POINTS {points} would take more than 4 GB"
    return None


# ------------------------------------------------------------------ PLY reader

_HEADER_END = re.compile(rb"end_header[ \t]*\r?\n")

PlyProperty = tuple[str, str | None, str]
"""``(name, list count type or None, value type)`` of one PLY property."""
PlyElement = tuple[str, int, list[PlyProperty]]
"""``(name, count, properties)`` of one PLY element."""


def _read_ply(path: Path):
    """(points, colours or None, frame or None, track pairs or None) of a PLY (``vertex``, ``track``)."""
    raw = path.read_bytes()
    fmt, elements, body = _ply_header(path, raw)
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise CloudError(f"{path}: no 'vertex' element")
    vi = names.index("vertex")
    props = elements[vi][2]
    pnames = [p[0] for p in props]
    for axis in ("x", "y", "z"):
        if axis not in pnames:
            raise CloudError(f"{path}: vertex element has no '{axis}' property")
    for name, lt, t in props:
        if t not in PLY_TYPES or (lt is not None and lt not in PLY_TYPES):
            raise CloudError(f"{path}: unknown PLY type in property {name!r}")
    if fmt == "ascii":
        table = _ply_ascii_vertices(path, body, elements, vi)
        get = lambda name: table[:, pnames.index(name)]  # noqa: E731
    else:
        arr = _ply_binary_vertices(path, body, elements, vi, ">" if fmt == "binary_big_endian" else "<")
        get = lambda name: arr[name]  # noqa: E731
    pts = np.stack([get("x"), get("y"), get("z")], axis=1).astype(np.float64)
    cols = _ply_colors(path, props, get) if all(c in pnames for c in ("red", "green", "blue")) else None
    fr = None
    if "frame" in pnames:
        ftype = props[pnames.index("frame")][2]
        if PLY_TYPES[ftype][0] == "f":
            raise CloudError(f"{path}: 'frame' must be an integer property; got {ftype}")
        fr = np.asarray(get("frame")).astype(np.int64)
    return pts, cols, fr, _ply_tracks(path, fmt, body, elements, names)


def _ply_tracks(path: Path, fmt: str, body: bytes, elements: list[PlyElement], names: list[str]):
    """``(point, frame)`` int64 arrays of the ``track`` element, or None when there is none."""
    if "track" not in names:
        return None
    ti = names.index("track")
    tnames = [p[0] for p in elements[ti][2]]
    if not {"point", "frame"} <= set(tnames):
        raise CloudError(f"{path}: the track element needs integer 'point' and 'frame' properties")
    for name, lt, t in elements[ti][2]:
        if t not in PLY_TYPES or lt is not None or PLY_TYPES[t][0] == "f":
            raise CloudError(f"{path}: track property {name!r} must be a scalar integer")
    if fmt == "ascii":
        table = _ply_ascii_vertices(path, body, elements, ti)
        return tuple(table[:, tnames.index(k)].astype(np.int64) for k in ("point", "frame"))
    arr = _ply_binary_vertices(path, body, elements, ti, ">" if fmt == "binary_big_endian" else "<")
    return arr["point"].astype(np.int64), arr["frame"].astype(np.int64)


def _ply_header(path: Path, raw: bytes) -> tuple[str, list[PlyElement], bytes]:
    """``(format, elements, body)`` of a PLY file's bytes; ``body`` is what follows ``end_header``."""
    if not raw.startswith(b"ply"):
        raise CloudError(f"{path}: not a PLY file (no 'ply' magic)")
    m = _HEADER_END.search(raw, 0, 1 << 16)
    if m is None:
        raise CloudError(f"{path}: corrupt PLY (no end_header)")
    try:
        header = raw[: m.start()].decode("ascii").splitlines()
    except UnicodeDecodeError:
        raise CloudError(f"{path}: corrupt PLY header (not ASCII)") from None
    fmt = None
    elements: list[PlyElement] = []
    for line in header[1:]:
        parts = line.split()
        if not parts or parts[0] in ("comment", "obj_info"):
            continue
        if parts[0] == "format" and len(parts) >= 2:
            fmt = parts[1]
        elif parts[0] == "element" and len(parts) == 3:
            try:
                elements.append((parts[1], int(parts[2]), []))
            except ValueError:
                raise CloudError(f"{path}: corrupt PLY header line {line!r}") from None
        elif parts[0] == "property" and elements:
            if len(parts) == 5 and parts[1] == "list":
                elements[-1][2].append((parts[4], parts[2], parts[3]))
            elif len(parts) == 3:
                elements[-1][2].append((parts[2], None, parts[1]))
            else:
                raise CloudError(f"{path}: corrupt PLY header line {line!r}")
        else:
            raise CloudError(f"{path}: corrupt PLY header line {line!r}")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise CloudError(f"{path}: unsupported PLY format {fmt!r}")
    return fmt, elements, raw[m.end() :]


def _ply_ascii_vertices(path: Path, body: bytes, elements: list[PlyElement], vi: int) -> np.ndarray:
    """(count, n properties) float64 table of element ``vi`` of an ASCII PLY body."""
    lines = body.decode("ascii", errors="replace").splitlines()
    skip = 0
    for _name, n_e, _ in elements[:vi]:
        skip += n_e
    count = elements[vi][1]
    nprop = len(elements[vi][2])
    if count == 0:
        return np.zeros((0, nprop))
    rows = lines[skip : skip + count]
    if len(rows) < count:
        raise CloudError(f"{path}: corrupt PLY (truncated: {len(rows)} of {count} vertex lines)")
    try:
        table = np.array([r.split()[:nprop] for r in rows], dtype=np.float64)
    except ValueError:
        raise CloudError(f"{path}: corrupt PLY (non-numeric or short vertex lines)") from None
    if table.shape != (count, nprop):
        raise CloudError(f"{path}: corrupt PLY (vertex lines need {nprop} values)")
    return table


def _ply_binary_vertices(
    path: Path, body: bytes, elements: list[PlyElement], vi: int, order: str
) -> np.ndarray:
    """(count,) structured array of element ``vi`` of a binary PLY body; ``order`` ``"<"`` or ``">"``."""
    offset = 0
    for name, n_e, pr in elements[:vi]:
        if any(lt is not None for _, lt, _ in pr):
            raise CloudError(f"{path}: cannot skip list properties of element {name!r} before the vertices")
        offset += n_e * sum(np.dtype(PLY_TYPES[t]).itemsize for _, _, t in pr)
    _, count, props = elements[vi]
    if any(lt is not None for _, lt, _ in props):
        raise CloudError(f"{path}: list properties in the vertex element are not supported")
    dtype = np.dtype([(name, order + PLY_TYPES[t]) for name, _, t in props])
    need = offset + count * dtype.itemsize
    if len(body) < need:
        raise CloudError(f"{path}: corrupt PLY (truncated: {len(body)} bytes of data, header needs {need})")
    return np.frombuffer(body, dtype=dtype, count=count, offset=offset)


def _ply_colors(path: Path, props: list[PlyProperty], get) -> np.ndarray:
    """(n, 3) colours of the red, green, blue properties: uint8 when integer, float64 when float."""
    cols = np.stack([get("red"), get("green"), get("blue")], axis=1)
    kinds = {PLY_TYPES[t][0] for name, _, t in props if name in ("red", "green", "blue")}
    if kinds <= {"u", "i"}:
        if cols.size and (cols.min() < 0 or cols.max() > 255):
            raise CloudError(f"{path}: colour values outside 0-255")
        return cols.astype(np.uint8)
    if kinds == {"f"}:
        return cols.astype(np.float64)  # checked to lie in [0, 1] by _finish
    raise CloudError(f"{path}: red, green, blue must all be integer (uchar) or all float")


# ------------------------------------------------------------------ PLY writer

CLOUD_COMMENT = "panicle-bench cloud (metres)"
"""Header comment of the binary clouds of a run (``cloud.ply``, ``seed_cloud.ply``)."""
SEED_SITES_COMMENT = "seed sites from reconstruct.count (metres)"
"""Header comment of ``seed_sites.ply``."""
_PLY_NAMES = {"<f4": "float", "|u1": "uchar", "<i4": "int"}
"""PLY type names of the written properties' dtypes."""
_ASCII_FORMATS = {"<f4": "%.9g", "|u1": "%d", "<i4": "%d"}
"""ASCII value formats; ``%.9g`` round-trips float32 exactly."""


def write_ply(
    path: str | os.PathLike,
    points,
    colors=None,
    frame=None,
    *,
    tracks: Tracks | None = None,
    ascii: bool = False,
    comment: str = CLOUD_COMMENT,
    require_colors: bool = True,
    mode: int | None = None,
) -> Path:
    """Write a PLY point cloud atomically (:func:`~reconstruct.io.files.atomic_path`).

    The vertex properties are x, y, z float32, then red, green, blue uchar when
    ``colors`` is given, then int ``frame`` when ``frame`` is given.  float32
    coordinates keep ~0.1 µm at 1 m, far below any reconstruction error here.
    An empty cloud is written as a valid PLY with 0 vertices (read it with
    ``read_cloud(..., allow_empty=True)``).

    Parameters
    ----------
    path : str or PathLike
        Destination ``.ply`` (its folder is created when missing).
    points : (n, 3) float, metres
    colors : (n, 3) uint8, or float in [0, 1]; optional
        Required unless ``require_colors`` is False (the scorer renders colours).
    frame : (n,) int, optional
        Source-frame index of each point (< 2**31).
    tracks : Tracks, optional
        The frames that observed each point: written as a ``track`` element after the vertices
        (int ``point``, int ``frame`` per observation); ``frame`` is then each point's first frame.
    ascii : bool
        Write ``format ascii 1.0`` (``%.9g`` coordinates) instead of binary little endian.
    comment : str
        The header's comment line.
    require_colors : bool
        Refuse ``colors=None`` (:class:`CloudError`, as :func:`read_cloud` does).
    mode : int, optional
        Permission bits of the file (None: ``atomic_path``'s 0o600).

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    cloud = _finish(
        path, points, colors, frame, require_colors=require_colors, allow_empty=True, tracks=tracks
    )
    if cloud.frame is not None and cloud.frame.size and cloud.frame.max() >= 1 << 31:
        raise CloudError(f"{path}: frame indices exceed int32")
    tables = [("vertex", _vertex_table(cloud, with_colors=colors is not None))]
    if cloud.tracks is not None:
        tables.append(("track", _track_table(cloud.tracks)))
    text = _ply_header_text("ascii 1.0" if ascii else "binary_little_endian 1.0", comment, tables)
    with atomic_path(path, mode=mode) as tmp:
        if ascii:
            with open(tmp, "w", encoding="ascii", newline="\n") as fh:
                fh.write(text)
                for _, table in tables:
                    formats = [_ASCII_FORMATS[table.dtype[k].str] for k in table.dtype.names]
                    np.savetxt(fh, table, fmt=formats, delimiter=" ")
        else:
            with open(tmp, "wb") as fh:
                fh.write(text.encode("ascii"))
                for _, table in tables:
                    fh.write(table.tobytes())
    return path


def _ply_header_text(fmt: str, comment: str, tables: list[tuple[str, np.ndarray]]) -> str:
    """The header of a PLY file of format ``fmt`` with ``(element name, structured rows)`` ``tables``."""
    header = ["ply", f"format {fmt}", f"comment {comment}"]
    for name, table in tables:
        header.append(f"element {name} {len(table)}")
        header += [f"property {_PLY_NAMES[table.dtype[k].str]} {k}" for k in table.dtype.names]
    header.append("end_header")
    return "\n".join(header) + "\n"


def _vertex_table(cloud: Cloud, *, with_colors: bool) -> np.ndarray:
    """(n,) structured array of the properties written.

    x, y, z ``<f4``; red, green, blue ``u1`` when ``with_colors``; frame ``<i4`` when the cloud has one.
    """
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if with_colors:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    if cloud.frame is not None:
        fields.append(("frame", "<i4"))
    arr = np.empty(cloud.points.shape[0], dtype=np.dtype(fields))
    arr["x"], arr["y"], arr["z"] = cloud.points[:, 0], cloud.points[:, 1], cloud.points[:, 2]
    if with_colors:
        arr["red"], arr["green"], arr["blue"] = cloud.colors[:, 0], cloud.colors[:, 1], cloud.colors[:, 2]
    if cloud.frame is not None:
        arr["frame"] = cloud.frame
    return arr


def _track_table(tracks: Tracks) -> np.ndarray:
    """(m,) structured ``point``, ``frame`` ``<i4`` rows of a cloud's tracks."""
    point, frame = tracks.pairs
    if frame.size and frame.max() >= 1 << 31:
        raise CloudError("track frame indices exceed int32")
    arr = np.empty(point.size, dtype=np.dtype([("point", "<i4"), ("frame", "<i4")]))
    arr["point"], arr["frame"] = point, frame
    return arr


def write_seed_sites_ply(path: str | os.PathLike[str], sites: np.ndarray) -> Path:
    """Write seed sites as an ASCII PLY point cloud (``x, y, z`` as float), with :func:`write_ply`.

    The file is an ordinary one (mode 0o644): other tools (MeshLab, CloudCompare) open the sites
    beside the reconstruction.

    Parameters
    ----------
    path : str or PathLike
        Destination ``.ply``; its folder must exist.
    sites : (k, 3) float, metres

    Returns
    -------
    Path
        ``path``.
    """
    pts = check_points(sites, what="sites")
    dest = Path(path)
    if not dest.parent.is_dir():
        raise InputError(f"cannot write {dest}: folder {dest.parent} does not exist")
    return write_ply(dest, pts, ascii=True, comment=SEED_SITES_COMMENT, require_colors=False, mode=0o644)
