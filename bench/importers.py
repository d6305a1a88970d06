"""Bring your own capture: COLMAP sparse models and COCO instance masks → dataset format v1.

``panicle import colmap`` turns a COLMAP sparse model (text ``cameras.txt`` +
``images.txt`` or binary ``cameras.bin`` + ``images.bin``) and its image
folder into a panicle folder (``calib.json``, ``poses.json``, ``left/``);
``panicle import coco`` adds a segmenter's COCO instance annotations to it as
``masks/`` and ``scores/``.  See ``docs/bring-your-own-data.md``.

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
  scale); ``scale`` multiplies the camera centres into metres.  Scoring does
  not depend on the unit; stereo reconstruction does.

Every problem is a :class:`reconstruct.dataset.DatasetError` with one line
naming the file, and nothing is left behind: the panicle folder is built in
a temporary folder beside the target and renamed into place when complete.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import logging
import math
import os
import shutil
import struct
import tempfile
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from reconstruct.dataset import (
    Calibration,
    DatasetError,
    load_panicle,
    read_calib,
    validate_panicle,
    write_poses,
)
from reconstruct.io import write_json, write_png, write_text

log = logging.getLogger(__name__)

# ------------------------------------------------------------------ COLMAP model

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
PINHOLE_MODELS = ("SIMPLE_PINHOLE", "PINHOLE")
"""The models imported; every other one has lens distortion and is refused."""

PIXEL_CENTRE_OFFSET = 0.5
"""COLMAP's principal point minus ours, pixels (COLMAP: top-left pixel centre at (0.5, 0.5))."""

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")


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
            f"{model_dir}: not a COLMAP sparse model (no cameras.bin/images.bin or cameras.txt/images.txt; {hint})"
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
    n = _N_PARAMS.get(model)
    if n is None:
        raise DatasetError(f"{path}: {where}: unknown camera model {model!r}")
    if len(params) != n:
        raise DatasetError(f"{path}: {where}: {model} has {n} parameters; got {len(params)}")
    if width <= 0 or height <= 0:
        raise DatasetError(f"{path}: {where}: image size {width}x{height} is not positive")
    return ColmapCamera(cid, model, width, height, tuple(params))


def _text_lines(path: Path) -> list[tuple[int, str]]:
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path}: cannot read ({exc})") from None
    return [(n + 1, line.strip()) for n, line in enumerate(text.splitlines())]


def _read_cameras_txt(path: Path) -> dict[int, ColmapCamera]:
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
        try:
            iid = int(e[0])
            q = tuple(float(v) for v in e[1:5])
            t = tuple(float(v) for v in e[5:8])
            cid = int(e[8])
            name = " ".join(e[9:])
        except (IndexError, ValueError):
            raise DatasetError(
                f"{path}: line {n}: expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME'; got {line[:60]!r}"
            ) from None
        if not name or len(q) != 4 or len(t) != 3:
            raise DatasetError(
                f"{path}: line {n}: expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME'; got {line[:60]!r}"
            )
        out.append(ColmapImage(iid, q, t, cid, name))  # type: ignore[arg-type]
        k += 1  # the POINTS2D line that follows every image line (may be empty)
    return out


class _Reader:
    """Little-endian struct reader over a whole file; running out of bytes is a corrupt file."""

    def __init__(self, path: Path):
        self.path = path
        try:
            self.buf = path.read_bytes()
        except OSError as exc:
            raise DatasetError(f"{path}: cannot read ({exc.strerror})") from None
        self.pos = 0

    def corrupt(self, what: str) -> DatasetError:
        return DatasetError(
            f"{self.path}: corrupt COLMAP binary file ({what} at byte {self.pos} of {len(self.buf)})"
        )

    def read(self, fmt: str) -> tuple:
        size = struct.calcsize("<" + fmt)
        if self.pos + size > len(self.buf):
            raise self.corrupt("file ends early")
        vals = struct.unpack_from("<" + fmt, self.buf, self.pos)
        self.pos += size
        return vals

    def string(self) -> str:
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
        (n,) = self.read("Q")
        if n * min_item_bytes > len(self.buf) - self.pos:
            raise self.corrupt(f"{n} {what} cannot fit in the file")
        return n

    def finish(self) -> None:
        if self.pos != len(self.buf):
            raise self.corrupt(f"{len(self.buf) - self.pos} trailing bytes")


