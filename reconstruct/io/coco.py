"""Import COCO instance annotations as a panicle's seed masks (``panicle import coco``).

:func:`import_coco` writes ``masks/<id>.png`` (uint16 instance ids) and
``scores/<id>.json`` (confidences) of an existing panicle folder from a COCO
instances file, matching COCO images to frames by file-name stem.  Polygons
are rasterised with pycocotools, as the COCO API does, into run lengths (RLE);
each annotation's runs are then painted into its frame's mask, so that only
its own pixels are written.  Both folders are replaced together or not at all
(:func:`~reconstruct.io.files.staged_subfolders`).
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pycocotools import mask as mask_utils

from reconstruct.check import DatasetError
from reconstruct.io.dataset import Panicle, load_panicle
from reconstruct.io.files import progress_bar, staged_subfolders, write_json, write_png
from reconstruct.io.formats import read_json

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CocoImport:
    """What :func:`import_coco` wrote."""

    folder: Path
    category: str
    n_instances: int
    frames_without_annotations: tuple[str, ...]
    skipped_crowd: int
    """``iscrowd`` annotations (groups, not single seeds): not imported."""
    from_boxes: int
    """Box-only annotations imported as the ellipse inscribed in their box (``boxes_as_ellipses``)."""


def _choose_category(path: Path, categories: list, wanted: str | None) -> tuple[int, str]:
    """``(id, name)`` of the seed category: ``wanted`` by name, then by id; the only one when None."""
    cats = []
    for c in categories:
        if not isinstance(c, dict) or "id" not in c:
            raise DatasetError(f"{path}: every entry of 'categories' needs an 'id' (and a 'name')")
        cats.append((c["id"], str(c.get("name", c["id"]))))
    listing = ", ".join(f"{name} ({cid})" for cid, name in cats) or "none"
    if wanted is None:
        if len(cats) != 1:
            raise DatasetError(
                f"{path}: {len(cats)} categories ({listing}); "
                "choose the seed category with --category NAME_OR_ID"
            )
        return cats[0]
    by_name = [c for c in cats if c[1] == wanted]
    if by_name:
        return by_name[0]
    by_id = [c for c in cats if str(c[0]) == wanted]
    if by_id:
        return by_id[0]
    raise DatasetError(f"{path}: no category {wanted!r} (have {listing})")


POLYGON_REACH = 4
"""Polygon coordinates may lie this many image sizes (the larger side) from the origin: outlines that
leave the frame are clipped, coordinates far beyond it are errors."""


def _pycocotools(fn: Callable, *args):
    """``fn(*args)`` of pycocotools, without its numpy-2 deprecation warning.

    pycocotools 2.0.x under numpy 2 warns "__array__ implementation doesn't accept a copy keyword".
    """
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"__array__ implementation", category=DeprecationWarning)
        return fn(*args)


def _string_counts(counts: bytes, where: str) -> np.ndarray:
    """Run lengths (int64) of a compressed COCO RLE string, decoded as pycocotools' ``rleFrString`` does.

    Each run length is written in characters ``'0'``..``'o'`` of 5 bits each, least significant
    first, bit 0x20 meaning "more follow" and bit 0x10 of the last the sign; from the fourth on, a
    run is stored as its difference to the run two before.
    """
    c = np.frombuffer(counts, dtype=np.uint8).astype(np.int64) - 48
    if c.size == 0:
        return c
    if c.min() < 0 or c.max() > 63:
        raise DatasetError(f"{where}: compressed RLE counts hold characters outside COCO's '0'..'o'")
    last = (c & 0x20) == 0
    if not last[-1]:
        raise DatasetError(f"{where}: compressed RLE counts end in the middle of a run length")
    ends = np.flatnonzero(last)
    starts = np.concatenate([[0], ends[:-1] + 1])
    digit = np.arange(c.size) - np.repeat(starts, ends - starts + 1)
    if digit.max() >= 12:
        raise DatasetError(f"{where}: compressed RLE counts hold a run length of more than 60 bits")
    values = np.add.reduceat((c & 0x1F) << (5 * digit), starts)
    negative = (c[ends] & 0x10) != 0
    values[negative] -= 1 << (5 * (digit[ends][negative] + 1))
    values[1::2] = np.cumsum(values[1::2])
    values[2::2] = np.cumsum(values[2::2])
    return values


def _segmentation_counts(seg, h: int, w: int, where: str) -> np.ndarray:
    """:func:`_counts` of a segmentation; what cannot be decoded is refused in one line."""
    try:
        return _counts(seg, h, w, where)
    except DatasetError:
        raise
    except (TypeError, ValueError, UnicodeEncodeError, OverflowError) as exc:
        raise DatasetError(f"{where}: cannot decode the segmentation ({exc})") from None


def _counts(seg, h: int, w: int, where: str) -> np.ndarray:
    """Run lengths (int64) of a COCO segmentation over the column-major (h, w) frame, background first.

    Polygons are rasterised by pycocotools (``frPyObjects`` + ``merge``, as the COCO API's
    ``annToRLE``), whose cost grows with the outline, not the frame; RLEs are read as they are.
    The runs add up to ``h * w``.
    """
    if isinstance(seg, list):
        polys = [list(map(float, p)) for p in seg]
        if not polys or any(len(p) < 6 or len(p) % 2 for p in polys):
            raise DatasetError(f"{where}: a polygon needs at least 3 (x, y) points")
        flat = np.array([v for p in polys for v in p], dtype=np.float64)
        reach = POLYGON_REACH * max(h, w)
        if not np.isfinite(flat).all() or np.abs(flat).max() > reach:
            # pycocotools rasterises the outline at 5x: a coordinate of 1e12 is a crash inside it
            raise DatasetError(
                f"{where}: polygon coordinates must be finite and within {reach:g} px of the image "
                f"({w}x{h}); got {flat[~np.isfinite(flat) | (np.abs(flat) > reach)][0]:g}"
            )
        rle = _pycocotools(mask_utils.merge, _pycocotools(mask_utils.frPyObjects, polys, h, w))
        counts = _string_counts(rle["counts"], where)
    elif isinstance(seg, dict) and "counts" in seg and "size" in seg:
        if [int(v) for v in seg["size"]] != [h, w]:
            raise DatasetError(
                f"{where}: RLE size {seg['size']} differs from the image size [{h}, {w}] (height, width)"
            )
        if isinstance(seg["counts"], list):
            counts = np.array([int(c) for c in seg["counts"]], dtype=np.int64)
            if counts.sum() != h * w:
                raise DatasetError(f"{where}: uncompressed RLE counts do not sum to {h}x{w} pixels")
        else:
            raw = seg["counts"]
            counts = _string_counts(raw.encode("ascii") if isinstance(raw, str) else bytes(raw), where)
            if counts.sum() != h * w:
                raise DatasetError(f"{where}: compressed RLE counts do not sum to {h}x{w} pixels")
    else:
        raise DatasetError(f"{where}: segmentation must be a polygon list or an RLE {{'size', 'counts'}}")
    if counts.size and counts.min() < 0:
        raise DatasetError(f"{where}: RLE counts must not be negative")
    return counts


def _paint_runs(mask: np.ndarray, counts: np.ndarray, value: int) -> None:
    """Set the foreground runs of ``counts`` (every second run, the first being background) in ``mask``.

    ``mask`` is the frame's (h, w) mask; the runs go down its columns, left to right (COCO's
    column-major order), and each is written as one slice per column it covers, so the work grows
    with the runs and the pixels they cover, not with the frame.
    """
    h = mask.shape[0]
    bounds = np.cumsum(counts)
    for a, b in zip(bounds[0::2].tolist(), bounds[1::2].tolist()):
        while a < b:
            col, row = divmod(a, h)
            stop = min(b - col * h, h)
            mask[row:stop, col] = value
            a = col * h + stop


def _paint_box_ellipse(mask: np.ndarray, bbox, value: int, where: str) -> None:
    """Set the pixels of ``mask`` (h, w) whose centres lie in the ellipse inscribed in ``bbox`` to ``value``.

    ``bbox`` is COCO's ``[x, y, width, height]`` in pixels (pixel (0, 0) spans [0, 1) x [0, 1)).
    Only the box's pixels are visited.
    """
    try:
        x, y, bw, bh = (float(v) for v in bbox) if isinstance(bbox, list) else ()
    except (TypeError, ValueError):
        raise DatasetError(f"{where}: bbox must be [x, y, width, height]; got {bbox!r}") from None
    if not all(np.isfinite((x, y, bw, bh))) or bw <= 0 or bh <= 0:
        raise DatasetError(f"{where}: bbox {bbox!r} needs a finite position and a positive width and height")
    h, w = mask.shape
    c0, c1 = max(int(np.floor(x)), 0), min(int(np.ceil(x + bw)), w)
    r0, r1 = max(int(np.floor(y)), 0), min(int(np.ceil(y + bh)), h)
    if c0 >= c1 or r0 >= r1:
        return
    u = (np.arange(c0, c1) + 0.5 - (x + bw / 2)) / (bw / 2)
    v = (np.arange(r0, r1) + 0.5 - (y + bh / 2)) / (bh / 2)
    inside = v[:, None] ** 2 + u[None, :] ** 2 <= 1.0
    mask[r0:r1, c0:c1][inside] = value


def import_coco(
    annotations: Path | str,
    panicle_dir: Path | str,
    *,
    category: str | None = None,
    replace: bool = False,
    boxes_as_ellipses: bool = False,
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
    boxes_as_ellipses : import an annotation that has a ``bbox`` but no segmentation (an empty or
        missing ``segmentation``, as box-only exports write) as the ellipse inscribed in its box;
        without it such annotations are refused.
    progress_factory : ``f(total)`` returning a progress bar (``update(1)`` per frame, ``close()``).

    Instance ids are 1..n per image in annotation order (a later annotation is
    drawn over an earlier one where they overlap); an instance's confidence is
    its annotation's ``score`` (1.0 when absent). A frame without annotations
    gets an all-zero mask. ``iscrowd`` annotations are skipped.

    Each annotation is drawn over its own runs of pixels only (see :func:`_paint_runs`), into one
    mask per frame, so the time grows with the annotated pixels rather than with the frame size
    times the number of annotations.
    """
    annotations, panicle_dir = Path(annotations), Path(panicle_dir)
    panicle = load_panicle(panicle_dir, require_right=False)
    h, w = panicle.calib.height, panicle.calib.width
    data = _read_instances(annotations)
    cat_id, cat_name = _choose_category(annotations, _categories(data), category)
    image_frame, frame_image = _match_images(annotations, data["images"], panicle, (h, w))
    per_frame, crowd = _group_annotations(annotations, data["annotations"], cat_id, image_frame, panicle)
    from_boxes = _check_boxes(annotations, per_frame, cat_name, boxes_as_ellipses)
    if not replace:
        _refuse_existing(panicle_dir)
    empty = [fid for fid in panicle.frame_ids if not per_frame[fid]]
    with (
        progress_bar(progress_factory, len(panicle.frame_ids)) as bar,
        staged_subfolders(panicle_dir, ("masks", "scores")) as stage,
    ):
        (stage / "masks").mkdir()
        (stage / "scores").mkdir()
        for fid in panicle.frame_ids:
            mask, scores = _frame_mask(annotations, per_frame[fid], frame_image.get(fid), (h, w))
            write_png(stage / "masks" / f"{fid}.png", mask)
            write_json(stage / "scores" / f"{fid}.json", scores)
            bar.update(1)
    if empty:
        log.info(
            "%d of %d frames have no %s annotations (all-zero masks)",
            len(empty),
            len(panicle.frame_ids),
            cat_name,
        )
    total = sum(len(anns) for anns in per_frame.values())
    return CocoImport(panicle_dir, cat_name, total, tuple(empty), crowd, from_boxes)


