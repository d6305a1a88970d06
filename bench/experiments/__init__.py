"""The experiment harnesses: reconstruction runs, pose-noise injection, ablation tables, metric validation.

Every experiment is split into units (a panicle x variant, a panicle x noise scale x trial) that run
on one executor (:func:`executor`: in-process, a process pool or a Dask cluster); each finished unit
is written to the run folder, a re-run skips the finished ones, and the tables are rebuilt from the
unit files in a fixed order, so an interrupted and resumed run gives the same bytes.
"""

import lazy_loader as _lazy

# Imported on first use, so that importing one module of the package does not import the others.
__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submod_attrs={
        "ablation": ["ABLATION_COLUMNS", "COUNT_ERROR_COLUMNS", "SUMMARY_METRICS", "ablation_tables"],
        "executor": ["executor", "run_units"],
        "noise": [
            "NOISE_COLUMNS",
            "ROT_SIGMA_RAD",
            "TRANS_SIGMA_M",
            "FusedScore",
            "NoiseUnit",
            "fuse_and_score",
            "noise_run",
            "noise_transforms",
            "noise_unit",
            "perturb_poses",
        ],
        "frames": ["panicle_frames", "prepare_frames", "stereo_units"],
        "reconstruction": ["reconstruct_run"],
        "scoring": ["SCORES", "score_cloud", "score_json", "seed_rows_csv"],
        "sweep": ["SWEEP_COLUMNS", "SUMMARY_COLUMNS", "SweepUnit", "sweep_run", "sweep_unit"],
        "tables": ["GT_ERROR_COLUMNS", "TRUE_ERRORS", "read_csv_rows", "table_csv"],
        "validation": ["VALIDATION_COLUMNS", "VALIDATION_METRICS", "validation"],
    },
)