def _read_cameras_bin(path: Path) -> dict[int, ColmapCamera]:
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


# ------------------------------------------------------------------ folder building


@contextlib.contextmanager
def _staged_folder(target: Path) -> Iterator[Path]:
    """A temporary folder beside ``target``, renamed onto it on success and removed on any error.

    Parent folders created for it are removed again on an error when left empty.
    """
    target = Path(target)
    if target.exists():
        raise DatasetError(f"{target}: already exists; import into a new folder (or delete it first)")
    created: list[Path] = []
    parent = target.parent
    while not parent.exists():
        created.append(parent)
        parent = parent.parent
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.importing-", dir=target.parent))
    except OSError as exc:
        raise DatasetError(f"{target}: cannot create the folder ({exc.strerror})") from None
    try:
        yield tmp
        os.rename(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        for d in created:  # innermost first
            with contextlib.suppress(OSError):
                d.rmdir()
        raise


@contextlib.contextmanager
def _closing(bar) -> Iterator[None]:
    try:
        yield
    finally:
        if bar is not None:
            bar.close()


def _png_info(path: Path) -> tuple[int, int, int, int] | None:
    """(height, width, bit depth, colour type) from a PNG header, or None for another format."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(26)
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read ({exc.strerror})") from None
    if len(head) < 26 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        return None
    return int.from_bytes(head[20:24], "big"), int.from_bytes(head[16:20], "big"), head[24], head[25]


def _copy_image(src: Path, dst: Path, size: tuple[int, int], what: str) -> None:
    """Copy an 8-bit gray/RGB PNG as it is; decode anything else (JPEG, ...) and write an 8-bit RGB PNG.

    ``size`` is the expected (height, width); a mismatch is an error naming ``what``.
    """
    import cv2

    info = _png_info(src)
    if info is not None and info[2] == 8 and info[3] in (0, 2):
        if info[:2] != size:
            raise DatasetError(f"{src}: image is {info[1]}x{info[0]}, {what} says {size[1]}x{size[0]}")
        shutil.copyfile(src, dst)
        return
    img = cv2.imdecode(np.frombuffer(src.read_bytes(), dtype=np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise DatasetError(f"{src}: cannot decode the image (corrupt, or a format OpenCV cannot read)")
    if img.shape[:2] != size:
        raise DatasetError(f"{src}: image is {img.shape[1]}x{img.shape[0]}, {what} says {size[1]}x{size[0]}")
    write_png(dst, cv2.cvtColor(img, cv2.COLOR_BGR2RGB))


def _find_image(folder: Path, name: str) -> Path | None:
    """``folder/name`` when it is a file, else None."""
    p = folder / name
    return p if p.is_file() else None


def _register_in_table(dataset: Path, pid: str) -> bool:
    """Append ``pid`` to ``dataset/panicles.csv`` when that table exists and lacks it; True when appended."""
    table = dataset / "panicles.csv"
    if not table.is_file():
        return False
    with open(table, newline="") as fh:
        reader = csv.DictReader(fh)
        fields = list(reader.fieldnames or [])
        rows = list(reader)
    if "panicle_id" not in fields:
        raise DatasetError(f"{table}: expected a header with a 'panicle_id' column")
    if any(r.get("panicle_id") == pid for r in rows):
        return False
    rows.append({f: (pid if f == "panicle_id" else "") for f in fields})
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    write_text(table, buf.getvalue())
    return True


# ------------------------------------------------------------------ import colmap


@dataclass(frozen=True)
class ColmapImport:
    """What :func:`import_colmap` wrote."""

    folder: Path
    frame_ids: tuple[str, ...]
    calib: Calibration
    skipped_images: int
    """Image files in the images folder that the model does not register (not imported)."""
    added_to_table: bool
    """True when the panicle was appended to an existing ``panicles.csv``."""


def import_colmap(
    model_dir: Path | str,
    images_dir: Path | str,
    out: Path | str,
    *,
    scale: float = 1.0,
    rig: Path | str | None = None,
    right_dir: Path | str | None = None,
    progress_factory: Callable[[int], object] | None = None,
) -> ColmapImport:
    """Write the panicle folder ``out`` (``DATASET/ID``) from a COLMAP sparse model.

    Parameters
    ----------
    model_dir : folder with cameras + images (.bin or .txt) of an undistorted
        (PINHOLE / SIMPLE_PINHOLE) model; every image shares one set of intrinsics.
    images_dir : the images the model was made from (COLMAP's ``--image_path``);
        image ``NAME`` of the model is ``images_dir/NAME``.
    out : the panicle folder to create (must not exist).
    scale : metres per model unit; multiplies the camera centres (default 1: the model is metric).
    rig : a stereo ``calib.json`` (metres) of the rig whose left camera the model
        registered: its K_left, K_right and T_left_right are used. Without it the
        calibration is monocular (``T_left_right`` null).
    right_dir : with ``rig``: right images, named like the left ones (same file name).
    progress_factory : ``f(total)`` returning a progress bar (``update(1)`` per image, ``close()``).

    Frame ids are the image names' stems, sorted by name; ``left/<id>.png`` is
    the image copied (PNG) or converted (anything else, via OpenCV).
    """
    model_dir, images_dir, out = Path(model_dir), Path(images_dir), Path(out)
    if not (scale > 0 and math.isfinite(scale)):
        raise DatasetError(f"--scale must be a positive number of metres per model unit; got {scale!r}")
    if (rig is None) != (right_dir is None):
        raise DatasetError(
            "a stereo import needs both --rig CALIB.json and --right-images DIR (or neither, for monocular)"
        )
    model = read_colmap_model(model_dir)
    cams_file = model.source.with_name("cameras" + model.source.suffix)
    used = sorted({im.camera_id for im in model.images})
    Ks = {cid: colmap_K(model.cameras[cid], cams_file) for cid in used}
    sizes = {cid: (model.cameras[cid].height, model.cameras[cid].width) for cid in used}
    c0 = used[0]
    for cid in used[1:]:
        if sizes[cid] != sizes[c0] or not np.allclose(Ks[cid], Ks[c0], rtol=1e-9, atol=1e-9):
            raise DatasetError(
                f"{cams_file}: the images use {len(used)} cameras with different intrinsics (camera {c0} and camera {cid}); "
                "a panicle has one camera matrix: run COLMAP with one shared camera "
                "(feature_extractor --ImageReader.single_camera 1) or import each camera's images separately"
            )
    height, width = sizes[c0]
    if not images_dir.is_dir():
        raise DatasetError(f"{images_dir}: images folder not found")

    images = sorted(model.images, key=lambda im: im.name)
    ids = [Path(im.name).stem for im in images]
    seen: dict[str, str] = {}
    for im, fid in zip(images, ids):
        if fid in seen:
            raise DatasetError(
                f"{model.source}: images {seen[fid]} and {im.name} give the same frame id {fid!r}; "
                "file stems must be unique"
            )
        seen[fid] = im.name
    sources = []
    for im in images:
        src = _find_image(images_dir, im.name)
        if src is None:
            raise DatasetError(
                f"{images_dir / im.name}: image {im.name} of {model.source} not found in {images_dir}"
            )
        sources.append(src)

    if rig is not None:
        calib = read_calib(Path(rig))
        if calib.monocular:
            raise DatasetError(
                f"{rig}: --rig needs a stereo calibration (K_right and T_left_right); this one is monocular"
            )
        if (calib.height, calib.width) != (height, width):
            raise DatasetError(
                f"{rig}: rig images are {calib.width}x{calib.height}, {cams_file} says {width}x{height}"
            )
        if not np.allclose(calib.K_left, Ks[c0], rtol=0.02, atol=2.0):
            log.warning(
                "%s: K_left differs from the COLMAP camera's (%s vs %s); using the rig's",
                rig,
                np.round(calib.K_left, 2).tolist(),
                np.round(Ks[c0], 2).tolist(),
            )
        right_dir = Path(right_dir)  # type: ignore[arg-type]
        if not right_dir.is_dir():
            raise DatasetError(f"{right_dir}: right images folder not found")
        rights = []
        for im in images:
            src = _find_image(right_dir, Path(im.name).name)
            if src is None:
                raise DatasetError(
                    f"{right_dir / Path(im.name).name}: no right image for {im.name} (right images are named like the left ones)"
                )
            rights.append(src)
    else:
        calib = Calibration(width=width, height=height, K_left=Ks[c0], K_right=None, T_left_right=None)
        rights = []

    registered = {s.resolve() for s in sources}
    skipped = sum(
        1
        for p in images_dir.iterdir()
        if p.suffix.lower() in IMAGE_SUFFIXES and p.resolve() not in registered
    )
    poses = np.stack([colmap_T_world_cam(im, scale) for im in images])
    bar = progress_factory(len(ids) * (2 if rights else 1)) if progress_factory else None
    with _staged_folder(out) as tmp, _closing(bar):
        for sub, srcs, what in (("left", sources, str(cams_file)), ("right", rights, str(rig))):
            if not srcs:
                continue
            (tmp / sub).mkdir()
            for fid, src in zip(ids, srcs):
                _copy_image(src, tmp / sub / f"{fid}.png", (height, width), what)
                if bar is not None:
                    bar.update(1)
        write_json(tmp / "calib.json", calib.to_json())
        write_poses(
            tmp / "poses.json",
            ids,
            poses,
            extra={
                "source": {
                    "colmap_model": str(model_dir.resolve()),
                    "images": str(images_dir.resolve()),
                    "scale_m_per_unit": scale,
                }
            },
        )
        problems = validate_panicle(tmp, require_right=bool(rights))
        if problems:
            raise DatasetError(problems[0].replace(str(tmp), str(out)))
    try:
        added = _register_in_table(out.parent, out.name)
    except BaseException:
        shutil.rmtree(out, ignore_errors=True)
        raise
    return ColmapImport(out, tuple(ids), calib, skipped, added)


# ------------------------------------------------------------------ import coco


@dataclass(frozen=True)
class CocoImport:
    """What :func:`import_coco` wrote."""

    folder: Path
    category: str
    n_instances: int
    frames_without_annotations: tuple[str, ...]
    skipped_crowd: int
    """``iscrowd`` annotations (groups, not single seeds): not imported."""


def _pycocotools_mask():
    try:
        from pycocotools import mask as mask_utils
    except ImportError:  # pragma: no cover - a declared dependency
        raise DatasetError("panicle import coco needs pycocotools: pip install pycocotools") from None
    return mask_utils


def _choose_category(path: Path, categories: list, wanted: str | None) -> tuple[int, str]:
    cats = []
    for c in categories:
        if not isinstance(c, dict) or "id" not in c:
            raise DatasetError(f"{path}: every entry of 'categories' needs an 'id' (and a 'name')")
        cats.append((c["id"], str(c.get("name", c["id"]))))
    listing = ", ".join(f"{name} ({cid})" for cid, name in cats) or "none"
    if wanted is None:
        if len(cats) != 1:
            raise DatasetError(
                f"{path}: {len(cats)} categories ({listing}); choose the seed category with --category NAME_OR_ID"
            )
        return cats[0]
    by_name = [c for c in cats if c[1] == wanted]
    if by_name:
        return by_name[0]
    by_id = [c for c in cats if str(c[0]) == wanted]
    if by_id:
        return by_id[0]
    raise DatasetError(f"{path}: no category {wanted!r} (have {listing})")


def _decode(seg, h: int, w: int, where: str, mask_utils) -> np.ndarray:
    """pycocotools decoding of one segmentation (COCO API's ``annToRLE`` + ``decode``)."""
    if isinstance(seg, list):
        polys = [list(map(float, p)) for p in seg]
        if not polys or any(len(p) < 6 or len(p) % 2 for p in polys):
            raise DatasetError(f"{where}: a polygon needs at least 3 (x, y) points")
        rle = mask_utils.merge(mask_utils.frPyObjects(polys, h, w))
    elif isinstance(seg, dict) and "counts" in seg and "size" in seg:
        if [int(v) for v in seg["size"]] != [h, w]:
            raise DatasetError(
                f"{where}: RLE size {seg['size']} differs from the image size [{h}, {w}] (height, width)"
            )
        if isinstance(seg["counts"], list):
            if sum(int(c) for c in seg["counts"]) != h * w:
                raise DatasetError(f"{where}: uncompressed RLE counts do not sum to {h}x{w} pixels")
            rle = mask_utils.frPyObjects(seg, h, w)
        else:
            counts = seg["counts"]
            rle = {"size": [h, w], "counts": counts.encode("ascii") if isinstance(counts, str) else counts}
    else:
        raise DatasetError(f"{where}: segmentation must be a polygon list or an RLE {{'size', 'counts'}}")
    return mask_utils.decode(rle)


def _decode_segmentation(seg, h: int, w: int, where: str, mask_utils) -> np.ndarray:
    """(h, w) bool mask of a COCO segmentation: polygons, uncompressed RLE or compressed RLE."""
    try:
        with warnings.catch_warnings():
            # pycocotools 2.0.x under numpy 2 warns "__array__ implementation doesn't accept a copy keyword"
            warnings.filterwarnings(
                "ignore", message=r"__array__ implementation", category=DeprecationWarning
            )
            m = _decode(seg, h, w, where, mask_utils)
    except DatasetError:
        raise
    except (TypeError, ValueError, UnicodeEncodeError) as exc:
        raise DatasetError(f"{where}: cannot decode the segmentation ({exc})") from None
    if m.shape[:2] != (h, w):
        raise DatasetError(f"{where}: decoded mask is {m.shape[1]}x{m.shape[0]}, the image is {w}x{h}")
    return m.astype(bool)


def import_coco(
    annotations: Path | str,
    panicle_dir: Path | str,
    *,
    category: str | None = None,
    replace: bool = False,
    progress_factory: Callable[[int], object] | None = None,
) -> CocoImport:
    """Write ``masks/<id>.png`` and ``scores/<id>.json`` of a panicle from COCO instance annotations.

    Parameters
    ----------
    annotations : a COCO instances file (``images``, ``annotations``, ``categories``);
        segmentations as polygons, uncompressed or compressed RLE.
    panicle_dir : the panicle folder (``DATASET/ID``); COCO images are matched to
        its frames by file-name stem (``left/000.png`` and ``000.jpg`` both match frame ``000``).
    category : the seed category's name or id (needed when the file has several).
    replace : replace existing ``masks/`` and ``scores/``.
    progress_factory : ``f(total)`` returning a progress bar (``update(1)`` per frame, ``close()``).

    Instance ids are 1..n per image in annotation order (a later annotation is
    drawn over an earlier one where they overlap); an instance's confidence is
    its annotation's ``score`` (1.0 when absent). A frame without annotations
    gets an all-zero mask. ``iscrowd`` annotations are skipped.
    """
    annotations, panicle_dir = Path(annotations), Path(panicle_dir)
    mask_utils = _pycocotools_mask()
    panicle = load_panicle(panicle_dir, require_right=False)
    h, w = panicle.calib.height, panicle.calib.width
    if not annotations.is_file():
        raise DatasetError(f"{annotations}: file not found")
    try:
        data = json.loads(annotations.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{annotations}: corrupt JSON ({exc})") from None
    if not isinstance(data, dict) or not all(
        isinstance(data.get(k), list) for k in ("images", "annotations")
    ):
        raise DatasetError(
            f"{annotations}: expected a COCO instances file: an object with 'images', 'annotations' and "
            "'categories' lists (a bare results list has no file names to match frames by)"
        )
    categories = data.get("categories")
    if not isinstance(categories, list) or not categories:  # tolerated: take the ids the annotations use
        ids = sorted({a.get("category_id") for a in data["annotations"] if isinstance(a, dict)}, key=str)
        categories = [{"id": i, "name": str(i)} for i in ids]
    cat_id, cat_name = _choose_category(annotations, categories, category)
    frames = set(panicle.frame_ids)

    image_frame: dict[object, str] = {}
    frame_image: dict[str, str] = {}
    for n, im in enumerate(data["images"]):
        if not isinstance(im, dict) or "id" not in im or "file_name" not in im:
            raise DatasetError(f"{annotations}: images[{n}] needs 'id' and 'file_name'")
        name = str(im["file_name"])
        fid = Path(name.replace("\\", "/")).stem
        if fid not in frames:
            examples = ", ".join(sorted(frames)[:3])
            raise DatasetError(
                f"{annotations}: image {name!r} (id {im['id']}) matches no frame of {panicle_dir / 'poses.json'} "
                f"(images are matched by file-name stem; frame ids are {examples}, ...)"
            )
        if fid in frame_image:
            raise DatasetError(
                f"{annotations}: images {frame_image[fid]!r} and {name!r} both match frame {fid}"
            )
        if ("width" in im and im["width"] != w) or ("height" in im and im["height"] != h):
            raise DatasetError(
                f"{annotations}: image {name!r} is {im.get('width')}x{im.get('height')}, "
                f"{panicle_dir / 'calib.json'} says {w}x{h}"
            )
        image_frame[im["id"]] = fid
        frame_image[fid] = name

    per_frame: dict[str, list[dict]] = {fid: [] for fid in panicle.frame_ids}
    crowd = 0
    for n, ann in enumerate(data["annotations"]):
        if not isinstance(ann, dict) or "image_id" not in ann or "category_id" not in ann:
            raise DatasetError(
                f"{annotations}: annotations[{n}] needs 'image_id', 'category_id' and 'segmentation'"
            )
        if ann["category_id"] != cat_id:
            continue
        if ann["image_id"] not in image_frame:
            raise DatasetError(
                f"{annotations}: annotations[{n}] refers to image id {ann['image_id']}, which 'images' does not list"
            )
        if ann.get("iscrowd"):
            crowd += 1
            continue
        if "segmentation" not in ann:
            raise DatasetError(f"{annotations}: annotations[{n}] (id {ann.get('id')}) has no 'segmentation'")
        per_frame[image_frame[ann["image_id"]]].append(dict(ann, _index=n))

    masks_dir, scores_dir = panicle_dir / "masks", panicle_dir / "scores"
    if not replace and (masks_dir.exists() or scores_dir.exists()):
        raise DatasetError(
            f"{masks_dir}: the panicle already has masks/ or scores/; give --replace to replace them"
        )
    stage = Path(tempfile.mkdtemp(prefix=".coco-importing-", dir=panicle_dir))
    total = 0
    empty: list[str] = []
    bar = progress_factory(len(panicle.frame_ids)) if progress_factory else None
    try:
        (stage / "masks").mkdir()
        (stage / "scores").mkdir()
        for fid in panicle.frame_ids:
            anns = per_frame[fid]
            if len(anns) > np.iinfo(np.uint16).max:
                raise DatasetError(
                    f"{annotations}: image {frame_image[fid]!r} has {len(anns)} instances; a uint16 mask holds 65535"
                )
            mask = np.zeros((h, w), dtype=np.uint16)
            scores: dict[str, float] = {}
            for k, ann in enumerate(anns, start=1):
                where = f"{annotations}: annotations[{ann['_index']}] (id {ann.get('id')}, image {frame_image[fid]!r})"
                m = _decode_segmentation(ann["segmentation"], h, w, where, mask_utils)
                score = ann.get("score", 1.0)
                if (
                    not isinstance(score, (int, float))
                    or isinstance(score, bool)
                    or not (0.0 <= score <= 1.0)
                ):
                    raise DatasetError(f"{where}: score {score!r} is not a confidence in [0, 1]")
                mask[m] = k
                scores[str(k)] = float(score)
            if not anns:
                empty.append(fid)
            total += len(anns)
            write_png(stage / "masks" / f"{fid}.png", mask)
            write_json(stage / "scores" / f"{fid}.json", scores)
            if bar is not None:
                bar.update(1)
        _swap_in(stage, panicle_dir, ("masks", "scores"))
    finally:
        shutil.rmtree(stage, ignore_errors=True)
        if bar is not None:
            bar.close()
    if empty:
        log.info(
            "%d of %d frames have no %s annotations (all-zero masks)",
            len(empty),
            len(panicle.frame_ids),
            cat_name,
        )
    return CocoImport(panicle_dir, cat_name, total, tuple(empty), crowd)


def _swap_in(stage: Path, folder: Path, names: tuple[str, ...]) -> None:
    """Move ``stage/<name>`` to ``folder/<name>`` for each name, the old ones aside first; all or nothing."""
    moved_old: list[tuple[Path, Path]] = []
    moved_new: list[Path] = []
    try:
        for name in names:
            if (folder / name).exists():
                old = stage / f"{name}.old"
                os.rename(folder / name, old)
                moved_old.append((old, folder / name))
        for name in names:
            os.rename(stage / name, folder / name)
            moved_new.append(folder / name)
    except BaseException:
        for p in moved_new:
            shutil.rmtree(p, ignore_errors=True)
        for old, orig in moved_old:
            os.rename(old, orig)
        raise
