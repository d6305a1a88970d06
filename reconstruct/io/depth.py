"""Per-frame depth and disparity maps made outside the suite.

:func:`load_disparity` reads a precomputed disparity (``.npy`` or ``.pfm``,
the format of the Middlebury stereo benchmark) for
``StereoConfig(backend="precomputed")``; :func:`load_depth` reads a depth map
for ``panicle reconstruct --depth-dir``.  :func:`read_pfm` and
:func:`write_pfm` are the PFM codec.  A problem with a file is a
:class:`~reconstruct.check.DatasetError` of one line naming it.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from reconstruct.check import DatasetError, InputError
from reconstruct.io.files import atomic_path
from reconstruct.io.formats import read_npy


def load_disparity(folder: str | Path, frame_id: str, shape: tuple[int, int]) -> np.ndarray:
    """Read one precomputed disparity: ``<folder>/<frame_id>.npy`` (preferred) or ``.pfm``.

    Parameters
    ----------
    folder : str or Path
        Folder of per-frame disparities (pixels of the rectified left image).
    frame_id : str
        The frame's id (the file stem).
    shape : (int, int)
        The expected ``(h, w)``; an (h, w, 1) array is accepted as (h, w).

    Returns
    -------
    ndarray
        (h, w) float32 disparity, pixels; NaN where the file holds NaN, inf or <= 0.

    Raises
    ------
    DatasetError
        No file for the frame, an unreadable file, another shape or a non-numeric array
        (one line naming the file).
    """
    folder = Path(folder)
    npy, pfm = folder / f"{frame_id}.npy", folder / f"{frame_id}.pfm"
    if npy.is_file():
        d = read_npy(npy, "disparity")
        path = npy
    elif pfm.is_file():
        d = read_pfm(pfm)
        path = pfm
    else:
        raise DatasetError(
            f"{npy}: no precomputed disparity for frame {frame_id} "
            f"(looked for {npy.name} and {pfm.name} in {folder})"
        )
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[..., 0]
    if d.shape != tuple(shape):
        raise DatasetError(f"{path}: disparity is {d.shape}, expected (h, w) = {tuple(shape)}")
    if not np.issubdtype(d.dtype, np.number) or np.iscomplexobj(d):
        raise DatasetError(f"{path}: disparity must be a real numeric array; got dtype {d.dtype}")
    d = d.astype(np.float32)
    with np.errstate(invalid="ignore"):
        d[~np.isfinite(d) | (d <= 0)] = np.nan
    return d


def read_pfm(path: str | Path) -> np.ndarray:
    """Read a PFM image (``Pf`` gray or ``PF`` colour) as float32, top row first.

    Returns (h, w) float32 for ``Pf``, (h, w, 3) for ``PF``; an unreadable, malformed or truncated
    file is a :class:`DatasetError` naming it.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read ({exc.strerror})") from None
    head = re.match(rb"(P[fF])\s+(\d+)\s+(\d+)\s+([-+0-9.eE]+)\s", data)
    if head is None:
        raise DatasetError(
            f"{path}: not a PFM file (bad header; expected 'Pf' or 'PF', width, height, scale)"
        )
    kind = head.group(1).decode("ascii")
    w, h = int(head.group(2)), int(head.group(3))
    try:
        scale = float(head.group(4))
    except ValueError:
        raise DatasetError(f"{path}: not a PFM file (bad scale {head.group(4)!r})") from None
    pos = head.end()
    if w <= 0 or h <= 0 or scale == 0:
        raise DatasetError(f"{path}: bad PFM header (width {w}, height {h}, scale {scale})")
    c = 3 if kind == "PF" else 1
    dtype = np.dtype("<f4" if scale < 0 else ">f4")
    n = w * h * c
    if len(data) - pos < n * 4:
        raise DatasetError(f"{path}: truncated PFM ({len(data) - pos} data bytes, expected {n * 4})")
    arr = np.frombuffer(data, dtype=dtype, count=n, offset=pos).astype(np.float32)
    arr = arr.reshape((h, w, c) if c == 3 else (h, w))
    return np.ascontiguousarray(arr[::-1])


def write_pfm(path: str | Path, image: np.ndarray) -> None:
    """Write an (h, w) or (h, w, 3) float image as little-endian PFM, atomically.

    The top row of ``image`` comes first (PFM stores rows bottom to top: they are flipped).
    """
    image = np.asarray(image, dtype="<f4")
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
        raise InputError(f"write_pfm needs an (h, w) or (h, w, 3) array; got shape {image.shape}")
    kind = "PF" if image.ndim == 3 else "Pf"
    header = f"{kind}\n{image.shape[1]} {image.shape[0]}\n-1.0\n".encode("ascii")
    with atomic_path(path) as tmp:
        tmp.write_bytes(header + np.ascontiguousarray(image[::-1]).tobytes())


def load_depth(folder: Path, frame_id: str, shape: tuple[int, int]) -> np.ndarray:
    """Read one frame's depth map ``<folder>/<frame_id>.npy`` (metres along the left camera's optical axis).

    Parameters
    ----------
    folder : Path
        Folder of per-frame depth maps.
    frame_id : str
        The frame's id (the file stem).
    shape : (int, int)
        The image's ``(h, w)``, which the depth map must have.

    Returns
    -------
    ndarray
        (h, w) float64 depth, metres; 0 where the file holds NaN, inf or <= 0.

    Raises
    ------
    DatasetError
        A missing or unreadable file, or another size (one line naming the file).
    """
    path = Path(folder) / f"{frame_id}.npy"
    if not path.is_file():
        raise DatasetError(f"{path}: missing depth map for frame {frame_id}")
    d = read_npy(path, "depth map", np.float64)
    if d.shape != tuple(shape):
        raise DatasetError(
            f"{path}: depth map is {d.shape[1] if d.ndim > 1 else '?'}x{d.shape[0]}, "
            f"its image is {shape[1]}x{shape[0]}"
        )
    return np.where(np.isfinite(d) & (d > 0), d, 0.0)
