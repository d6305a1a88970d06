"""A panicle folder of dataset format v1 (``docs/dataset.md``) and a dataset of them.

Layout (units metres, OpenCV camera convention)::

    <dataset>/
      panicles.csv             panicle_id, variety, gt_seed_count, gt_seed_weight_g (GT columns optional)
      <panicle_id>/
        calib.json             width, height, K_left, K_right, T_left_right (right camera in left frame;
                               K_right and T_left_right null for a monocular capture)
        poses.json             {"frames": [{"id": "000", "T_world_cam": 4x4}, ...]}
        left/000.png  right/000.png
        masks/000.png          optional, uint16 seed instance ids, 0 = background
        scores/000.json        optional, {"<instance id>": confidence in [0, 1]}
        object/000.png         optional (v1 extension), uint8 object mask, 0 = background
        gt/                    synthetic only: poses_true.json, seeds.csv, depth/000.npy

:func:`validate_panicle` lists every problem of a panicle folder, one line
each, naming the file; :func:`load_panicle` raises on the first and opens a
valid folder as a :class:`Panicle`, whose methods read its images, masks,
scores and ground truth on demand (with the readers of
:mod:`reconstruct.io.formats`).  :func:`load_dataset` opens a dataset folder
(``panicles.csv``, read by :func:`read_panicle_table`, or every sub-folder
with a ``poses.json``).

The object masks are a v1 extension: where a panicle has an ``object/``
folder, every frame has one (:meth:`Panicle.load_object`; None without the
folder).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from reconstruct.check import DatasetError, check_name, name_problem
from reconstruct.io.formats import (
    Calibration,
    Frame,
    monocular_problem,
    object_mask_problem,
    png_size,
    read_calib,
    read_csv_rows,
    read_gt_seeds,
    read_image,
    read_mask,
    read_npy,
    read_object_mask,
    read_poses,
    read_scores,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Panicle:
    """A validated panicle folder.  File contents are read on demand."""

    root: Path
    id: str
    calib: Calibration
    frames: tuple[Frame, ...]
    has_right: bool
    has_masks: bool
    has_scores: bool
    has_gt: bool
    has_objects: bool = False
    """Whether the panicle has object masks (``object/<id>.png``, one per frame)."""

    @property
    def frame_ids(self) -> list[str]:
        """Frame ids in ``poses.json`` order."""
        return [f.id for f in self.frames]

    @property
    def poses(self) -> np.ndarray:
        """(n, 4, 4) float64 camera-to-world poses, in frame order."""
        return np.stack([f.T_world_cam for f in self.frames])

    def left_path(self, fid: str) -> Path:
        """``left/<fid>.png``."""
        return self.root / "left" / f"{fid}.png"

    def right_path(self, fid: str) -> Path:
        """``right/<fid>.png``."""
        return self.root / "right" / f"{fid}.png"

    def mask_path(self, fid: str) -> Path:
        """``masks/<fid>.png`` (seed instance ids)."""
        return self.root / "masks" / f"{fid}.png"

    def object_path(self, fid: str) -> Path:
        """``object/<fid>.png`` (the object mask of the left image)."""
        return self.root / "object" / f"{fid}.png"

    def scores_path(self, fid: str) -> Path:
        """``scores/<fid>.json`` (instance confidences)."""
        return self.root / "scores" / f"{fid}.json"

    def depth_gt_path(self, fid: str) -> Path:
        """``gt/depth/<fid>.npy`` (ground-truth depth of the left image)."""
        return self.root / "gt" / "depth" / f"{fid}.npy"

    def load_left(self, fid: str) -> np.ndarray:
        """(h, w, 3) uint8 RGB left image."""
        return read_image(self.left_path(fid), expect=(self.calib.height, self.calib.width), color=True)

    def load_right(self, fid: str) -> np.ndarray:
        """(h, w, 3) uint8 RGB right image."""
        return read_image(self.right_path(fid), expect=(self.calib.height, self.calib.width), color=True)

    def load_mask(self, fid: str) -> np.ndarray:
        """(h, w) int64 seed instance ids (0 = background)."""
        return read_mask(self.mask_path(fid), expect=(self.calib.height, self.calib.width))

    def load_object(self, fid: str) -> np.ndarray | None:
        """(h, w) bool object mask of the left image (True = object), None when the panicle has none.

        What it bounds: the patch samplers of :mod:`metrics` take no patch centre outside it.
        """
        if not self.has_objects:
            return None
        return read_object_mask(self.object_path(fid), expect=(self.calib.height, self.calib.width))

    def load_scores(self, fid: str) -> dict[int, float]:
        """Instance id -> confidence; every instance scores 1.0 when no scores file exists."""
        path = self.scores_path(fid)
        if not path.exists():
            mask = self.load_mask(fid)
            return {int(i): 1.0 for i in np.unique(mask) if i != 0}
        return read_scores(path)

    def load_gt_poses(self) -> np.ndarray:
        """(n, 4, 4) true poses from ``gt/poses_true.json``, in this panicle's frame order."""
        frames = read_poses(self.root / "gt" / "poses_true.json")
        by_id = {f.id: f.T_world_cam for f in frames}
        missing = [fid for fid in self.frame_ids if fid not in by_id]
        if missing:
            raise DatasetError(f"{self.root / 'gt' / 'poses_true.json'}: no pose for frame {missing[0]}")
        return np.stack([by_id[fid] for fid in self.frame_ids])

    def load_gt_seeds(self) -> dict[str, np.ndarray]:
        """Columns of ``gt/seeds.csv`` as arrays (seed_id, x, y, z, radius, mass_mg, visible)."""
        return read_gt_seeds(self.root / "gt" / "seeds.csv")

    def load_gt_depth(self, fid: str) -> np.ndarray:
        """(h, w) float32 GT depth of the left image, metres, 0 = nothing."""
        path = self.depth_gt_path(fid)
        d = read_npy(path, "depth")
        if d.shape != (self.calib.height, self.calib.width):
            raise DatasetError(
                f"{path}: depth is {d.shape}, image is {(self.calib.height, self.calib.width)}"
            )
        return d


