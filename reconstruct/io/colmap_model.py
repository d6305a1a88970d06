"""COLMAP sparse models, read with pycolmap: cameras, registered images and 3D points with tracks.

:func:`read_colmap_model` reads a model folder (binary ``.bin`` or text ``.txt``; the
layout before COLMAP 3.12 and the one with ``rigs`` / ``frames`` since) through
``pycolmap.Reconstruction`` into a :class:`ColmapModel` of plain numpy values, so that
nothing downstream depends on pycolmap's objects.  :func:`colmap_T_world_cam` turns an
image's pose into the dataset's convention, and :mod:`reconstruct.io.undistort` its
camera into a pinhole one.  Every problem is a :class:`~reconstruct.check.DatasetError`
of one line naming the folder or file.

Conventions converted here
--------------------------
* COLMAP stores world-to-camera ``cam_from_world = [R | t]`` with ``X_cam = R X_world + t``
  (OpenCV axes: x right, y down, z forward); the dataset stores the camera-to-world
  ``T_world_cam = inv([R | t])``.
* COLMAP puts the centre of the top-left pixel at (0.5, 0.5), the dataset at (0, 0):
  see :data:`PIXEL_CENTRE_OFFSET` (applied in :mod:`reconstruct.io.undistort`).
* A sparse model's unit is whatever the reconstruction chose (COLMAP has no scale); the
  importer's ``scale`` multiplies camera centres and points into metres.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap

from reconstruct.check import DatasetError

PIXEL_CENTRE_OFFSET = 0.5
"""COLMAP's principal point minus ours, pixels (COLMAP: top-left pixel centre at (0.5, 0.5))."""

CAMERA_PARAMS: dict[int, int] = {0: 3, 1: 4, 2: 4, 3: 5, 4: 8, 5: 8, 6: 12, 7: 5, 8: 4, 9: 5, 10: 12, 11: 16}
"""COLMAP camera model id -> number of parameters (COLMAP ``src/colmap/sensor/models.h``)."""


@dataclass(frozen=True)
class ColmapCamera:
    """One camera of a model.

    model : COLMAP's model name (``SIMPLE_RADIAL``, ...).
    params : (n,) float64 in COLMAP's order and pixel convention
        (e.g. SIMPLE_PINHOLE: f, cx, cy; SIMPLE_RADIAL: f, cx, cy, k).
    """

    camera_id: int
    model: str
    width: int
    height: int
    params: tuple[float, ...]


@dataclass(frozen=True)
class ColmapImage:
    """One registered image: its world-to-camera rotation ``R`` (3, 3) and translation ``t`` (3,)."""

    image_id: int
    R: np.ndarray
    t: np.ndarray
    camera_id: int
    name: str


@dataclass(frozen=True)
class ColmapPoints:
    """A model's 3D points and the images that observed each (its track), in CSR form.

    xyz : (n, 3) float64 model units.  rgb : (n, 3) uint8.
    track_offsets : (n + 1,) int64; point k's observing image ids are
        ``track_image_ids[track_offsets[k]:track_offsets[k + 1]]`` (sorted, unique).
    """

    xyz: np.ndarray
    rgb: np.ndarray
    track_offsets: np.ndarray
    track_image_ids: np.ndarray


@dataclass(frozen=True)
class ColmapModel:
    """A sparse model's cameras (by id), registered images (by name) and points; ``source`` is its folder."""

    cameras: dict[int, ColmapCamera]
    images: tuple[ColmapImage, ...]
    points: ColmapPoints
    source: Path


def colmap_T_world_cam(image: ColmapImage, scale: float = 1.0) -> np.ndarray:
    """(4, 4) camera-to-world pose of a COLMAP image, translation multiplied by ``scale``."""
    T = np.eye(4)
    T[:3, :3] = image.R.T
    T[:3, 3] = -(image.R.T @ image.t) * scale
    return T


