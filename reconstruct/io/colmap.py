"""Import a COLMAP reconstruction as a panicle folder (``panicle import colmap``).

:func:`import_colmap` turns an undistorted sparse model (read by
:mod:`reconstruct.io.colmap_model`) and its images into a panicle folder of
dataset format v1: ``left/<id>.png`` (and ``right/`` with a stereo rig),
``calib.json`` and ``poses.json``.  The folder is built in a staging folder
and renamed into place only once it validates
(:func:`~reconstruct.io.files.staged_folder`), so a failed import leaves
nothing behind.  See ``docs/bring-your-own-data.md``; scoring does not depend
on the model's unit, stereo reconstruction does (``scale``).
"""

from __future__ import annotations

import csv
import io
import logging
import math
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from reconstruct.check import DatasetError, check_inside, check_name
from reconstruct.io.cloud import tracks_from_pairs, write_ply
from reconstruct.io.colmap_model import (
    ColmapCamera,
    ColmapImage,
    ColmapModel,
    colmap_T_world_cam,
    read_colmap_model,
)
from reconstruct.io.dataset import read_panicle_table, validate_panicle
from reconstruct.io.files import progress_bar, staged_folder, write_json, write_png, write_text
from reconstruct.io.formats import (
    Calibration,
    encoded_image_problem,
    read_calib,
    read_png_header,
    write_poses,
)
from reconstruct.io.undistort import Undistortion, undistortion

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")
"""Suffixes counted as images when reporting the files a model does not register."""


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
    camera_model: str = "PINHOLE"
    """The model's COLMAP camera model; anything but a pinhole one was undistorted."""
    masks: bool = False
    """True when object masks were written (``object/<id>.png``)."""
    points: int | None = None
    """Points written to ``colmap_points.ply`` (None: not asked for)."""


POINTS_FILE = "colmap_points.ply"
"""The model's 3D points with their tracks, written into the panicle folder with ``points=True``."""


def import_colmap(
    model_dir: Path | str,
    images_dir: Path | str,
    out: Path | str,
    *,
    scale: float = 1.0,
    rig: Path | str | None = None,
    right_dir: Path | str | None = None,
    masks_dir: Path | str | None = None,
    field_of_view: str = "full",
    points: bool = False,
    progress_factory: Callable[[int], object] | None = None,
) -> ColmapImport:
    """Write the panicle folder ``out`` (``DATASET/ID``) from a COLMAP sparse model.

    Frame ids are the image names' stems, sorted by name.  With a pinhole camera
    (``SIMPLE_PINHOLE``, ``PINHOLE``) ``left/<id>.png`` is the image copied (PNG) or converted
    (anything else, via OpenCV); with a distorted one (``SIMPLE_RADIAL``, ``RADIAL``, ``OPENCV``,
    ``FULL_OPENCV``) it is the image undistorted to the pinhole camera written to ``calib.json``
    (:mod:`reconstruct.io.undistort`).  Everything is read and checked before the folder is
    staged, and the folder appears whole or not at all.

    Parameters
    ----------
    model_dir : Path or str
        A COLMAP sparse model folder (binary or text, read with pycolmap); every registered image
        shares one camera (or cameras with identical parameters).
    images_dir : Path or str
        The images the model was made from (COLMAP's ``--image_path``): image ``NAME`` of the
        model is ``images_dir/NAME``.
    out : Path or str
        The panicle folder to create (it must not exist).
    scale : float
        Metres per model unit; multiplies the camera centres (default 1: the model is metric).
    rig : Path or str, optional
        A stereo ``calib.json`` (metres) of the rig whose left camera the model registered: its
        K_left, K_right and T_left_right are used (pinhole models only).  None: a monocular
        calibration (``T_left_right`` null).
    right_dir : Path or str, optional
        With ``rig``: the right images, named like the left ones (same file name).
    masks_dir : Path or str, optional
        Object masks of the images (nonzero = object), one per registered image, named
        ``<stem>.png``, ``NAME.png`` (COLMAP's convention) or ``NAME``; written, undistorted like
        the images (nearest neighbour), as ``object/<id>.png`` (uint8, 0 or 255).
    field_of_view : str
        ``full`` (default: every photo pixel kept, black borders) or ``crop`` (only pixels with
        photo content) for a distorted camera (:data:`reconstruct.io.undistort.FIELDS_OF_VIEW`).
    points : bool
        Also write the model's 3D points as ``colmap_points.ply`` (metres: times ``scale``) with
        their colours and tracks: each point's ``track`` rows name the frames that observed it,
        so that leave-one-view-out leaves it out of every one of them
        (:class:`reconstruct.io.cloud.Tracks`).  Points seen by no registered image are dropped.
    progress_factory : callable, optional
        ``f(total)`` returning a progress bar (``update(1)`` per image, ``close()``).

    Returns
    -------
    ColmapImport
        The folder, its frame ids and calibration, the unregistered images skipped, whether the
        panicle was added to the dataset's ``panicles.csv``, the camera model, whether object
        masks were written, and how many points.
    """
    model_dir, images_dir, out = Path(model_dir), Path(images_dir), Path(out)
    _check_arguments(scale, rig, right_dir)
    plan = _plan_import(model_dir, images_dir, scale, rig, right_dir, masks_dir, field_of_view)
    with staged_folder(out, action="import") as tmp, progress_bar(progress_factory, plan.steps) as bar:
        for sub, srcs, what in (("left", plan.left, plan.left_what), ("right", plan.right, plan.right_what)):
            _copy_images(tmp / sub, plan.ids, srcs, plan.undistort, what, bar)
        _write_masks(tmp / "object", plan.ids, plan.masks, plan.undistort, plan.left_what, bar)
        _write_metadata(tmp, out, plan.calib, plan.ids, plan.poses, plan.source)
        n_points = _write_points(tmp / POINTS_FILE, plan.model, plan.scale) if points else None
    added = _register_or_remove(out)
    return ColmapImport(
        out, tuple(plan.ids), plan.calib, plan.skipped, added, plan.camera.model, bool(plan.masks), n_points
    )


