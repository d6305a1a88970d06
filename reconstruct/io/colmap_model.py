"""COLMAP sparse models: read ``cameras`` and ``images`` (binary ``.bin`` or text ``.txt``).

:func:`read_colmap_model` reads a model folder into a :class:`ColmapModel`;
:func:`colmap_K` and :func:`colmap_T_world_cam` turn its entries into the
dataset's conventions (``reconstruct.camera``).  The file formats are those
of COLMAP's documentation (https://colmap.github.io/format.html); every
problem is a :class:`~reconstruct.check.DatasetError` of one line naming the
file.  :mod:`reconstruct.io.colmap` builds a panicle folder from a model.

Conventions converted here
--------------------------
* COLMAP stores world-to-camera ``(R(qvec), t)`` with ``X_cam = R X_world + t``
  (OpenCV axes: x right, y down, z forward); the dataset stores the
  camera-to-world ``T_world_cam = inv([R | t])``.
* COLMAP puts the centre of the top-left pixel at (0.5, 0.5), the dataset at
  (0, 0): ``cx = cx_colmap - 0.5``, ``cy = cy_colmap - 0.5``.
* Only undistorted cameras (``PINHOLE``, ``SIMPLE_PINHOLE``) are imported;
  ``colmap image_undistorter`` makes them from any other model.
* A sparse model's unit is whatever the reconstruction chose (COLMAP has no
  scale); the importer's ``scale`` multiplies the camera centres into metres.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from reconstruct.check import DatasetError

COLMAP_MODELS: dict[int, tuple[str, int]] = {
    0: ("SIMPLE_PINHOLE", 3),
    1: ("PINHOLE", 4),
    2: ("SIMPLE_RADIAL", 4),
    3: ("RADIAL", 5),
    4: ("OPENCV", 8),
    5: ("OPENCV_FISHEYE", 8),
    6: ("FULL_OPENCV", 12),
    7: ("FOV", 5),
    8: ("SIMPLE_RADIAL_FISHEYE", 4),
    9: ("RADIAL_FISHEYE", 5),
    10: ("THIN_PRISM_FISHEYE", 12),
    11: ("RAD_TAN_THIN_PRISM_FISHEYE", 16),
}
"""COLMAP camera model id -> (name, number of parameters), as in COLMAP's ``src/colmap/sensor/models.h``."""

_N_PARAMS = {name: n for name, n in COLMAP_MODELS.values()}
"""COLMAP camera model name -> number of parameters."""
PINHOLE_MODELS = ("SIMPLE_PINHOLE", "PINHOLE")
"""The models imported; every other one has lens distortion and is refused."""

PIXEL_CENTRE_OFFSET = 0.5
"""COLMAP's principal point minus ours, pixels (COLMAP: top-left pixel centre at (0.5, 0.5))."""


@dataclass(frozen=True)
class ColmapCamera:
    """One ``cameras.txt`` / ``cameras.bin`` entry.

    params : (n,) float64 in COLMAP's order and pixel convention
        (SIMPLE_PINHOLE: f, cx, cy; PINHOLE: fx, fy, cx, cy).
    """

    camera_id: int
    model: str
    width: int
    height: int
    params: tuple[float, ...]


@dataclass(frozen=True)
class ColmapImage:
    """One registered image: world-to-camera rotation (unit quaternion w, x, y, z) and translation."""

    image_id: int
    qvec: tuple[float, float, float, float]
    tvec: tuple[float, float, float]
    camera_id: int
    name: str


@dataclass(frozen=True)
class ColmapModel:
    """A sparse model's cameras (by id) and images (in file order); ``source`` names the images file."""

    cameras: dict[int, ColmapCamera]
    images: tuple[ColmapImage, ...]
    source: Path


def qvec_to_rotation(qvec) -> np.ndarray:
    """(3, 3) rotation matrix of a quaternion ``(w, x, y, z)`` (normalised first)."""
    w, x, y, z = np.asarray(qvec, dtype=np.float64) / np.linalg.norm(qvec)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def colmap_T_world_cam(image: ColmapImage, scale: float = 1.0) -> np.ndarray:
    """(4, 4) camera-to-world pose of a COLMAP image, translation multiplied by ``scale``."""
    R = qvec_to_rotation(image.qvec)
    t = np.asarray(image.tvec, dtype=np.float64)
    T = np.eye(4)
    T[:3, :3] = R.T
    T[:3, 3] = -(R.T @ t) * scale
    return T