def read_colmap_model(model_dir: Path | str) -> ColmapModel:
    """Read a COLMAP sparse model folder (binary when ``cameras.bin`` is there, else text).

    Images without a pose are left out; a model without any registered image, an image
    whose pose is not finite, or files pycolmap cannot parse are refused with one line.
    """
    model_dir = Path(model_dir)
    if not model_dir.is_dir():
        raise DatasetError(f"{model_dir}: COLMAP model folder not found")
    suffix = _layout(model_dir)
    if suffix == ".bin":
        _check_cameras_bin(model_dir / "cameras.bin")
    else:
        for name in ("cameras.txt", "points3D.txt"):
            _text(model_dir / name)
        _check_images_txt(model_dir / "images.txt")
    rec = pycolmap.Reconstruction()
    try:
        (rec.read_binary if suffix == ".bin" else rec.read_text)(str(model_dir))
    except Exception as exc:  # pycolmap raises ValueError, IndexError, RuntimeError on bad files
        raise DatasetError(
            f"{model_dir}: cannot read the COLMAP model ({type(exc).__name__}: {_one_line(exc)}); "
            f"a {suffix} file may be truncated, corrupt or inconsistent"
        ) from None
    cameras = {
        int(cid): ColmapCamera(
            int(cid), c.model.name, int(c.width), int(c.height), tuple(map(float, c.params))
        )
        for cid, c in rec.cameras.items()
    }
    try:
        images = tuple(
            sorted((_image(model_dir, im) for im in rec.images.values() if im.has_pose), key=_name)
        )
    except UnicodeDecodeError:
        raise DatasetError(f"{model_dir}: an image name in the model is not UTF-8") from None
    if not images:
        raise DatasetError(f"{model_dir}: the model has no registered image")
    return ColmapModel(cameras, images, _points(rec, model_dir), model_dir)


def _layout(model_dir: Path) -> str:
    """``.bin`` or ``.txt``: which files the folder holds; a folder with neither is refused with a hint."""
    for suffix in (".bin", ".txt"):
        present = [f for f in ("cameras", "images", "points3D") if (model_dir / f"{f}{suffix}").is_file()]
        if len(present) == 3:
            return suffix
        if present:
            missing = sorted({"cameras", "images", "points3D"} - set(present))
            raise DatasetError(
                f"{model_dir / (missing[0] + suffix)}: file not found "
                f"(a COLMAP model needs cameras{suffix}, images{suffix} and points3D{suffix})"
            )
    inner = [
        d
        for d in (model_dir / "sparse" / "0", model_dir / "sparse", model_dir / "0")
        if any((d / f).is_file() for f in ("cameras.bin", "cameras.txt"))
    ]
    hint = f"did you mean {inner[0]}?" if inner else "it is usually sparse/0 of a COLMAP project"
    raise DatasetError(
        f"{model_dir}: not a COLMAP sparse model (no cameras/images/points3D .bin or .txt; {hint})"
    )


def _text(path: Path) -> str:
    """A model text file as UTF-8 (COLMAP writes it so); another encoding is refused naming the byte."""
    data = path.read_bytes()
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise DatasetError(
            f"{path}: not UTF-8 text (byte {exc.start} is 0x{data[exc.start]:02x}); COLMAP writes UTF-8"
        ) from None


def _is_number(word: str) -> bool:
    try:
        float(word)
    except ValueError:
        return False
    return True


def _check_images_txt(path: Path) -> None:
    """Refuse an ``images.txt`` whose lines do not come in pairs.

    COLMAP's text reader takes the line after each image line as its POINTS2D line, whatever it
    holds; with the POINTS2D lines left out it reads every second image as the points of the one
    before and imports half the frames.  Each image line (``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID
    NAME``) must be followed by a line of ``X Y POINT3D_ID`` triples (possibly empty).
    """
    lines = _text(path).split("\n")
    k = 0
    while k < len(lines):
        line = lines[k].strip()
        if not line or line.startswith("#"):
            k += 1
            continue
        words = line.split()
        if len(words) < 10 or not all(_is_number(w) for w in words[:9]):
            raise DatasetError(
                f"{path}: line {k + 1} is not an image line (IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME)"
            )
        points = lines[k + 1].split() if k + 1 < len(lines) else []
        if len(points) % 3 or not all(_is_number(w) for w in points):
            raise DatasetError(
                f"{path}: line {k + 2} should be the POINTS2D line (X Y POINT3D_ID triples, or empty) "
                f"of image {words[9]!r} on line {k + 1}; were the POINTS2D lines left out?"
            )
        k += 2


