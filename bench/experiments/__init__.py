"""The experiment harnesses: reconstruction runs, pose-noise injection, ablation tables, metric validation."""

from bench.experiments.ablation import ABLATION_COLUMNS, SUMMARY_METRICS, ablation_tables
from bench.experiments.executor import executor, run_units
from bench.experiments.noise import (
    DEFAULT_SCALES,
    NOISE_COLUMNS,
    ROT_SIGMA_RAD,
    TRANS_SIGMA_M,
    NoiseUnit,
    noise_run,
    noise_transforms,
    noise_unit,
)
from bench.experiments.reconstruction import (
    VARIANT_COST,
    ReconUnit,
    open_panicle,
    prepare_frames,
    prepare_unit,
    read_recon_row,
    recon_unit,
    reconstruct_run,
    stereo_units,
    unit_done,
)
from bench.experiments.scoring import SCORE_FIELDS, score_cloud, score_json, seed_rows_csv
from bench.experiments.tables import read_csv_rows, table_csv
from bench.experiments.validation import TRUE_ERRORS, VALIDATION_METRICS, validation

__all__ = [
    "executor",
    "run_units",
    "table_csv",
    "read_csv_rows",
    "score_cloud",
    "score_json",
    "SCORE_FIELDS",
    "seed_rows_csv",
    "open_panicle",
    "prepare_frames",
    "stereo_units",
    "ReconUnit",
    "recon_unit",
    "unit_done",
    "VARIANT_COST",
    "reconstruct_run",
    "prepare_unit",
    "read_recon_row",
    "TRANS_SIGMA_M",
    "ROT_SIGMA_RAD",
    "DEFAULT_SCALES",
    "noise_transforms",
    "NoiseUnit",
    "noise_unit",
    "NOISE_COLUMNS",
    "noise_run",
    "ABLATION_COLUMNS",
    "SUMMARY_METRICS",
    "ablation_tables",
    "VALIDATION_METRICS",
    "TRUE_ERRORS",
    "validation",
]