# ------------------------------------------------------------------ steps of the import


def _read_instances(annotations: Path) -> dict:
    """The parsed COCO instances file: an object with ``images`` and ``annotations`` lists.

    A missing or corrupt file is refused by :func:`~reconstruct.io.formats.read_json`; the shape
    is checked here.
    """
    data = read_json(annotations)
    if not isinstance(data, dict) or not all(
        isinstance(data.get(k), list) for k in ("images", "annotations")
    ):
        raise DatasetError(
            f"{annotations}: expected a COCO instances file: an object with 'images', 'annotations' and "
            "'categories' lists (a bare results list has no file names to match frames by)"
        )
    return data


def _categories(data: dict) -> list:
    """The file's ``categories``; without any, one per category id the annotations use (named by its id)."""
    categories = data.get("categories")
    if not isinstance(categories, list) or not categories:
        ids = sorted(
            {
                a["category_id"]
                for a in data["annotations"]
                if isinstance(a, dict) and _is_id(a.get("category_id"))
            },
            key=str,
        )
        categories = [{"id": i, "name": str(i)} for i in ids]
    return categories


def _match_images(
    annotations: Path, images: list, panicle: Panicle, size: tuple[int, int]
) -> tuple[dict[object, str], dict[str, str]]:
    """``(COCO image id -> frame id, frame id -> COCO file name)`` by file-name stem.

    Every COCO image must match one frame, no two the same, and have the calibration's size
    ``(height, width)`` where it says.
    """
    h, w = size
    frames = set(panicle.frame_ids)
    image_frame: dict[object, str] = {}
    frame_image: dict[str, str] = {}
    for n, im in enumerate(images):
        if not isinstance(im, dict) or "id" not in im or "file_name" not in im:
            raise DatasetError(f"{annotations}: images[{n}] needs 'id' and 'file_name'")
        if not _is_id(im["id"]) or not isinstance(im["file_name"], str):
            raise DatasetError(
                f"{annotations}: images[{n}] needs an integer or text 'id' and a text 'file_name'"
            )
        name = str(im["file_name"])
        fid = Path(name.replace("\\", "/")).stem
        if fid not in frames:
            examples = ", ".join(sorted(frames)[:3])
            raise DatasetError(
                f"{annotations}: image {name!r} (id {im['id']}) matches no frame of "
                f"{panicle.root / 'poses.json'} "
                f"(images are matched by file-name stem; frame ids are {examples}, ...)"
            )
        if fid in frame_image:
            raise DatasetError(
                f"{annotations}: images {frame_image[fid]!r} and {name!r} both match frame {fid}"
            )
        if ("width" in im and im["width"] != w) or ("height" in im and im["height"] != h):
            raise DatasetError(
                f"{annotations}: image {name!r} is {im.get('width')}x{im.get('height')}, "
                f"{panicle.root / 'calib.json'} says {w}x{h}"
            )
        image_frame[im["id"]] = fid
        frame_image[fid] = name
    return image_frame, frame_image