@dataclass(frozen=True)
class Dataset:
    """A dataset folder: its panicles and the ``panicles.csv`` table rows."""

    root: Path
    panicle_ids: tuple[str, ...]
    table: dict[str, dict[str, str]] = field(default_factory=dict)

    def panicle(self, pid: str, **kwargs) -> Panicle:
        """:func:`load_panicle` of panicle ``pid`` (``kwargs``: its options)."""
        return load_panicle(self.root / pid, **kwargs)


# ---------------------------------------------------------------- validation


def validate_panicle(path: Path, *, require_right: bool = True, name: str | None = None) -> list[str]:
    """Every problem with a panicle folder, one line each (empty list = valid).

    Checks: calib.json and poses.json parse and are well formed (K 3x3, rigid
    finite poses, non-zero baseline); every frame has a left image (and a right
    one when ``require_right``) whose PNG header matches calib's size; the
    number of images equals the number of poses; masks and score files, where
    present, match their image in size and parse; where an ``object/`` folder
    exists, every frame has an object mask, an 8-bit gray PNG of its image's size; the folder's
    name (or ``name``, the one it is about to get) is a safe id (:func:`reconstruct.check.name_problem`).
    """
    path = Path(path)
    problems: list[str] = []
    if not path.is_dir():
        return [f"{path}: panicle folder not found"]
    pid = _panicle_id(path) if name is None else name
    bad_name = name_problem(pid)
    if bad_name is not None:
        problems.append(f"{path}: the panicle folder's name {pid!r} {bad_name}")
    calib = frames = None
    try:
        calib = read_calib(path / "calib.json")
    except DatasetError as exc:
        problems.append(str(exc))
    try:
        frames = read_poses(path / "poses.json")
    except DatasetError as exc:
        problems.append(str(exc))
    if frames is None:
        return problems
    ids = [f.id for f in frames]
    poses = np.stack([f.T_world_cam for f in frames])
    if len(frames) > 1 and np.abs(poses - poses[0]).max() <= 1e-12:
        problems.append(
            f"{path / 'poses.json'}: all {len(frames)} poses are the same matrix; a capture needs "
            "the camera (or the panicle) to move between frames (were the poses written at all?)"
        )
    if require_right and calib is not None and calib.monocular:
        problems.insert(0, monocular_problem(path / "calib.json"))
        require_right = False
    for sub, required in (("left", True), ("right", require_right)):
        problems += _image_problems(path, sub, required, ids, calib)
    masks = path / "masks"
    if masks.is_dir():
        for fid in ids:
            m = masks / f"{fid}.png"
            if m.is_file():
                problems += _size_problems(m, calib, "mask is {}, its image is {}")
    problems += _object_problems(path, ids, calib)
    scores = path / "scores"
    if scores.is_dir():
        for fid in ids:
            s = scores / f"{fid}.json"
            if s.is_file():
                try:
                    read_scores(s)
                except DatasetError as exc:
                    problems.append(str(exc))
    return problems