# ------------------------------------------------------------------ steps of the import


@dataclass(frozen=True)
class _ImportPlan:
    """What :func:`import_colmap` writes, read and checked before anything is written."""

    ids: list[str]
    """Frame ids (the image names' stems), sorted by image name."""
    left: list[Path]
    """The image file of each frame."""
    right: list[Path]
    """The right image file of each frame (empty for a monocular import)."""
    masks: list[Path]
    """The object mask file of each frame (empty without ``--masks``)."""
    camera: ColmapCamera
    """The model's (shared) camera."""
    undistort: Undistortion
    """How the images are resampled to the pinhole camera of ``calib`` (not at all for pinhole models)."""
    calib: Calibration
    """The panicle's ``calib.json``."""
    poses: np.ndarray
    """(n, 4, 4) float64 camera-to-world poses, metres."""
    source: dict
    """``poses.json``'s ``source``: the model and images folders, the scale and the camera."""
    skipped: int
    """Image files of the images folder that the model does not register."""
    left_what: str
    """The file whose image size the left images must have (for the messages)."""
    right_what: str
    """Likewise for the right images (the rig's ``calib.json``)."""
    model: ColmapModel
    """The model read (its points and image ids)."""
    scale: float
    """Metres per model unit."""

    @property
    def size(self) -> tuple[int, int]:
        """(height, width) of every image."""
        return self.undistort.size

    @property
    def steps(self) -> int:
        """Progress steps of the import: one per image or mask written."""
        return len(self.ids) * (2 if self.right else 1) + len(self.masks)