def colmap_K(camera: ColmapCamera, source: Path | str = "cameras") -> np.ndarray:
    """(3, 3) camera matrix in the dataset's pixel convention; refuses models with distortion."""
    if camera.model not in PINHOLE_MODELS:
        raise DatasetError(
            f"{source}: camera {camera.camera_id} uses the {camera.model} model (lens distortion); only "
            f"{' and '.join(PINHOLE_MODELS)} are imported: run `colmap image_undistorter --image_path IMAGES "
            "--input_path MODEL --output_path UNDIST` and import UNDIST/sparse with UNDIST/images"
        )
    p = camera.params
    fx, fy, cx, cy = (p[0], p[0], p[1], p[2]) if camera.model == "SIMPLE_PINHOLE" else p
    if not (fx > 0 and fy > 0) or not all(math.isfinite(v) for v in p):
        raise DatasetError(f"{source}: camera {camera.camera_id} has invalid intrinsics {list(p)}")
    return np.array(
        [[fx, 0.0, cx - PIXEL_CENTRE_OFFSET], [0.0, fy, cy - PIXEL_CENTRE_OFFSET], [0.0, 0.0, 1.0]]
    )


def read_colmap_model(model_dir: Path | str) -> ColmapModel:
    """Read a COLMAP sparse model folder: binary (``cameras.bin``, ``images.bin``) when present, else text."""
    model_dir = Path(model_dir)
    if not model_dir.is_dir():
        raise DatasetError(f"{model_dir}: COLMAP model folder not found")
    if (model_dir / "cameras.bin").is_file() or (model_dir / "images.bin").is_file():
        cams, imgs = model_dir / "cameras.bin", model_dir / "images.bin"
        reader_c, reader_i = _read_cameras_bin, _read_images_bin
    elif (model_dir / "cameras.txt").is_file() or (model_dir / "images.txt").is_file():
        cams, imgs = model_dir / "cameras.txt", model_dir / "images.txt"
        reader_c, reader_i = _read_cameras_txt, _read_images_txt
    else:
        inner = [
            d
            for d in (model_dir / "sparse" / "0", model_dir / "sparse", model_dir / "0")
            if any((d / f).is_file() for f in ("cameras.bin", "cameras.txt"))
        ]
        hint = f"did you mean {inner[0]}?" if inner else "it is usually sparse/0 of a COLMAP project"
        raise DatasetError(
            f"{model_dir}: not a COLMAP sparse model "
            f"(no cameras.bin/images.bin or cameras.txt/images.txt; {hint})"
        )
    for f in (cams, imgs):
        if not f.is_file():
            raise DatasetError(f"{f}: file not found (a COLMAP model needs both {cams.name} and {imgs.name})")
    cameras = reader_c(cams)
    images = reader_i(imgs)
    for im in images:
        if im.camera_id not in cameras:
            raise DatasetError(
                f"{imgs}: image {im.name} uses camera {im.camera_id}, which {cams} does not define"
            )
        if not all(math.isfinite(v) for v in (*im.qvec, *im.tvec)) or np.linalg.norm(im.qvec) < 1e-12:
            raise DatasetError(
                f"{imgs}: image {im.name} has an invalid pose (qvec {list(im.qvec)}, tvec {list(im.tvec)})"
            )
    if not images:
        raise DatasetError(f"{imgs}: no registered images")
    return ColmapModel(cameras, tuple(images), imgs)


def _camera(
    path: Path, where: str, cid: int, model: str, width: int, height: int, params: list[float]
) -> ColmapCamera:
    """A checked :class:`ColmapCamera` (known model, its number of parameters, positive size)."""
    n = _N_PARAMS.get(model)
    if n is None:
        raise DatasetError(f"{path}: {where}: unknown camera model {model!r}")
    if len(params) != n:
        raise DatasetError(f"{path}: {where}: {model} has {n} parameters; got {len(params)}")
    if width <= 0 or height <= 0:
        raise DatasetError(f"{path}: {where}: image size {width}x{height} is not positive")
    return ColmapCamera(cid, model, width, height, tuple(params))


def _text_lines(path: Path) -> list[tuple[int, str]]:
    """``(line number from 1, stripped line)`` of a text file."""
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path}: cannot read ({exc})") from None
    return [(n + 1, line.strip()) for n, line in enumerate(text.splitlines())]


def _read_cameras_txt(path: Path) -> dict[int, ColmapCamera]:
    """``cameras.txt``: one ``CAMERA_ID MODEL WIDTH HEIGHT PARAMS...`` line per camera."""
    out: dict[int, ColmapCamera] = {}
    for n, line in _text_lines(path):
        if not line or line.startswith("#"):
            continue
        e = line.split()
        try:
            cid, model, w, h = int(e[0]), e[1], int(e[2]), int(e[3])
            params = [float(v) for v in e[4:]]
        except (IndexError, ValueError):
            raise DatasetError(
                f"{path}: line {n}: expected 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS...'; got {line[:60]!r}"
            ) from None
        out[cid] = _camera(path, f"line {n}", cid, model, w, h, params)
    return out