def _image_problems(
    path: Path, sub: str, required: bool, ids: list[str], calib: Calibration | None
) -> list[str]:
    """Problems with the images ``path/sub/<id>.png``, one line each.

    A missing image (when ``required``), a file that is not a PNG or has another size than the
    calibration's, and a number of images other than one per pose.
    """
    folder = path / sub
    if not folder.is_dir():
        return [f"{folder}: folder not found ({sub} images are required)"] if required else []
    problems: list[str] = []
    for fid in ids:
        img = folder / f"{fid}.png"
        if not img.is_file():
            if required:
                problems.append(f"{img}: missing image for frame {fid} in poses.json")
            continue
        problems += _size_problems(img, calib, "image is {}, calib.json says {}")
    on_disk = sorted(p.stem for p in folder.glob("*.png"))
    if required and len(on_disk) != len(ids):
        problems.append(f"{folder}: {len(on_disk)} images but {path / 'poses.json'} has {len(ids)} poses")
    return problems


def _object_problems(path: Path, ids: list[str], calib: Calibration | None) -> list[str]:
    """Problems with the object masks ``path/object/<id>.png``, one line each (none without the folder).

    The folder is optional, but where it exists it must hold one mask per frame: a sampler bounded
    by the object on some frames and not on others would mix two kinds of patch in one score.
    """
    folder = path / "object"
    if not folder.exists():
        return []
    if not folder.is_dir():
        return [f"{folder}: not a folder (object masks go in object/<frame id>.png)"]
    expect = None if calib is None else (calib.height, calib.width)
    problems: list[str] = []
    for fid in ids:
        png = folder / f"{fid}.png"
        if not png.is_file():
            problems.append(
                f"{png}: missing object mask for frame {fid} in poses.json "
                "(where object/ exists every frame needs one; remove the folder to score without)"
            )
            continue
        problem = object_mask_problem(png, expect)
        if problem:
            problems.append(problem)
    return problems


def _size_problems(png: Path, calib: Calibration | None, text: str) -> list[str]:
    """The problem with a PNG's header: not a PNG, or a size other than the calibration's.

    ``text`` words the size mismatch, with ``{}`` for the PNG's and the calibration's ``WxH``.
    """
    try:
        hw = png_size(png)
    except DatasetError as exc:
        return [str(exc)]
    if calib is not None and hw != (calib.height, calib.width):
        return [f"{png}: " + text.format(f"{hw[1]}x{hw[0]}", f"{calib.width}x{calib.height}")]
    return []


_WARNED: set[str] = set()
"""``poses.json`` files already warned about in this process (a panicle is loaded by every unit)."""


