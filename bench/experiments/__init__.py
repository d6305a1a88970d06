"""The experiment harnesses: reconstruction runs, pose-noise injection, ablation tables, metric validation.

Every experiment is split into units (a panicle x variant, a panicle x noise scale x trial) that run
on one executor (:func:`executor`: in-process, a process pool or a Dask cluster); each finished unit
is written to the run folder, a re-run skips the finished ones, and the tables are rebuilt from the
unit files in a fixed order, so an interrupted and resumed run gives the same bytes.
"""

from bench.experiments.ablation import ABLATION_COLUMNS, COUNT_ERROR_COLUMNS, SUMMARY_METRICS, ablation_tables
from bench.experiments.executor import executor, run_units
from bench.experiments.noise import (
    DEFAULT_SCALES,
    NOISE_COLUMNS,
    ROT_SIGMA_RAD,
    TRANS_SIGMA_M,
    FusedScore,
    NoiseUnit,
    fuse_and_score,
    noise_run,
    noise_transforms,
    noise_unit,
    perturb_poses,
)
from bench.experiments.reconstruction import prepare_frames, reconstruct_run, stereo_units
from bench.experiments.scoring import SCORES, score_cloud, score_json, seed_rows_csv
from bench.experiments.tables import GT_ERROR_COLUMNS, TRUE_ERRORS, read_csv_rows, table_csv
from bench.experiments.validation import VALIDATION_COLUMNS, VALIDATION_METRICS, validation

__all__ = [
    "executor",
    "run_units",
    "table_csv",
    "read_csv_rows",
    "GT_ERROR_COLUMNS",
    "TRUE_ERRORS",
    "score_cloud",
    "score_json",
    "seed_rows_csv",
    "SCORES",
    "prepare_frames",
    "stereo_units",
    "reconstruct_run",
    "TRANS_SIGMA_M",
    "ROT_SIGMA_RAD",
    "DEFAULT_SCALES",
    "noise_transforms",
    "perturb_poses",
    "fuse_and_score",
    "FusedScore",
    "NoiseUnit",
    "noise_unit",
    "NOISE_COLUMNS",
    "noise_run",
    "ABLATION_COLUMNS",
    "COUNT_ERROR_COLUMNS",
    "SUMMARY_METRICS",
    "ablation_tables",
    "VALIDATION_METRICS",
    "VALIDATION_COLUMNS",
    "validation",
]
