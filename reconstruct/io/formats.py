"""Readers and writers of the files of dataset format v1 (``docs/dataset.md``).

One function per file kind: ``calib.json`` (:func:`read_calib`), poses files
(:func:`read_poses`, :func:`write_poses`), images and instance masks
(:func:`read_image`, :func:`read_mask`, with :func:`read_png_header` to check
a PNG without decoding it), the optional object masks (:func:`read_object_mask`,
checked from the header by :func:`object_mask_problem`), per-frame confidences
(:func:`read_scores`) and the ground-truth seeds (:func:`read_gt_seeds`).  Each validates what it reads
and raises :class:`~reconstruct.check.DatasetError` with one line naming the
file; :mod:`reconstruct.io.dataset` assembles them into a panicle.
"""

from __future__ import annotations

import csv
import io
import json
import math
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

from reconstruct.check import RIGID_TOL, DatasetError, check_name, rigidity_error
from reconstruct.io.files import write_json

FORMAT_VERSION = 1
"""Version of the dataset format these readers implement."""


@dataclass(frozen=True)
class Calibration:
    """Stereo rig calibration (``calib.json``), or a monocular camera's.

    Attributes
    ----------
    width, height : int, image size in pixels (both cameras).
    K_left, K_right : (3, 3) float64 camera matrices, pixels (``K_right`` None when monocular).
    T_left_right : (4, 4) float64, pose of the right camera in the left camera frame
        (for a rectified rig ``[[I, (b, 0, 0)], [0, 1]]`` with baseline b > 0 metres);
        None for a monocular capture (``"T_left_right": null``: scoring works, stereo does not).
    """

    width: int
    height: int
    K_left: np.ndarray
    K_right: np.ndarray | None
    T_left_right: np.ndarray | None

    @property
    def monocular(self) -> bool:
        """True for a single camera (no right camera, ``T_left_right`` None)."""
        return self.T_left_right is None

    @property
    def baseline(self) -> float:
        """Distance between the two camera centres, metres (0.0 when monocular)."""
        if self.T_left_right is None:
            return 0.0
        return float(np.linalg.norm(self.T_left_right[:3, 3]))

    def to_json(self) -> dict:
        """The ``calib.json`` object of this calibration (nested lists, ``null`` when monocular)."""
        return {
            "width": int(self.width),
            "height": int(self.height),
            "K_left": np.asarray(self.K_left).tolist(),
            "K_right": None if self.K_right is None else np.asarray(self.K_right).tolist(),
            "T_left_right": None if self.T_left_right is None else np.asarray(self.T_left_right).tolist(),
        }


def monocular_problem(calib_path: Path) -> str:
    """The one line saying that stereo reconstruction needs a stereo calibration."""
    return (
        f"{calib_path}: monocular calibration (T_left_right is null): "
        "stereo reconstruction needs a right camera; "
        "add right/<id>.png and the rig's K_right and T_left_right (metres), give per-frame depth maps with "
        "`panicle reconstruct --depth-dir DIR`, or score a cloud made elsewhere with "
        "`panicle score --cloud FILE --panicle DATASET/ID`"
    )


@dataclass(frozen=True)
class Frame:
    """One capture: frame id and the left camera's camera-to-world pose (4, 4)."""

    id: str
    T_world_cam: np.ndarray


# ---------------------------------------------------------------- readers