def _group_annotations(
    annotations: Path, anns: list, cat_id: object, image_frame: dict[object, str], panicle: Panicle
) -> tuple[dict[str, list[dict]], int]:
    """``(frame id -> its annotations of category cat_id, in file order; number of iscrowd ones skipped)``.

    Each annotation kept gains ``_index``, its position in the file (for the messages), and ``_box``:
    True when it has a ``bbox`` but no segmentation (:func:`_has_no_segmentation`).
    """
    per_frame: dict[str, list[dict]] = {fid: [] for fid in panicle.frame_ids}
    crowd = 0
    for n, ann in enumerate(anns):
        if not isinstance(ann, dict) or "image_id" not in ann or "category_id" not in ann:
            raise DatasetError(
                f"{annotations}: annotations[{n}] needs 'image_id', 'category_id' and 'segmentation'"
            )
        if not (_is_id(ann["image_id"]) and _is_id(ann["category_id"])):
            raise DatasetError(
                f"{annotations}: annotations[{n}]: 'image_id' and 'category_id' must be integers or text"
            )
        if ann["category_id"] != cat_id:
            continue
        if ann["image_id"] not in image_frame:
            raise DatasetError(
                f"{annotations}: annotations[{n}] refers to image id {ann['image_id']}, "
                "which 'images' does not list"
            )
        if ann.get("iscrowd"):
            crowd += 1
            continue
        box = _has_no_segmentation(ann.get("segmentation"))
        if box and "bbox" not in ann:
            raise DatasetError(
                f"{annotations}: annotations[{n}] (id {ann.get('id')}) has no 'segmentation' "
                "(missing or empty) and no 'bbox'"
            )
        per_frame[image_frame[ann["image_id"]]].append(dict(ann, _index=n, _box=box))
    return per_frame, crowd


