"""Files in and out: atomic writers, dataset format v1, clouds, depth maps, run folders, importers.

The importers turn a COLMAP reconstruction into a panicle folder and COCO
annotations into its seed masks.

Every file the suite writes goes through :mod:`reconstruct.io.files`
(atomic, reproducible bytes); every file it reads is validated by the reader
of its kind, which raises :class:`~reconstruct.check.DatasetError` (or
:class:`CloudError`) with one line naming the file.
"""

from reconstruct.io.cloud import Cloud, CloudError, read_cloud, write_ply, write_seed_sites_ply
from reconstruct.io.coco import CocoImport, import_coco
from reconstruct.io.colmap import ColmapImport, import_colmap
from reconstruct.io.dataset import Dataset, Panicle, load_dataset, load_panicle, validate_panicle
from reconstruct.io.depth import load_depth, load_disparity, read_pfm, write_pfm
from reconstruct.io.files import (
    atomic_path,
    dumps_json,
    staged_folder,
    staged_subfolders,
    write_json,
    write_npy,
    write_png,
    write_text,
)
from reconstruct.io.formats import (
    FORMAT_VERSION,
    SEED_COLUMNS,
    Calibration,
    Frame,
    PngHeader,
    monocular_problem,
    png_size,
    read_calib,
    read_gt_seeds,
    read_image,
    read_json,
    read_mask,
    read_png_header,
    read_poses,
    read_scores,
    write_poses,
)
from reconstruct.io.run import read_seed_centres, seed_centres_csv

__all__ = [
    # files
    "atomic_path",
    "staged_folder",
    "staged_subfolders",
    "dumps_json",
    "write_json",
    "write_text",
    "write_png",
    "write_npy",
    # formats
    "FORMAT_VERSION",
    "Calibration",
    "monocular_problem",
    "Frame",
    "read_json",
    "read_calib",
    "read_poses",
    "write_poses",
    "PngHeader",
    "read_png_header",
    "png_size",
    "read_image",
    "read_mask",
    "read_scores",
    "SEED_COLUMNS",
    "read_gt_seeds",
    # dataset
    "Panicle",
    "Dataset",
    "validate_panicle",
    "load_panicle",
    "load_dataset",
    # cloud
    "CloudError",
    "Cloud",
    "read_cloud",
    "write_ply",
    "write_seed_sites_ply",
    # depth
    "load_disparity",
    "read_pfm",
    "write_pfm",
    "load_depth",
    # run
    "seed_centres_csv",
    "read_seed_centres",
    # importers
    "ColmapImport",
    "import_colmap",
    "CocoImport",
    "import_coco",
]
