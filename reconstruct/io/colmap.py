"""TODO: module docstring."""

from __future__ import annotations

import contextlib
import csv
import io
import logging
import math
import os
import shutil
import struct
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from reconstruct.check import DatasetError
from reconstruct.io.dataset import validate_panicle
from reconstruct.io.files import write_json, write_png, write_text
from reconstruct.io.formats import Calibration, read_calib, write_poses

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