def _plan_import(
    model_dir: Path,
    images_dir: Path,
    scale: float,
    rig: Path | str | None,
    right_dir: Path | str | None,
    masks_dir: Path | str | None,
    field_of_view: str,
) -> _ImportPlan:
    """Read the model, its images and the calibration, and check them (:class:`_ImportPlan`)."""
    model = read_colmap_model(model_dir)
    cams_file = _cameras_file(model_dir)
    camera = _shared_camera(model, cams_file)
    und = undistortion(camera, cams_file, field_of_view=field_of_view)
    if not images_dir.is_dir():
        raise DatasetError(f"{images_dir}: images folder not found")
    images = list(model.images)
    ids = _frame_ids(model, images)
    sources = [_model_image(images_dir, im, model) for im in images]
    if rig is not None and und.resamples:
        raise DatasetError(
            f"{cams_file}: a stereo import (--rig) needs an undistorted model (PINHOLE or SIMPLE_PINHOLE); "
            f"camera {camera.camera_id} is {camera.model}"
        )
    calib, rights = _calibration(rig, right_dir, images, und.K, und.size, cams_file)
    masks = [] if masks_dir is None else _mask_files(Path(masks_dir), images)
    skipped = _unregistered_images(images_dir, sources)
    poses = np.stack([colmap_T_world_cam(im, scale) for im in images])
    source = {
        "colmap_model": str(model_dir.resolve()),
        "images": str(images_dir.resolve()),
        "scale_m_per_unit": scale,
        "camera_model": camera.model,
        "camera_params": list(camera.params),
        "undistorted": und.resamples,
        "field_of_view": field_of_view if und.resamples else None,
    }
    return _ImportPlan(
        ids,
        sources,
        rights,
        masks,
        camera,
        und,
        calib,
        poses,
        source,
        skipped,
        str(cams_file),
        str(rig),
        model,
        scale,
    )


def _cameras_file(model_dir: Path) -> Path:
    """The model's cameras file (``cameras.bin`` or ``cameras.txt``), named in messages."""
    binary = model_dir / "cameras.bin"
    return binary if binary.is_file() else model_dir / "cameras.txt"


def _check_arguments(scale: float, rig: Path | str | None, right_dir: Path | str | None) -> None:
    """Refuse a non-positive scale and a rig without right images (or the reverse)."""
    if not (scale > 0 and math.isfinite(scale)):
        raise DatasetError(f"--scale must be a positive number of metres per model unit; got {scale!r}")
    if (rig is None) != (right_dir is None):
        raise DatasetError(
            "a stereo import needs both --rig CALIB.json and --right-images DIR (or neither, for monocular)"
        )


def _shared_camera(model: ColmapModel, cams_file: Path) -> ColmapCamera:
    """The one camera every registered image uses.

    Several COLMAP cameras are accepted when model, size and parameters agree (to 1e-9);
    a panicle has one camera matrix.
    """
    used = sorted({im.camera_id for im in model.images})
    missing = [cid for cid in used if cid not in model.cameras]
    if missing:
        raise DatasetError(f"{cams_file}: camera {missing[0]} used by the images is not defined")
    cams = [model.cameras[cid] for cid in used]
    c0 = cams[0]
    for c in cams[1:]:
        same = (c.model, c.width, c.height) == (c0.model, c0.width, c0.height) and np.allclose(
            c.params, c0.params, rtol=1e-9, atol=1e-9
        )
        if not same:
            raise DatasetError(
                f"{cams_file}: the images use {len(used)} cameras that differ "
                f"(camera {c0.camera_id}: {c0.model} {c0.width}x{c0.height}, "
                f"camera {c.camera_id}: {c.model} {c.width}x{c.height}); "
                "a panicle has one camera matrix: run COLMAP with one shared camera "
                "(feature_extractor --ImageReader.single_camera 1) or import each camera's images separately"
            )
    return c0


def _frame_ids(model: ColmapModel, images: list[ColmapImage]) -> list[str]:
    """The frame id (file stem) of each image; two images with one stem are refused."""
    ids = [
        check_name(Path(im.name).stem, what=f"frame id of image {im.name!r}", where=str(model.source))
        for im in images
    ]
    seen: dict[str, str] = {}
    for im, fid in zip(images, ids):
        if fid in seen:
            raise DatasetError(
                f"{model.source}: images {seen[fid]} and {im.name} give the same frame id {fid!r}; "
                "file stems must be unique"
            )
        seen[fid] = im.name
    return ids


def _model_image(images_dir: Path, image: ColmapImage, model: ColmapModel) -> Path:
    """The file of a registered image, ``images_dir/NAME``."""
    src = check_inside(images_dir / image.name, images_dir, what=f"image {image.name!r} of {model.source}")
    if not src.is_file():
        raise DatasetError(f"{src}: image {image.name} of {model.source} not found in {images_dir}")
    return src


