"""Files in and out: atomic writers, dataset format v1, clouds, depth maps, run folders, importers.

The importers turn a COLMAP reconstruction into a panicle folder and COCO
annotations into its seed masks.

Every file the suite writes goes through :mod:`reconstruct.io.files`
(atomic, reproducible bytes), with one exception: ``panicle import colmap``
copies PNG images byte for byte with :func:`shutil.copyfile`, into the staged
folder that :func:`~reconstruct.io.files.staged_folder` moves into place
whole.  Every file the suite reads is validated by the reader of its kind,
which raises :class:`~reconstruct.check.DatasetError` (or :class:`CloudError`)
with one line naming the file.
"""

import lazy_loader as _lazy

# Imported on first use, so that importing one module of the package does not import the others.
__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submod_attrs={
        "cloud": ["Cloud", "CloudError", "read_cloud", "write_ply", "write_seed_sites_ply"],
        "coco": ["CocoImport", "import_coco"],
        "colmap": ["ColmapImport", "import_colmap"],
        "dataset": [
            "Dataset",
            "Panicle",
            "load_dataset",
            "load_panicle",
            "read_panicle_table",
            "validate_panicle",
        ],
        "depth": ["load_depth", "load_disparity", "read_pfm", "write_pfm"],
        "files": [
            "atomic_path",
            "dumps_json",
            "progress_bar",
            "staged_folder",
            "staged_subfolders",
            "write_json",
            "write_npy",
            "write_png",
            "write_text",
        ],
        "formats": [
            "FORMAT_VERSION",
            "SEED_COLUMNS",
            "Calibration",
            "Frame",
            "PngHeader",
            "monocular_problem",
            "object_mask_problem",
            "png_size",
            "read_calib",
            "read_gt_seeds",
            "read_image",
            "read_json",
            "read_mask",
            "read_npy",
            "read_object_mask",
            "read_png_header",
            "read_poses",
            "read_scores",
            "write_poses",
        ],
        "run": ["read_seed_centres", "seed_centres_csv"],
    },
)