def _warn_if_collinear(poses_path: Path, poses: np.ndarray) -> None:
    """Warn once when three or more camera centres lie on one line (second singular value of the
    centred centres under 1 % of the first): legitimate on a rail, but then the ring-based depth
    range and the registration's loop closures have little to work with; a sign of poses written
    wrong (one coordinate only) otherwise."""
    c = poses[:, :3, 3]
    if len(c) < 3 or str(poses_path) in _WARNED:
        return
    sv = np.linalg.svd(c - c.mean(axis=0), compute_uv=False)
    if sv[0] > 0 and sv[1] < 0.01 * sv[0]:
        _WARNED.add(str(poses_path))
        log.warning(
            "%s: the %d camera centres lie on a line; fine for a rail, but check the poses if the "
            "capture went around the panicle",
            poses_path,
            len(c),
        )


def _panicle_id(path: Path) -> str:
    """A panicle folder's id: its name, of the absolute path (so that ``.`` names the folder)."""
    return Path(os.path.abspath(path)).name


def load_panicle(path: Path, *, require_right: bool = True) -> Panicle:
    """Validate and open a panicle folder; raises :class:`DatasetError` (first problem)."""
    path = Path(path)
    problems = validate_panicle(path, require_right=require_right)
    if problems:
        extra = f" (and {len(problems) - 1} more problems)" if len(problems) > 1 else ""
        raise DatasetError(problems[0] + extra, problems)
    calib = read_calib(path / "calib.json")
    frames = read_poses(path / "poses.json")
    has_right = all((path / "right" / f"{f.id}.png").is_file() for f in frames)
    has_masks = all((path / "masks" / f"{f.id}.png").is_file() for f in frames)
    has_scores = all((path / "scores" / f"{f.id}.json").is_file() for f in frames)
    has_gt = (path / "gt" / "poses_true.json").is_file()
    has_objects = (path / "object").is_dir()  # validated: then every frame has one
    _warn_if_collinear(path / "poses.json", np.stack([f.T_world_cam for f in frames]))
    return Panicle(
        path, _panicle_id(path), calib, frames, has_right, has_masks, has_scores, has_gt, has_objects
    )


def read_panicle_table(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    """The header and the rows of a dataset's ``panicles.csv``.

    Parameters
    ----------
    path : Path
        The table; its header must have a ``panicle_id`` column (else :class:`DatasetError`).

    Returns
    -------
    fields : list of str
        The column names, in file order.
    rows : list of dict
        One ``{column: text}`` per row (``csv.DictReader``'s rows).
    """
    fields, rows = read_csv_rows(path)
    if "panicle_id" not in fields:
        raise DatasetError(f"{path}: expected a header with a 'panicle_id' column")
    return fields, rows


def load_dataset(root: Path) -> Dataset:
    """Open a dataset folder: ``panicles.csv`` when present, else every sub-folder with a poses.json."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: dataset folder not found")
    table_path = root / "panicles.csv"
    table: dict[str, dict[str, str]] = {}
    if table_path.is_file():
        _, rows = read_panicle_table(table_path)
        for n, row in enumerate(rows, start=2):
            pid = check_name(row["panicle_id"], what=f"panicle id (line {n})", where=str(table_path))
            if pid in table:
                raise DatasetError(f"{table_path}: panicle id {pid!r} appears twice (line {n})")
            table[pid] = row
        ids = tuple(table)
        for pid in ids:
            if not (root / pid).is_dir():
                raise DatasetError(f"{table_path}: panicle {pid} listed but {root / pid} does not exist")
    else:
        ids = tuple(
            sorted(
                check_name(p.name, what="panicle folder", where=str(root))
                for p in root.iterdir()
                if (p / "poses.json").is_file()
            )
        )
    if not ids:
        raise DatasetError(f"{root}: no panicles (no panicles.csv and no sub-folder with poses.json)")
    return Dataset(root, ids, table)