def _read_images_txt(path: Path) -> list[ColmapImage]:
    """``images.txt``: per image a pose line and a (possibly empty) points2D line."""
    out: list[ColmapImage] = []
    lines = _text_lines(path)
    k = 0
    while k < len(lines):
        n, line = lines[k]
        k += 1
        if not line or line.startswith("#"):
            continue
        e = line.split()
        expected = (
            f"{path}: line {n}: expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME'; got {line[:60]!r}"
        )
        try:
            iid = int(e[0])
            q = tuple(float(v) for v in e[1:5])
            t = tuple(float(v) for v in e[5:8])
            cid = int(e[8])
            name = " ".join(e[9:])
        except (IndexError, ValueError):
            raise DatasetError(expected) from None
        if not name or len(q) != 4 or len(t) != 3:
            raise DatasetError(expected)
        out.append(ColmapImage(iid, q, t, cid, name))  # type: ignore[arg-type]
        k += 1  # the POINTS2D line that follows every image line (may be empty)
    return out


class _Reader:
    """Little-endian struct reader over a whole file; running out of bytes is a corrupt file."""

    def __init__(self, path: Path):
        """Read all of ``path``; an unreadable file is a :class:`DatasetError`."""
        self.path = path
        try:
            self.buf = path.read_bytes()
        except OSError as exc:
            raise DatasetError(f"{path}: cannot read ({exc.strerror})") from None
        self.pos = 0

    def corrupt(self, what: str) -> DatasetError:
        """The error for a corrupt file, saying ``what`` and where."""
        return DatasetError(
            f"{self.path}: corrupt COLMAP binary file ({what} at byte {self.pos} of {len(self.buf)})"
        )

    def read(self, fmt: str) -> tuple:
        """Unpack ``struct`` format ``fmt`` (little endian) at the current position and move past it."""
        size = struct.calcsize("<" + fmt)
        if self.pos + size > len(self.buf):
            raise self.corrupt("file ends early")
        vals = struct.unpack_from("<" + fmt, self.buf, self.pos)
        self.pos += size
        return vals

    def string(self) -> str:
        """A NUL-terminated UTF-8 string."""
        end = self.buf.find(b"\x00", self.pos)
        if end < 0:
            raise self.corrupt("unterminated image name")
        raw = self.buf[self.pos : end]
        self.pos = end + 1
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            raise self.corrupt("image name is not UTF-8") from None

    def count(self, min_item_bytes: int, what: str) -> int:
        """A uint64 item count, refused when that many items of ``min_item_bytes`` cannot fit."""
        (n,) = self.read("Q")
        if n * min_item_bytes > len(self.buf) - self.pos:
            raise self.corrupt(f"{n} {what} cannot fit in the file")
        return n

    def finish(self) -> None:
        """Refuse bytes left after the last item."""
        if self.pos != len(self.buf):
            raise self.corrupt(f"{len(self.buf) - self.pos} trailing bytes")


def _read_cameras_bin(path: Path) -> dict[int, ColmapCamera]:
    """``cameras.bin``: count, then per camera id, model id, width, height and the model's doubles."""
    r = _Reader(path)
    out: dict[int, ColmapCamera] = {}
    for k in range(r.count(24, "cameras")):
        cid, model_id, w, h = r.read("iiQQ")
        if model_id not in COLMAP_MODELS:
            raise r.corrupt(f"camera #{k}: unknown camera model id {model_id}")
        name, n = COLMAP_MODELS[model_id]
        params = list(r.read("d" * n))
        out[cid] = _camera(path, f"camera {cid}", cid, name, w, h, params)
    r.finish()
    return out


def _read_images_bin(path: Path) -> list[ColmapImage]:
    """``images.bin``: count, then per image id, qvec, tvec, camera id, name and its 2D points (skipped)."""
    r = _Reader(path)
    out: list[ColmapImage] = []
    for _ in range(r.count(73, "images")):
        vals = r.read("idddddddi")
        name = r.string()
        (n_pts,) = r.read("Q")
        if n_pts * 24 > len(r.buf) - r.pos:
            raise r.corrupt(f"image {name}: {n_pts} points cannot fit in the file")
        r.pos += 24 * n_pts  # (x, y, point3D_id) per keypoint: not needed here
        out.append(ColmapImage(int(vals[0]), tuple(vals[1:5]), tuple(vals[5:8]), int(vals[8]), name))  # type: ignore[arg-type]
    r.finish()
    return out
