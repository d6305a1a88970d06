"""Ground-truth-free scores of point-cloud reconstructions (the paper's αβ-MSE and αβ-SSIM).

Render a cloud into every camera of a panicle (:mod:`metrics.render`), sample seeds along
each image's centre line (:mod:`metrics.sampler`; or texture corners, for captures without
seed masks: :mod:`metrics.features`), cut photo and render patches around them
(:mod:`metrics.patches`), compare them (:mod:`metrics.similarity`, also importable as
:mod:`metrics.scores`; per seed: :mod:`metrics.seed_scores`) and average the per-seed scores
(:mod:`metrics.aggregate`); :func:`score_panicle` (:mod:`metrics.panicle_score`) runs it all
for one panicle.

The names below are imported on first use, so that ``import metrics.similarity`` (or any
other light module) does not load torch, which the splat renderer and the scoring loop need.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submodules=["render", "scores"],
    submod_attrs={
        "aggregate": [
            "MeanCI",
            "ImageMeans",
            "across_panicles",
            "image_means",
            "mean_ci",
            "mean_ci_finite",
            "panicle_mean",
        ],
        "features": [
            "FeatureSample",
            "FeatureSamplerConfig",
            "corners",
            "feature_region",
            "sample_features",
        ],
        "panicle_score": [
            "SAMPLERS",
            "SEED_COLUMNS",
            "PanicleScore",
            "ScoreConfig",
            "score_panicle",
        ],
        "patches": [
            "CONTEXT_PX",
            "Patch",
            "centre_pixel",
            "circle_mask",
            "cut_crop",
            "cut_patch",
            "half_size",
            "luma",
            "luma_stack",
            "normalise_stack",
            "patch_fits",
            "patch_from_crop",
            "size_groups",
        ],
        "sampler": ["SamplerConfig", "SeedSample", "candidates", "sample_seeds"],
        "score_fields": ["LOWER_IS_BETTER", "TABLE_FIELDS"],
        "seed_scores": ["PatchSample", "SeedColumns", "patch_windows", "photo_crops", "score_seeds"],
        "similarity": [
            "gradient",
            "gradient_energy",
            "gradient_mse",
            "laplacian",
            "laplacian_ssim",
            "psnr",
            "relative_gradient_mse",
            "ssim",
            "ssim_map",
        ],
    },
)