def _check_cameras_bin(path: Path) -> None:
    """Refuse a ``cameras.bin`` whose length does not match its content.

    pycolmap reads a truncated (or padded) ``cameras.bin`` without complaint and makes up the
    missing intrinsics; the file is small and its layout fixed (count, then per camera id,
    model id, width, height and the model's parameters), so it is walked here first.
    """
    raw = path.read_bytes()
    at = 8
    if len(raw) < at:
        raise DatasetError(f"{path}: corrupt COLMAP binary file (truncated: {len(raw)} bytes)")
    (count,) = struct.unpack_from("<Q", raw)
    for k in range(count):
        if at + 24 > len(raw):
            raise DatasetError(f"{path}: corrupt COLMAP binary file (truncated in camera {k + 1} of {count})")
        _, model_id = struct.unpack_from("<ii", raw, at)
        n = CAMERA_PARAMS.get(model_id)
        if n is None:
            raise DatasetError(f"{path}: camera {k + 1} of {count}: unknown camera model id {model_id}")
        at += 24 + 8 * n
    if at != len(raw):
        what = "truncated" if at > len(raw) else f"{len(raw) - at} bytes after the last camera"
        raise DatasetError(f"{path}: corrupt COLMAP binary file ({what})")


def _one_line(exc: BaseException) -> str:
    """An exception's message on one line, at most 160 characters."""
    text = " ".join(str(exc).split())
    return text[:157] + "..." if len(text) > 160 else text


def _name(image: ColmapImage) -> str:
    return image.name


def _image(model_dir: Path, im) -> ColmapImage:
    """A checked :class:`ColmapImage` of a registered pycolmap image (finite, proper rotation)."""
    m = np.asarray(im.cam_from_world().matrix(), dtype=np.float64)
    R, t = m[:, :3], m[:, 3]
    if not np.all(np.isfinite(m)) or abs(np.linalg.det(R) - 1.0) > 1e-6:
        raise DatasetError(f"{model_dir}: image {im.name} has an invalid pose (cam_from_world {m.tolist()})")
    return ColmapImage(int(im.image_id), R, t, int(im.camera_id), str(im.name))


def _points(rec, model_dir: Path) -> ColmapPoints:
    """The model's points in id order, with their tracks as sorted unique image ids."""
    ids = sorted(rec.points3D.keys())
    xyz = np.empty((len(ids), 3), np.float64)
    rgb = np.empty((len(ids), 3), np.uint8)
    offsets = np.zeros(len(ids) + 1, np.int64)
    tracks = []
    for k, pid in enumerate(ids):
        p = rec.points3D[pid]
        xyz[k] = p.xyz
        rgb[k] = p.color
        track = np.unique(np.fromiter((e.image_id for e in p.track.elements), np.int64))
        tracks.append(track)
        offsets[k + 1] = offsets[k] + len(track)
    flat = np.concatenate(tracks) if tracks else np.zeros(0, np.int64)
    if not np.all(np.isfinite(xyz)):
        bad = int(np.flatnonzero(~np.isfinite(xyz).all(axis=1))[0])
        raise DatasetError(f"{model_dir}: 3D point {ids[bad]} has a non-finite position")
    return ColmapPoints(xyz, rgb, offsets, flat)


def finite_params(camera: ColmapCamera, source: Path | str) -> tuple[float, ...]:
    """The camera's parameters, refused unless finite with positive focal lengths."""
    p = camera.params
    if not all(math.isfinite(v) for v in p) or p[0] <= 0 or (camera.model == "PINHOLE" and p[1] <= 0):
        raise DatasetError(f"{source}: camera {camera.camera_id} has invalid intrinsics {list(p)}")
    return p
