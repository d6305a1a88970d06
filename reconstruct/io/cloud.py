"""TODO: module docstring."""

from __future__ import annotations

import os
import re
import tempfile
import zipfile
from pathlib import Path
from typing import NamedTuple

import numpy as np

from reconstruct.check import InputError, check_points
from reconstruct.io.files import atomic_path


# --------------------------------------------------------------------------- #
# Output
# --------------------------------------------------------------------------- #
def write_seed_sites_ply(path: str | os.PathLike[str], sites: np.ndarray) -> Path:
    """Write seed sites as an ASCII PLY point cloud (``x, y, z`` as float).

    The file is written to a temporary file in the same folder and moved into
    place with `os.replace`, so readers never see a partial file.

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
    pts = check_points(sites, what="sites").astype(np.float32)
    dest = Path(path)
    if not dest.parent.is_dir():
        raise InputError(f"cannot write {dest}: folder {dest.parent} does not exist")
    header = (
        "ply\n"
        "format ascii 1.0\n"
        "comment seed sites from reconstruct.count (metres)\n"
        f"element vertex {pts.shape[0]}\n"
        "property float x\n"
        "property float y\n"
        "property float z\n"
        "end_header\n"
    )
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent)
    try:
        with os.fdopen(fd, "w", encoding="ascii", newline="\n") as fh:
            fh.write(header)
            # %.9g round-trips float32 exactly.
            np.savetxt(fh, pts, fmt="%.9g", delimiter=" ")
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; make it an ordinary file
        os.replace(tmp, dest)
    except Exception:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return dest


PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
"""PLY scalar type names -> numpy dtype codes (without byte order)."""


class CloudError(InputError):
    """A problem with a cloud file; ``str(err)`` is one line naming the file."""


class Cloud(NamedTuple):
    """A coloured point cloud.

    points : (n, 3) float64, metres.  colors : (n, 3) uint8 RGB.
    frame : (n,) int64 source-frame index per point, or None.
    """

    points: np.ndarray
    colors: np.ndarray
    frame: np.ndarray | None


def _finish(path: Path, points, colors, frame, *, require_colors: bool, allow_empty: bool = False) -> Cloud:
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
        c = np.asarray(colors)
        if c.shape != pts.shape:
            raise CloudError(f"{path}: colours must be ({pts.shape[0]}, 3); got shape {c.shape}")
        if c.size == 0:
            cols = np.zeros((0, 3), np.uint8)
        elif np.issubdtype(c.dtype, np.floating):
            if not (np.isfinite(c).all() and c.min() >= 0 and c.max() <= 1.0 + 1e-6):
                raise CloudError(f"{path}: float colours must lie in [0, 1]")
            cols = np.rint(np.clip(c, 0, 1) * 255).astype(np.uint8)
        elif c.dtype == np.uint8:
            cols = c
        elif np.issubdtype(c.dtype, np.integer) and c.min() >= 0 and c.max() <= 255:
            cols = c.astype(np.uint8)
        else:
            raise CloudError(f"{path}: colours must be uint8 (0-255) or float in [0, 1]; got {c.dtype}")
    fr = None
    if frame is not None:
        f = np.asarray(frame)
        if f.shape != (pts.shape[0],) or not np.issubdtype(f.dtype, np.integer):
            raise CloudError(f"{path}: frame must be one integer per point; got {f.dtype} {f.shape}")
        if f.size and f.min() < 0:
            raise CloudError(f"{path}: frame indices must be >= 0")
        fr = f.astype(np.int64)
    return Cloud(np.ascontiguousarray(pts), np.ascontiguousarray(cols), fr)


def read_cloud(path: str | os.PathLike, *, require_colors: bool = True, allow_empty: bool = False) -> Cloud:
    """Read a ``.ply`` (ascii, binary little/big endian), ``.pcd`` (via open3d) or ``.npz`` cloud.

    PLY: a ``vertex`` element with x, y, z (float or double), optional red, green, blue
    (uchar) and optional integer ``frame``; other properties and elements are ignored.
    NPZ: arrays ``points`` (n, 3), ``colors`` (n, 3) and optional ``frame`` (n,).
    Raises :class:`CloudError` (one line naming the file) for a missing or corrupt file,
    no points (unless ``allow_empty``), NaN coordinates, or no colours when ``require_colors``.
    """
    path = Path(path)
    if not path.is_file():
        raise CloudError(f"{path}: file not found")
    suffix = path.suffix.lower()
    if suffix == ".ply":
        pts, cols, fr = _read_ply(path)
    elif suffix == ".pcd":
        pts, cols, fr = _read_pcd(path)
    elif suffix == ".npz":
        pts, cols, fr = _read_npz(path)
    else:
        raise CloudError(f"{path}: unknown cloud format {path.suffix!r} (expected .ply, .pcd or .npz)")
    return _finish(path, pts, cols, fr, require_colors=require_colors, allow_empty=allow_empty)


def _read_npz(path: Path):
    try:
        with np.load(path, allow_pickle=False) as z:
            keys = set(z.files)
            if "points" not in keys:
                raise CloudError(f"{path}: no 'points' array (has {sorted(keys)})")
            return (
                z["points"],
                (z["colors"] if "colors" in keys else None),
                (z["frame"] if "frame" in keys else None),
            )
    except CloudError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise CloudError(f"{path}: corrupt NPZ ({exc})") from None


def _read_pcd(path: Path):
    import open3d as o3d

    head = path.read_bytes()[:4096]
    if b"POINTS" not in head and b"WIDTH" not in head:
        raise CloudError(f"{path}: corrupt PCD (no PCD header)")
    pcd = o3d.io.read_point_cloud(str(path), format="pcd")
    pts = np.asarray(pcd.points)
    if pts.shape[0] == 0:
        raise CloudError(f"{path}: no points (or a PCD open3d cannot read)")
    cols = np.asarray(pcd.colors) if pcd.has_colors() else None
    return pts, cols, None


_HEADER_END = re.compile(rb"end_header[ \t]*\r?\n")


def _read_ply(path: Path):
    raw = path.read_bytes()
    if not raw.startswith(b"ply"):
        raise CloudError(f"{path}: not a PLY file (no 'ply' magic)")
    m = _HEADER_END.search(raw, 0, 1 << 16)
    if m is None:
        raise CloudError(f"{path}: corrupt PLY (no end_header)")
    try:
        header = raw[: m.start()].decode("ascii").splitlines()
    except UnicodeDecodeError:
        raise CloudError(f"{path}: corrupt PLY header (not ASCII)") from None
    body = raw[m.end() :]
    fmt = None
    elements: list[
        tuple[str, int, list[tuple[str, str | None, str]]]
    ] = []  # name, count, [(name, list_count_type, type)]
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
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise CloudError(f"{path}: no 'vertex' element")
    vi = names.index("vertex")
    _, count, props = elements[vi]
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
        order = "<" if fmt == "binary_little_endian" else ">"
        offset = 0
        for name, n_e, pr in elements[:vi]:
            if any(lt is not None for _, lt, _ in pr):
                raise CloudError(
                    f"{path}: cannot skip list properties of element {name!r} before the vertices"
                )
            offset += n_e * sum(np.dtype(PLY_TYPES[t]).itemsize for _, _, t in pr)
        if any(lt is not None for _, lt, _ in props):
            raise CloudError(f"{path}: list properties in the vertex element are not supported")
        dtype = np.dtype([(name, order + PLY_TYPES[t]) for name, _, t in props])
        need = offset + count * dtype.itemsize
        if len(body) < need:
            raise CloudError(
                f"{path}: corrupt PLY (truncated: {len(body)} bytes of data, header needs {need})"
            )
        arr = np.frombuffer(body, dtype=dtype, count=count, offset=offset)
        get = lambda name: arr[name]  # noqa: E731
    pts = np.stack([get("x"), get("y"), get("z")], axis=1).astype(np.float64)
    cols = None
    if all(c in pnames for c in ("red", "green", "blue")):
        cols = np.stack([get("red"), get("green"), get("blue")], axis=1)
        kinds = {PLY_TYPES[t][0] for name, _, t in props if name in ("red", "green", "blue")}
        if kinds <= {"u", "i"}:
            if cols.size and (cols.min() < 0 or cols.max() > 255):
                raise CloudError(f"{path}: colour values outside 0-255")
            cols = cols.astype(np.uint8)
        elif kinds == {"f"}:
            cols = cols.astype(np.float64)  # checked to lie in [0, 1] by _finish
        else:
            raise CloudError(f"{path}: red, green, blue must all be integer (uchar) or all float")
    fr = None
    if "frame" in pnames:
        ftype = props[pnames.index("frame")][2]
        if PLY_TYPES[ftype][0] == "f":
            raise CloudError(f"{path}: 'frame' must be an integer property; got {ftype}")
        fr = np.asarray(get("frame")).astype(np.int64)
    return pts, cols, fr


def _ply_ascii_vertices(path: Path, body: bytes, elements, vi: int) -> np.ndarray:
    lines = body.decode("ascii", errors="replace").splitlines()
    skip = 0
    for name, n_e, _ in elements[:vi]:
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


def write_ply(path: str | os.PathLike, points, colors, frame=None) -> None:
    """Write a binary little-endian PLY atomically: x, y, z float32, red, green, blue uchar, optional int frame.

    float32 coordinates keep ~0.1 µm at 1 m, far below any reconstruction error here.
    An empty cloud is written as a valid PLY with 0 vertices (read it with ``allow_empty=True``).
    """
    path = Path(path)
    cloud = _finish(path, points, colors, frame, require_colors=True, allow_empty=True)
    n = cloud.points.shape[0]
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
    if cloud.frame is not None:
        if cloud.frame.size and cloud.frame.max() >= 1 << 31:
            raise CloudError(f"{path}: frame indices exceed int32")
        fields.append(("frame", "<i4"))
    arr = np.empty(n, dtype=np.dtype(fields))
    arr["x"], arr["y"], arr["z"] = cloud.points[:, 0], cloud.points[:, 1], cloud.points[:, 2]
    arr["red"], arr["green"], arr["blue"] = cloud.colors[:, 0], cloud.colors[:, 1], cloud.colors[:, 2]
    if cloud.frame is not None:
        arr["frame"] = cloud.frame
    header = [
        "ply",
        "format binary_little_endian 1.0",
        "comment panicle-bench cloud (metres)",
        f"element vertex {n}",
    ]
    header += ["property float x", "property float y", "property float z"]
    header += ["property uchar red", "property uchar green", "property uchar blue"]
    if cloud.frame is not None:
        header.append("property int frame")
    header.append("end_header")
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(("\n".join(header) + "\n").encode("ascii"))
            fh.write(arr.tobytes())