def read_json(path: Path) -> object:
    """Parse a JSON file; a missing or corrupt file is a :class:`DatasetError`."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: file not found")
    try:
        return json.loads(read_text_file(path))
    except (OSError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path}: corrupt JSON ({exc})") from None


def read_text_file(path: Path) -> str:
    """A text file's content, UTF-8 with or without a byte-order mark (spreadsheets write one); another
    encoding is a :class:`DatasetError` naming the file and the first bad byte."""
    data = Path(path).read_bytes()
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        guess = "UTF-16" if data[:2] in (b"\xff\xfe", b"\xfe\xff") else "not UTF-8"
        raise DatasetError(
            f"{path}: the file is {guess} (byte {exc.start} is 0x{data[exc.start]:02x}); save it as UTF-8"
        ) from None


def read_csv_rows(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    """The header and the rows of a CSV file (:func:`read_text_file`'s decoding; ``csv.DictReader``'s
    rows); a file the csv module cannot parse is a :class:`DatasetError`."""
    try:
        reader = csv.DictReader(io.StringIO(read_text_file(path), newline=""))
        return list(reader.fieldnames or []), list(reader)
    except csv.Error as exc:
        raise DatasetError(f"{path}: not a CSV table ({exc})") from None


def read_npy(path: Path, what: str, dtype: np.dtype | type | None = None) -> np.ndarray:
    """The array of a ``.npy`` file (pickled objects refused), optionally converted to ``dtype``.

    Parameters
    ----------
    path : Path
        The file.
    what : str
        What it holds, for the message: a file that cannot be read (or whose values do not
        convert to ``dtype``) is a :class:`DatasetError` ``"<path>: cannot read <what> (<reason>)"``.
    dtype : numpy dtype, optional
        The dtype to convert to (None: as stored).
    """
    try:
        arr = np.load(path, allow_pickle=False)
        return arr if dtype is None else arr.astype(dtype)
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{path}: cannot read {what} ({exc})") from None


def _matrix(value: object, shape: tuple[int, int], path: Path, what: str) -> np.ndarray:
    """``value`` as a finite float64 array of ``shape``; ``what`` names it in the error."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise DatasetError(f"{path}: {what} is not a numeric matrix") from None
    if arr.shape != shape:
        raise DatasetError(f"{path}: {what} must be {shape[0]}x{shape[1]}; got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise DatasetError(f"{path}: {what} contains NaN or inf")
    return arr


def read_calib(path: Path) -> Calibration:
    """Read and validate ``calib.json``.

    ``"T_left_right": null`` marks a monocular capture; ``K_right`` is then
    null or absent (and ignored), and the result has ``monocular`` True.
    """
    data = read_json(path)
    if not isinstance(data, dict):
        raise DatasetError(f"{path}: expected a JSON object")
    monocular = "T_left_right" in data and data["T_left_right"] is None
    for key in ("width", "height", "K_left", "K_right", "T_left_right"):
        if key not in data and not (monocular and key == "K_right"):
            raise DatasetError(f"{path}: missing key '{key}'")
    w, h = data["width"], data["height"]
    if not (isinstance(w, int) and isinstance(h, int) and w > 0 and h > 0) or isinstance(w, bool):
        raise DatasetError(f"{path}: width and height must be positive integers; got {w!r}, {h!r}")
    if w * h > MAX_IMAGE_PIXELS:
        raise DatasetError(f"{path}: {w}x{h} is more than the {MAX_IMAGE_PIXELS:.0e} pixels this suite reads")
    Kl = _matrix(data["K_left"], (3, 3), path, "K_left")
    if not monocular and data["K_right"] is None:
        raise DatasetError(
            f"{path}: K_right is null but T_left_right is not; a monocular capture has both null"
        )
    Kr = None if monocular else _matrix(data["K_right"], (3, 3), path, "K_right")
    for name, K in (("K_left", Kl), ("K_right", Kr)):
        if K is None:
            continue
        if K[0, 0] <= 0 or K[1, 1] <= 0 or np.any(K[2] != [0, 0, 1]) or K[1, 0] != 0 or K[2, 0] != 0:
            raise DatasetError(
                f"{path}: {name} is not a pinhole camera matrix [[fx,s,cx],[0,fy,cy],[0,0,1]] with fx, fy > 0"
            )
        if max(K[0, 0], K[1, 1]) > MAX_FOCAL_PX or np.abs(K[:2, 2]).max() > MAX_FOCAL_PX:
            raise DatasetError(
                f"{path}: {name} has a focal length or principal point beyond {MAX_FOCAL_PX:.0e} pixels "
                f"(fx {K[0, 0]:.3g}, fy {K[1, 1]:.3g}); K is in pixels"
            )
    if monocular:
        return Calibration(width=w, height=h, K_left=Kl, K_right=None, T_left_right=None)
    T = _matrix(data["T_left_right"], (4, 4), path, "T_left_right")
    if rigidity_error(T) > RIGID_TOL:
        raise DatasetError(f"{path}: T_left_right is not a rigid transform (rotation not orthonormal)")
    if np.linalg.norm(T[:3, 3]) <= 1e-6:
        raise DatasetError(
            f"{path}: T_left_right has a zero baseline; stereo depth needs two distinct cameras"
        )
    return Calibration(width=w, height=h, K_left=Kl, K_right=Kr, T_left_right=T)


def read_poses(path: Path) -> tuple[Frame, ...]:
    """Read and validate a poses file (``{"frames": [{"id", "T_world_cam"}, ...]}``)."""
    data = read_json(path)
    if not isinstance(data, dict) or not isinstance(data.get("frames"), list):
        raise DatasetError(f'{path}: expected {{"frames": [{{"id": ..., "T_world_cam": 4x4}}, ...]}}')
    frames: list[Frame] = []
    seen: set[str] = set()
    for n, item in enumerate(data["frames"]):
        if not isinstance(item, dict) or "id" not in item or "T_world_cam" not in item:
            raise DatasetError(f"{path}: frame #{n} needs 'id' and 'T_world_cam'")
        fid = check_name(str(item["id"]), what="frame id", where=str(path))
        if fid in seen:
            raise DatasetError(f"{path}: frame id {fid} appears twice")
        seen.add(fid)
        try:
            T = np.asarray(item["T_world_cam"], dtype=np.float64)
        except (TypeError, ValueError):
            raise DatasetError(f"{path}: frame {fid}: T_world_cam is not a numeric 4x4 matrix") from None
        if T.shape != (4, 4):
            raise DatasetError(f"{path}: frame {fid}: T_world_cam must be 4x4; got shape {T.shape}")
        if not np.all(np.isfinite(T)):
            raise DatasetError(f"{path}: frame {fid}: T_world_cam contains NaN or inf")
        err = rigidity_error(T)
        if err > RIGID_TOL:
            raise DatasetError(
                f"{path}: frame {fid}: T_world_cam is not rigid "
                f"(deviation {err:.2g} from a rotation + translation)"
            )
        frames.append(Frame(fid, T))
    if not frames:
        raise DatasetError(f"{path}: no frames")
    return tuple(frames)


def write_poses(path: Path, frame_ids: list[str], poses: np.ndarray, extra: dict | None = None) -> None:
    """Write a poses file (same schema as ``poses.json``), atomically."""
    obj: dict = {
        "frames": [
            {"id": fid, "T_world_cam": np.asarray(T, dtype=np.float64).tolist()}
            for fid, T in zip(frame_ids, poses)
        ]
    }
    if extra:
        obj.update(extra)
    write_json(path, obj)


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
"""The eight bytes every PNG file starts with."""


class PngHeader(NamedTuple):
    """The image header (``IHDR`` chunk) of a PNG file."""

    height: int
    """Image height, pixels."""
    width: int
    """Image width, pixels."""
    bit_depth: int | None
    """Bits per sample (8 or 16 here); None when the file ends before it (truncated)."""
    colour_type: int | None
    """0 gray, 2 RGB, 3 palette, 4 gray + alpha, 6 RGBA; None when the file ends before it."""


MAX_FOCAL_PX = 1e6
"""Largest focal length or principal-point coordinate accepted, pixels (a 500 mm lens on 1 um pixels
is 5e5 px): beyond it a calibration is in other units or corrupt, and the disparity range explodes."""
MAX_IMAGE_PIXELS = 100_000_000
"""Largest image decoded, pixels (a 100-megapixel frame takes 300 MB as RGB, a few GB through
stereo): a header claiming more is refused before any allocation."""


def read_png_header(path: Path) -> PngHeader | None:
    """The header of a PNG file without decoding the pixels; None for a file of another format.

    Raises :class:`DatasetError` when the file cannot be read.
    """
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(26)
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read ({exc.strerror})") from None
    if len(head) < 24 or head[:8] != PNG_SIGNATURE or head[12:16] != b"IHDR":
        return None
    w = int.from_bytes(head[16:20], "big")
    h = int.from_bytes(head[20:24], "big")
    depth, colour = (head[24], head[25]) if len(head) == 26 else (None, None)
    return PngHeader(h, w, depth, colour)


def png_size(path: Path) -> tuple[int, int]:
    """(height, width) from a PNG header without decoding the pixels.

    Raises :class:`DatasetError` for a file that is not a PNG.
    """
    path = Path(path)
    header = read_png_header(path)
    if header is None:
        raise DatasetError(f"{path}: not a PNG file (bad header)")
    if header.height * header.width > MAX_IMAGE_PIXELS or 0 in (header.height, header.width):
        raise DatasetError(
            f"{path}: the PNG header claims {header.width}x{header.height} pixels; this suite reads "
            f"images of 1 to {MAX_IMAGE_PIXELS:.0e} pixels (downscale the capture)"
        )
    return header.height, header.width


def png_problem(data: bytes) -> str | None:
    """Why the bytes of a PNG file are damaged, or None: every chunk's length and CRC-32 are checked
    and the stream must end with IEND.  This finds truncated and overwritten files before libpng
    does, so that no library line reaches stderr before the suite's own (a CRC pass costs a small
    part of a decode)."""
    pos = len(PNG_SIGNATURE)
    while pos + 12 <= len(data):
        n = int.from_bytes(data[pos : pos + 4], "big")
        kind = data[pos + 4 : pos + 8]
        end = pos + 12 + n
        if end > len(data):
            return f"truncated (chunk {kind.decode('latin-1')!r} runs past the end of the file)"
        if zlib.crc32(data[pos + 4 : pos + 8 + n]) != int.from_bytes(data[pos + 8 + n : end], "big"):
            return f"damaged (chunk {kind.decode('latin-1')!r} fails its CRC check)"
        if kind == b"IEND":
            return None
        pos = end
    return "truncated (no IEND chunk)"


def encoded_image_problem(data: bytes) -> str | None:
    """Why an encoded image file is damaged, or None: a PNG's chunks (:func:`png_problem`); a JPEG
    must end with its end-of-image marker (a truncated JPEG decodes, grey where the bytes stop, after
    a libjpeg warning on stderr).  Other formats are left to the decoder."""
    if data.startswith(PNG_SIGNATURE):
        return png_problem(data)
    if data.startswith(b"\xff\xd8") and b"\xff\xd9" not in data[-4096:]:
        return "truncated (the JPEG has no end-of-image marker)"
    return None


def _decode_png(path: Path, flags: int) -> np.ndarray:
    """Decode a PNG with OpenCV ``flags``; missing, non-PNG or undecodable: :class:`DatasetError`."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: file not found")
    png_size(path)  # header check first: a clear message for non-PNG files
    data = path.read_bytes()
    problem = png_problem(data)
    if problem is not None:
        raise DatasetError(f"{path}: corrupt PNG, {problem}")
    buf = np.frombuffer(data, dtype=np.uint8)
    img = cv2.imdecode(buf, flags)
    if img is None:
        raise DatasetError(f"{path}: corrupt PNG (cannot decode)")
    return img


def read_image(path: Path, *, expect: tuple[int, int] | None = None, color: bool = True) -> np.ndarray:
    """Read an 8-bit PNG as (h, w, 3) RGB uint8 (or (h, w) gray when ``color=False``).

    ``expect`` : (height, width) the image must have (a mismatch is a :class:`DatasetError`).
    """
    img = _decode_png(path, cv2.IMREAD_COLOR if color else cv2.IMREAD_GRAYSCALE)
    if color:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    if expect is not None and img.shape[:2] != tuple(expect):
        raise DatasetError(
            f"{path}: image is {img.shape[1]}x{img.shape[0]}, calib.json says {expect[1]}x{expect[0]}"
        )
    return img


def read_mask(path: Path, *, expect: tuple[int, int] | None = None) -> np.ndarray:
    """Read a seed-instance mask PNG (uint16 or uint8, single channel) as (h, w) int64.

    ``expect`` : (height, width) of its image (a mismatch is a :class:`DatasetError`).
    """
    img = _decode_png(path, cv2.IMREAD_UNCHANGED)
    if img.ndim != 2:
        raise DatasetError(
            f"{path}: a mask must be a single-channel PNG of instance ids; got {img.shape[2]} channels"
        )
    if expect is not None and img.shape != tuple(expect):
        raise DatasetError(
            f"{path}: mask is {img.shape[1]}x{img.shape[0]}, its image is {expect[1]}x{expect[0]}"
        )
    return img.astype(np.int64)


PNG_COLOUR_TYPES = {0: "gray", 2: "RGB", 3: "palette", 4: "gray + alpha", 6: "RGBA"}
"""The PNG colour types by their ``IHDR`` code, as messages name them."""

OBJECT_MASK_FORMAT = "an 8-bit single-channel (gray) PNG, 0 = background, nonzero = object"
"""What an object mask must be, as messages say it."""


def object_mask_problem(path: Path, expect: tuple[int, int] | None = None) -> str | None:
    """The problem of an object mask PNG read from its header alone (None: none found).

    Parameters
    ----------
    path : the ``object/<id>.png`` file.
    expect : (height, width) of its image, or None to skip the size check.

    Returns one line naming the file: not a PNG, a header cut short, a bit depth or colour type
    other than 8-bit gray, or another size than its image.  A body that does not decode is found
    when the mask is read (:func:`read_object_mask`), as for images.
    """
    path = Path(path)
    header = read_png_header(path)
    if header is None:
        return f"{path}: not a PNG file (bad header)"
    if header.bit_depth is None:
        return f"{path}: truncated PNG header"
    if header.bit_depth != 8 or header.colour_type != 0:
        kind = PNG_COLOUR_TYPES.get(header.colour_type, f"colour type {header.colour_type}")
        return (
            f"{path}: an object mask must be {OBJECT_MASK_FORMAT}; got {header.bit_depth}-bit {kind} "
            "(save it as 8-bit gray, e.g. PIL mode 'L')"
        )
    if expect is not None and (header.height, header.width) != tuple(expect):
        return f"{path}: object mask is {header.width}x{header.height}, its image is {expect[1]}x{expect[0]}"
    return None


def read_object_mask(path: Path, *, expect: tuple[int, int] | None = None) -> np.ndarray:
    """Read an object mask PNG (``object/<id>.png``) as (h, w) bool, True = object.

    The file must be an 8-bit single-channel PNG: 0 = background, any other value = object.
    ``expect`` : (height, width) of its image (a mismatch is a :class:`DatasetError`).
    A missing, non-PNG, undecodable, 16-bit or multi-channel file is a :class:`DatasetError`
    naming the file.
    """
    img = _decode_png(path, cv2.IMREAD_UNCHANGED)
    if img.ndim != 2 or img.dtype != np.uint8:
        got = f"{img.shape[2]} channels" if img.ndim == 3 else f"{img.dtype.itemsize * 8}-bit values"
        raise DatasetError(f"{path}: an object mask must be {OBJECT_MASK_FORMAT}; got {got}")
    if expect is not None and img.shape != tuple(expect):
        raise DatasetError(
            f"{path}: object mask is {img.shape[1]}x{img.shape[0]}, its image is {expect[1]}x{expect[0]}"
        )
    return img != 0


def read_scores(path: Path) -> dict[int, float]:
    """Read ``scores/<frame>.json``: instance id -> confidence in [0, 1]."""
    data = read_json(path)
    if not isinstance(data, dict):
        raise DatasetError(f'{path}: expected {{"<instance id>": confidence}}')
    out: dict[int, float] = {}
    for k, v in data.items():
        try:
            key, val = int(k), float(v)
        except (TypeError, ValueError):
            raise DatasetError(f"{path}: entry {k!r}: {v!r} is not 'instance id': confidence") from None
        if not (0.0 <= val <= 1.0) or math.isnan(val):
            raise DatasetError(f"{path}: instance {k}: confidence {v!r} is outside [0, 1]")
        out[key] = val
    return out


SEED_COLUMNS = ("seed_id", "x", "y", "z", "radius", "mass_mg", "visible")
"""Columns of ``gt/seeds.csv`` (metres; ``visible`` 0/1)."""


def xyz_columns(rows: list[dict[str, str]]) -> np.ndarray:
    """(k, 3) float64 points from the ``x``, ``y``, ``z`` columns of CSV rows (``csv.DictReader``'s).

    A missing column raises KeyError, a value that is not a number ValueError (TypeError for a short
    row): the readers turn them into a :class:`DatasetError` naming the file.
    """
    xyz = [[float(r["x"]), float(r["y"]), float(r["z"])] for r in rows]
    return np.array(xyz, dtype=np.float64).reshape(-1, 3)


def read_gt_seeds(path: Path) -> dict[str, np.ndarray]:
    """Read ``gt/seeds.csv`` into column arrays.

    Returns ``seed_id`` (k,) int64, ``xyz`` (k, 3) float64 metres, ``radius`` (k,) float64
    metres, ``mass_mg`` (k,) float64 and ``visible`` (k,) bool.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: file not found")
    fields, rows = read_csv_rows(path)
    if any(c not in fields for c in SEED_COLUMNS):
        raise DatasetError(f"{path}: expected columns {','.join(SEED_COLUMNS)}")
    try:
        return {
            "seed_id": np.array([int(r["seed_id"]) for r in rows], dtype=np.int64),
            "xyz": xyz_columns(rows),
            "radius": np.array([float(r["radius"]) for r in rows], dtype=np.float64),
            "mass_mg": np.array([float(r["mass_mg"]) for r in rows], dtype=np.float64),
            "visible": np.array([int(r["visible"]) for r in rows], dtype=bool),
        }
    except (TypeError, ValueError) as exc:
        raise DatasetError(f"{path}: bad value ({exc})") from None
