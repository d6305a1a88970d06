"""``panicle import``: bring your own capture (a COLMAP sparse model, a segmenter's COCO instance masks)."""

from __future__ import annotations

import argparse
from pathlib import Path

from bench.cli.common import EXIT_OK
from bench.cli.progress import progress
from reconstruct.io import import_coco, import_colmap


def run(args: argparse.Namespace) -> int:
    """A COLMAP sparse model -> a panicle folder; COCO instance masks -> its masks/ + scores/."""
    if args.source == "colmap":
        return colmap(args)
    return coco(args)


def colmap(args: argparse.Namespace) -> int:
    """``panicle import colmap``: poses, calib.json and left images of a new panicle folder."""
    res = import_colmap(
        args.model,
        args.images,
        args.out,
        scale=args.scale,
        rig=args.rig,
        right_dir=args.right_images,
        masks_dir=args.masks,
        field_of_view=args.field_of_view,
        points=args.points,
        progress_factory=lambda n: progress(n, "import colmap"),
    )
    kind = "monocular" if res.calib.monocular else f"stereo, baseline {res.calib.baseline * 1000:.1f} mm"
    skipped = (
        f"; {res.skipped_images} unregistered images in {args.images} skipped" if res.skipped_images else ""
    )
    undist = (
        f"; {res.camera_model} camera undistorted to pinhole ({args.field_of_view} field of view)"
        if res.camera_model not in ("PINHOLE", "SIMPLE_PINHOLE")
        else ""
    )
    masks = "; object masks in object/" if res.masks else ""
    masks += f"; {res.points} points with their tracks in colmap_points.ply" if res.points is not None else ""
    table = f"; added to {Path(args.out).parent / 'panicles.csv'}" if res.added_to_table else ""
    print(
        f"wrote {res.folder}: {len(res.frame_ids)} frames "
        f"({kind}, {res.calib.width}x{res.calib.height}){undist}{masks}{skipped}{table}"
    )
    if res.calib.monocular:
        print(
            f"next: panicle import coco ANNOTATIONS.json --dataset {res.folder}, then "
            f"panicle score --cloud CLOUD.ply --panicle {res.folder}"
        )
    return EXIT_OK


def coco(args: argparse.Namespace) -> int:
    """``panicle import coco``: one category's instances as the panicle's masks/ and scores/."""
    res = import_coco(
        args.annotations,
        args.dataset,
        category=args.category,
        replace=args.replace,
        boxes_as_ellipses=args.boxes_as_ellipses,
        progress_factory=lambda n: progress(n, "import coco"),
    )
    empty = (
        f", {len(res.frames_without_annotations)} frames without any (all-zero masks)"
        if res.frames_without_annotations
        else ""
    )
    crowd = f", {res.skipped_crowd} iscrowd annotations skipped" if res.skipped_crowd else ""
    boxes = f", {res.from_boxes} of them ellipses inscribed in their boxes" if res.from_boxes else ""
    print(
        f"wrote {Path(args.dataset) / 'masks'} and {Path(args.dataset) / 'scores'}: {res.n_instances} "
        f"'{res.category}' instances{boxes}{empty}{crowd}"
    )
    return EXIT_OK