def _is_id(value: object) -> bool:
    """Whether a COCO id is usable: an integer or a text (not a bool, a float, a list or null)."""
    return isinstance(value, (int, str)) and not isinstance(value, bool)


def _has_no_segmentation(seg) -> bool:
    """True for a missing, null or empty ``segmentation`` (``[]`` or ``[[]]``): a box-only annotation."""
    return seg is None or (isinstance(seg, list) and all(isinstance(p, list) and not p for p in seg))


def _check_boxes(annotations: Path, per_frame: dict[str, list[dict]], category: str, allowed: bool) -> int:
    """The number of box-only annotations; refused in one line unless ``allowed`` (--boxes-as-ellipses)."""
    kept = [ann for anns in per_frame.values() for ann in anns]
    boxes = [ann for ann in kept if ann["_box"]]
    if boxes and not allowed:
        first = min(ann["_index"] for ann in boxes)
        which = (
            f"the file has boxes only: its {len(boxes)} '{category}' annotations have a 'bbox' and no "
            "'segmentation'"
            if len(boxes) == len(kept)
            else f"{len(boxes)} of {len(kept)} '{category}' annotations have boxes only: a 'bbox' and no "
            f"'segmentation' (first: annotations[{first}])"
        )
        raise DatasetError(
            f"{annotations}: {which}; export instance masks (polygons or RLE), or give "
            "--boxes-as-ellipses to import the ellipse inscribed in each box"
        )
    return len(boxes)