def _calibration(
    rig: Path | str | None,
    right_dir: Path | str | None,
    images: list[ColmapImage],
    K: np.ndarray,
    size: tuple[int, int],
    cams_file: Path,
) -> tuple[Calibration, list[Path]]:
    """``(calibration, right image files)``: the rig's and its right images, or monocular and none.

    The rig must be stereo, of the model's image size, and its K_left should be
    the model's camera matrix (a warning otherwise: the rig's is used).
    """
    height, width = size
    if rig is None:
        return Calibration(width=width, height=height, K_left=K, K_right=None, T_left_right=None), []
    calib = read_calib(Path(rig))
    if calib.monocular:
        raise DatasetError(
            f"{rig}: --rig needs a stereo calibration (K_right and T_left_right); this one is monocular"
        )
    if (calib.height, calib.width) != (height, width):
        raise DatasetError(
            f"{rig}: rig images are {calib.width}x{calib.height}, {cams_file} says {width}x{height}"
        )
    if not np.allclose(calib.K_left, K, rtol=0.02, atol=2.0):
        log.warning(
            "%s: K_left differs from the COLMAP camera's (%s vs %s); using the rig's",
            rig,
            np.round(calib.K_left, 2).tolist(),
            np.round(K, 2).tolist(),
        )
    return calib, _right_images(Path(right_dir), images)  # type: ignore[arg-type]


def _right_images(right_dir: Path, images: list[ColmapImage]) -> list[Path]:
    """The right image of each registered (left) image: the same file name in ``right_dir``."""
    if not right_dir.is_dir():
        raise DatasetError(f"{right_dir}: right images folder not found")
    rights = []
    for im in images:
        src = right_dir / Path(im.name).name
        if not src.is_file():
            raise DatasetError(
                f"{src}: no right image for {im.name} (right images are named like the left ones)"
            )
        rights.append(src)
    return rights


def _unregistered_images(images_dir: Path, sources: list[Path]) -> int:
    """How many image files of ``images_dir`` the model does not register."""
    registered = {s.resolve() for s in sources}
    return sum(
        1
        for p in images_dir.iterdir()
        if p.suffix.lower() in IMAGE_SUFFIXES and p.resolve() not in registered
    )


def _copy_images(
    folder: Path, ids: list[str], sources: list[Path], und: Undistortion, what: str, bar
) -> None:
    """``folder/<id>.png`` from each source image (:func:`_copy_image`), one progress step each.

    No sources (a monocular import's right images): no folder.
    """
    if not sources:
        return
    folder.mkdir()
    for fid, src in zip(ids, sources):
        _copy_image(src, folder / f"{fid}.png", und, what)
        bar.update(1)


def _copy_image(src: Path, dst: Path, und: Undistortion, what: str) -> None:
    """Copy an 8-bit gray/RGB PNG as it is when nothing is resampled; otherwise decode it (JPEG, ...),
    undistort it (:meth:`Undistortion.image`) and write an 8-bit RGB PNG.

    The image must be ``und.size`` (height, width); a mismatch is an error naming ``what``.
    """
    size = und.size
    info = read_png_header(src)
    data = src.read_bytes()
    problem = encoded_image_problem(data)
    if problem is not None:
        raise DatasetError(f"{src}: corrupt image, {problem}")
    if not und.resamples and info is not None and info.bit_depth == 8 and info.colour_type in (0, 2):
        if (info.height, info.width) != size:
            raise DatasetError(f"{src}: image is {info.width}x{info.height}, {what} says {size[1]}x{size[0]}")
        shutil.copyfile(src, dst)
        return
    img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise DatasetError(f"{src}: cannot decode the image (corrupt, or a format OpenCV cannot read)")
    if img.shape[:2] != size:
        raise DatasetError(f"{src}: image is {img.shape[1]}x{img.shape[0]}, {what} says {size[1]}x{size[0]}")
    write_png(dst, und.image(cv2.cvtColor(img, cv2.COLOR_BGR2RGB)))