def _refuse_existing(panicle_dir: Path) -> None:
    """Refuse to write over a panicle's ``masks/`` or ``scores/`` (``--replace`` allows it)."""
    masks_dir, scores_dir = panicle_dir / "masks", panicle_dir / "scores"
    if masks_dir.exists() or scores_dir.exists():
        raise DatasetError(
            f"{masks_dir}: the panicle already has masks/ or scores/; give --replace to replace them"
        )


def _frame_mask(
    annotations: Path, anns: list[dict], image: str | None, size: tuple[int, int]
) -> tuple[np.ndarray, dict[str, float]]:
    """``(mask (h, w) uint16, {"<id>": score})`` of one frame's annotations, ids 1..n in order.

    ``image`` is the COCO file name of the frame (for the messages; None when no image matched).
    """
    if len(anns) > np.iinfo(np.uint16).max:
        raise DatasetError(
            f"{annotations}: image {image!r} has {len(anns)} instances; a uint16 mask holds 65535"
        )
    h, w = size
    mask = np.zeros(size, dtype=np.uint16)
    scores: dict[str, float] = {}
    for k, ann in enumerate(anns, start=1):
        where = f"{annotations}: annotations[{ann['_index']}] (id {ann.get('id')}, image {image!r})"
        if ann["_box"]:
            _paint_box_ellipse(mask, ann["bbox"], k, where)
        else:
            _paint_runs(mask, _segmentation_counts(ann["segmentation"], h, w, where), k)
        score = ann.get("score", 1.0)
        if not isinstance(score, (int, float)) or isinstance(score, bool) or not (0.0 <= score <= 1.0):
            raise DatasetError(f"{where}: score {score!r} is not a confidence in [0, 1]")
        scores[str(k)] = float(score)
    return mask, scores