def _mask_files(masks_dir: Path, images: list[ColmapImage]) -> list[Path]:
    """The object mask file of each registered image: ``<stem>.png``, ``NAME.png`` or ``NAME`` in a folder."""
    if not masks_dir.is_dir():
        raise DatasetError(f"{masks_dir}: masks folder not found")
    files = []
    for im in images:
        name = Path(im.name)
        candidates = [masks_dir / name.with_suffix(".png"), masks_dir / f"{name}.png", masks_dir / name]
        check_inside(candidates[2], masks_dir, what=f"object mask of image {im.name!r}")
        found = next((c for c in candidates if c.is_file()), None)
        if found is None:
            raise DatasetError(
                f"{candidates[0]}: no object mask for image {im.name} "
                f"(looked for {', '.join(c.name for c in candidates)} in {masks_dir})"
            )
        files.append(found)
    return files


def _write_masks(
    folder: Path, ids: list[str], sources: list[Path], und: Undistortion, what: str, bar
) -> None:
    """``folder/<id>.png`` (uint8, 255 = object) from each mask file, undistorted like the images.

    A mask that does not decode as an 8- or 16-bit image, or is not the images' size, is refused.
    """
    if not sources:
        return
    folder.mkdir()
    h, w = und.size
    for fid, src in zip(ids, sources):
        m = cv2.imdecode(np.frombuffer(src.read_bytes(), dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        if m is None:
            raise DatasetError(f"{src}: cannot decode the mask (corrupt, or a format OpenCV cannot read)")
        if m.shape[:2] != (h, w):
            raise DatasetError(f"{src}: mask is {m.shape[1]}x{m.shape[0]}, {what} says {w}x{h}")
        obj = (m.reshape(h, w, -1).max(axis=2) > 0).astype(np.uint8) * 255
        write_png(folder / f"{fid}.png", und.mask(obj))
        bar.update(1)


def _write_points(path: Path, model: ColmapModel, scale: float) -> int:
    """The model's points seen by a registered image, with their tracks as frame indices; how many."""
    frame_of = {im.image_id: k for k, im in enumerate(model.images)}  # images are in frame order
    pts = model.points
    counts = np.diff(pts.track_offsets)
    point = np.repeat(np.arange(counts.size), counts)
    known = np.array([i in frame_of for i in pts.track_image_ids.tolist()], dtype=bool)
    frames = np.array([frame_of.get(i, -1) for i in pts.track_image_ids.tolist()], dtype=np.int64)
    seen = np.zeros(counts.size, bool)
    seen[point[known]] = True
    new_index = np.cumsum(seen) - 1
    tracks = tracks_from_pairs(new_index[point[known]], frames[known], int(seen.sum()), where=str(path))
    write_ply(path, pts.xyz[seen] * scale, pts.rgb[seen], tracks=tracks, mode=0o644)
    return int(seen.sum())


def _write_metadata(
    tmp: Path, out: Path, calib: Calibration, ids: list[str], poses: np.ndarray, source: dict
) -> None:
    """``calib.json`` and ``poses.json`` (with ``source``) of the folder staged in ``tmp``; then validate it.

    A problem is reported with ``out``, the folder's final name, in place of ``tmp``.
    """
    write_json(tmp / "calib.json", calib.to_json())
    write_poses(tmp / "poses.json", ids, poses, extra={"source": source})
    problems = validate_panicle(tmp, require_right=not calib.monocular, name=Path(os.path.abspath(out)).name)
    if problems:
        raise DatasetError(problems[0].replace(str(tmp), str(out)))


def _register_or_remove(out: Path) -> bool:
    """:func:`_register_in_table` of the imported folder ``out``; on any error ``out`` is removed again.

    So a failed import leaves nothing behind, even once the folder is in place.
    """
    try:
        return _register_in_table(out.parent, out.name)
    except BaseException:
        shutil.rmtree(out, ignore_errors=True)
        raise


def _register_in_table(dataset: Path, pid: str) -> bool:
    """Append ``pid`` to ``dataset/panicles.csv`` when that table exists and lacks it; True when appended."""
    table = dataset / "panicles.csv"
    if not table.is_file():
        return False
    fields, rows = read_panicle_table(table)
    if any(r.get("panicle_id") == pid for r in rows):
        return False
    rows.append({f: (pid if f == "panicle_id" else "") for f in fields})
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    write_text(table, buf.getvalue())
    return True
