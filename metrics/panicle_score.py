"""Ground-truth-free score of a point-cloud reconstruction (the paper's αβ-MSE and αβ-SSIM).

For every frame i of a panicle: the sampler λ picks up to K seeds in the left
image's seed mask (:mod:`metrics.sampler`); for each seed k the photo patch
α_ik is cut from ``left/<frame>.png`` and the render patch β_ik from the cloud
rendered into the same camera (only the patch windows are rendered); both are
grayscale and min/max normalised (:mod:`metrics.patches`); then

* ``mse_ik  = gradient_mse(α, β, circle)``   (mean |∇α - ∇β|² over the circle),
* ``ssim_ik = laplacian_ssim(α, β, circle)`` (SSIM of the Laplacians, averaged over the circle),
* ``psnr_ik = psnr(α, β, circle)``           (intensity PSNR, an extra),
* ``rel_ik  = relative_gradient_mse(α, β, circle)`` (mse_ik over α's own gradient energy, an
  extra that is comparable between captures: 1 = no better than an empty render),

and the panicle's scores are the means over all its sampled seeds
(``(1/IK) Σ_i Σ_k``, :func:`metrics.aggregate.panicle_mean`).  Across panicles
use :func:`metrics.aggregate.across_panicles`.

Leave-one-view-out (``leave_one_view_out=True``): camera i is rendered again
without the points whose source frame is i, so a view cannot score well just
by re-projecting its own stereo points; reported beside the plain scores.
"""

from __future__ import annotations

import contextlib
import logging
import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from metrics.aggregate import panicle_mean
from metrics.patches import CONTEXT_PX, centre_pixel, cut_patch, half_size, patch_from_crop
from metrics.render import RENDERERS, get_renderer, prepare_cloud, torch_threads
from metrics.sampler import SamplerConfig, sample_seeds
from metrics.similarity import gradient_mse, laplacian_ssim, psnr, relative_gradient_mse
from reconstruct.check import InputError

log = logging.getLogger(__name__)

SEED_COLUMNS = (
    "image", "frame_id", "seed", "u", "v", "radius", "coverage",
    "mse", "ssim", "psnr", "rel_mse", "lovo_mse", "lovo_ssim", "lovo_psnr", "lovo_rel_mse",
)  # fmt: skip
"""Columns of :attr:`PanicleScore.seeds` (one row per sampled seed)."""


@dataclass(frozen=True)
class ScoreConfig:
    """Configuration of :func:`score_panicle`."""

    sampler: SamplerConfig = field(default_factory=SamplerConfig)
    """The seed sampler λ (K per image, confidence, band, patch radius)."""

    renderer: str = "splat"
    """Back end: "splat" (fast, default), "osmesa" (pyrender reference) or "numpy"."""

    point_size: int = 1
    """Side of each rendered point's square, pixels."""

    leave_one_view_out: bool = False
    """Also score each view rendered without the points from its own frame (needs per-point frames)."""

    device: str = "cpu"
    """Torch device of the splat renderer ("cpu" or "cuda")."""

    prefetch: bool = True
    """Read the next frame's image, mask and scores in a background thread while scoring the current one."""

    smooth_sigma_px: float = 1.0
    """Gaussian pre-smoothing (pixels) of both grey patches before the gradient and the Laplacian
    (derivative-of-Gaussian / Laplacian-of-Gaussian); 0 = the paper's plain operators. Renders of
    point clouds are speckled per pixel, and plain 3x3 derivatives mostly compare that speckle: on
    the tiny tier the leave-one-view-out SSIM of plain Laplacians does not respond to pose noise,
    with 1 px it falls from 0.072 to 0.037 between noise scales 0 and 4 (bench: /tmp/lovo.py in the
    closing note of issue 3). PSNR is always computed on the unsmoothed patches."""
    torch_threads: int | None = 1
    """torch intra-op threads while scoring (restored after; None = leave torch's setting).  The
    patch renders are many small tensor ops, faster on one thread than on two busy cores."""

    def __post_init__(self):
        if self.renderer not in RENDERERS:
            raise InputError(f"unknown renderer {self.renderer!r}; valid names: {', '.join(RENDERERS)}")
        if not isinstance(self.sampler, SamplerConfig):
            raise InputError(f"sampler must be a SamplerConfig; got {type(self.sampler).__name__}")


@dataclass(frozen=True)
class PanicleScore:
    """Scores of one panicle's reconstruction.

    ab_mse, ab_ssim, psnr : means over all sampled seeds (NaN never: a panicle without
        seeds raises).  lower ab_mse / higher ab_ssim = better.
    n_seeds : sampled seeds in all images.  n_images : images that contributed a seed.
    renderer, point_size : how β was rendered.
    lovo_ab_mse, lovo_ab_ssim, lovo_psnr : leave-one-view-out means, None when not requested.
    rel_ab_mse, lovo_rel_ab_mse : means of the per-seed relative gradient error
        (:func:`metrics.scores.relative_gradient_mse`) over the seeds whose photo patch is not flat;
        the lovo one None when not requested.  Unlike ab_mse they do not grow with how
        textured the photos are, so they are the scores to compare between captures.
    seeds : per-seed columns (:data:`SEED_COLUMNS`), arrays of length n_seeds; ``image`` is
        the frame's index, ``frame_id`` its id, ``seed`` the mask instance id, ``u, v`` the
        seed centroid (px), ``radius`` the circle radius (px), ``coverage`` the fraction of
        circle pixels the render covered; the ``lovo_*`` columns are NaN when not requested.
    config : the ScoreConfig used.
    """

    panicle_id: str
    ab_mse: float
    ab_ssim: float
    psnr: float
    n_seeds: int
    n_images: int
    renderer: str
    point_size: int
    lovo_ab_mse: float | None
    lovo_ab_ssim: float | None
    lovo_psnr: float | None
    rel_ab_mse: float
    lovo_rel_ab_mse: float | None
    seeds: dict[str, np.ndarray] = field(repr=False)
    config: ScoreConfig = field(repr=False, default_factory=ScoreConfig)

    def to_json(self) -> dict:
        """The ``score.json`` object (no per-seed rows): scores, counts, renderer and config."""
        cov = self.seeds["coverage"]
        return {
            "ab_mse": self.ab_mse,
            "ab_ssim": self.ab_ssim,
            "psnr": self.psnr,
            "n_seeds": self.n_seeds,
            "n_images": self.n_images,
            "renderer": self.renderer,
            "point_size": self.point_size,
            "lovo_ab_mse": self.lovo_ab_mse,
            "lovo_ab_ssim": self.lovo_ab_ssim,
            "lovo_psnr": self.lovo_psnr,
            "rel_ab_mse": self.rel_ab_mse,
            "lovo_rel_ab_mse": self.lovo_rel_ab_mse,
            "mean_coverage": float(cov.mean()) if cov.size else None,
            "panicle_id": self.panicle_id,
            "config": asdict(self.config),
        }

    def seed_rows(self) -> list[dict]:
        """The per-seed table as a list of dicts (for CSV writers)."""
        cols = {k: v.tolist() for k, v in self.seeds.items()}
        return [{k: cols[k][j] for k in SEED_COLUMNS} for j in range(self.n_seeds)]


TABLE_FIELDS = (
    "ab_mse",
    "ab_ssim",
    "psnr",
    "n_seeds",
    "lovo_ab_mse",
    "lovo_ab_ssim",
    "rel_ab_mse",
    "lovo_rel_ab_mse",
)
"""The :class:`PanicleScore` fields that score tables carry: the noise and ablation rows and the report's tables."""

LOWER_IS_BETTER = {
    "ab_mse": True,
    "ab_ssim": False,
    "psnr": False,
    "lovo_ab_mse": True,
    "lovo_ab_ssim": False,
    "lovo_psnr": False,
    "rel_ab_mse": True,
    "lovo_rel_ab_mse": True,
}
"""Which way each score of a :class:`PanicleScore` improves: True where a lower value is a better
reconstruction (the errors), False where a higher one is (the similarities).  Gates, validation and
the report take a score's direction from here."""


def _check_inputs(panicle: Any, poses: Any, frame_ids_of_points: Any, n_points: int, config: ScoreConfig):
    root = getattr(panicle, "root", getattr(panicle, "id", "panicle"))
    if not getattr(panicle, "has_masks", False):
        raise InputError(
            f"{root}: no seed masks (masks/ folder with one uint16 PNG per frame); "
            "the αβ scores sample seeds from the masks"
        )
    n_frames = len(panicle.frames)
    P = panicle.poses if poses is None else np.asarray(poses, dtype=np.float64)
    if P.shape != (n_frames, 4, 4):
        raise InputError(
            f"poses must be ({n_frames}, 4, 4), one camera-to-world pose per frame of {root}; got {P.shape}"
        )
    if not np.all(np.isfinite(P)):
        raise InputError(f"poses for {root} contain NaN or inf")
    labels = None
    if frame_ids_of_points is not None:
        labels = np.asarray(frame_ids_of_points)
        if labels.shape != (n_points,) or not np.issubdtype(labels.dtype, np.integer):
            raise InputError(
                f"frame_ids_of_points must be ({n_points},) integers (frame index per point); got {labels.dtype} {labels.shape}"
            )
        if labels.size and (labels.min() < 0 or labels.max() >= n_frames):
            raise InputError(
                f"frame_ids_of_points must index the {n_frames} frames of {root}; got range [{labels.min()}, {labels.max()}]"
            )
    elif config.leave_one_view_out:
        raise InputError(
            "leave_one_view_out needs frame_ids_of_points (the source frame index of every point)"
        )
    return P, labels


def _seed_scores(
    photo: np.ndarray, window_rgb: np.ndarray, window_depth: np.ndarray, seed, smooth_sigma_px: float = 0.0
) -> tuple[float, float, float, float, float]:
    alpha = cut_patch(photo, (seed.u, seed.v), seed.radius_px)
    beta = patch_from_crop(window_rgb, seed.radius_px, alpha.origin)
    c = alpha.circle
    coverage = float((window_depth > 0)[c].mean())
    a, b = alpha.gray, beta.gray
    if smooth_sigma_px > 0:
        from scipy.ndimage import gaussian_filter

        a = gaussian_filter(a, smooth_sigma_px, mode="nearest", truncate=2.0)
        b = gaussian_filter(b, smooth_sigma_px, mode="nearest", truncate=2.0)
    return (
        gradient_mse(a, b, c),
        laplacian_ssim(a, b, c),
        psnr(alpha.gray, beta.gray, c),
        relative_gradient_mse(a, b, c),
        coverage,
    )


def _finite_mean(values: np.ndarray) -> float:
    """Mean over the seeds where the value is defined (a flat photo patch has no relative error)."""
    v = values[np.isfinite(values)]
    return panicle_mean(v)


def score_panicle(
    points: Any,
    colors: Any,
    frame_ids_of_points: Any,
    panicle: Any,
    poses: Any = None,
    config: ScoreConfig | None = None,
) -> PanicleScore:
    """Score a reconstruction of one panicle against its own photos (no ground truth).

    Parameters
    ----------
    points : (n, 3) float, world frame, metres (the cloud being scored).
    colors : (n, 3) uint8 RGB (or float in [0, 1]).
    frame_ids_of_points : (n,) int frame index (position in ``panicle.frames``) of each
        point's source frame, or None (then leave-one-view-out is unavailable).
    panicle : a :class:`reconstruct.dataset.Panicle` (anything with ``frames``, ``poses``,
        ``calib``, ``has_masks``, ``load_left``, ``load_mask``, ``load_scores``).
    poses : (n_frames, 4, 4) camera-to-world poses of the left camera to render with,
        or None = ``panicle.poses`` (the dataset's arm poses).
    config : :class:`ScoreConfig` (default: K = 10, splat renderer, point size 1).

    Raises ValueError for a panicle without seed masks, for inconsistent inputs, and when
    no image yields a single sampled seed.
    """
    config = config or ScoreConfig()
    cloud = prepare_cloud(points, colors, None)
    P, labels = _check_inputs(panicle, poses, frame_ids_of_points, len(cloud), config)
    if labels is not None:
        cloud = prepare_cloud(cloud.points, cloud.colors, labels)
    renderer = get_renderer(config.renderer, point_size=config.point_size, device=config.device)
    calib = panicle.calib
    K, W, H = calib.K_left, int(calib.width), int(calib.height)
    fids = list(panicle.frame_ids) if hasattr(panicle, "frame_ids") else [f.id for f in panicle.frames]
    lovo = config.leave_one_view_out
    rows: dict[str, list] = {c: [] for c in SEED_COLUMNS}

    def load(i: int):
        fid = fids[i]
        seeds = sample_seeds(panicle.load_mask(fid), panicle.load_scores(fid), config.sampler, i)
        photo = panicle.load_left(fid) if seeds else None
        return seeds, photo

    with contextlib.ExitStack() as stack:
        stack.enter_context(torch_threads(config.torch_threads if renderer.name == "splat" else None))
        pool = None
        if config.prefetch and len(fids) > 1:
            pool = stack.enter_context(ThreadPoolExecutor(max_workers=1))
            stack.callback(pool.shutdown, wait=True, cancel_futures=True)  # runs first on an error
        pending = pool.submit(load, 0) if pool else None
        for i, fid in enumerate(fids):
            if pool:
                seeds, photo = pending.result()
                if i + 1 < len(fids):
                    pending = pool.submit(load, i + 1)
            else:
                seeds, photo = load(i)
            if not seeds:
                log.debug("%s frame %s: no seed passed the sampler", getattr(panicle, "id", "?"), fid)
                continue
            centres = np.array([centre_pixel((s.u, s.v)) for s in seeds], dtype=np.int64)
            halves = np.array([half_size(s.radius_px) for s in seeds], dtype=np.int64)
            wins = renderer.render_patches(cloud, None, K, P[i], W, H, centres, halves)
            wins_lovo = (
                renderer.render_patches(cloud, None, K, P[i], W, H, centres, halves, exclude_label=i)
                if lovo
                else None
            )
            for j, s in enumerate(seeds):
                mse, ssim_v, psnr_v, rel, cov = _seed_scores(
                    photo, wins[j].rgb, wins[j].depth, s, config.smooth_sigma_px
                )
                if wins_lovo is not None:
                    lm, ls, lp, lr, _ = _seed_scores(
                        photo, wins_lovo[j].rgb, wins_lovo[j].depth, s, config.smooth_sigma_px
                    )
                else:
                    lm = ls = lp = lr = math.nan
                for col, val in zip(
                    SEED_COLUMNS,
                    (
                        i,
                        fid,
                        s.instance,
                        s.u,
                        s.v,
                        s.radius_px,
                        cov,
                        mse,
                        ssim_v,
                        psnr_v,
                        rel,
                        lm,
                        ls,
                        lp,
                        lr,
                    ),
                ):
                    rows[col].append(val)

    n_seeds = len(rows["image"])
    if n_seeds == 0:
        raise InputError(
            f"{getattr(panicle, 'root', getattr(panicle, 'id', 'panicle'))}: no seed passed the sampler in any of "
            f"{len(fids)} images (confidence >= {config.sampler.min_confidence}, centroid within "
            f"{config.sampler.band_frac:.0%} of the width from the centre line, patch of +{CONTEXT_PX} px inside the image)"
        )
    seeds_tab = {
        "image": np.asarray(rows["image"], dtype=np.int64),
        "frame_id": np.asarray(rows["frame_id"], dtype=str),
        "seed": np.asarray(rows["seed"], dtype=np.int64),
        **{c: np.asarray(rows[c], dtype=np.float64) for c in SEED_COLUMNS[3:]},
    }
    result = PanicleScore(
        panicle_id=str(getattr(panicle, "id", "")),
        ab_mse=panicle_mean(seeds_tab["mse"]),
        ab_ssim=panicle_mean(seeds_tab["ssim"]),
        psnr=panicle_mean(seeds_tab["psnr"]),
        n_seeds=n_seeds,
        n_images=int(np.unique(seeds_tab["image"]).size),
        renderer=renderer.name,
        point_size=renderer.point_size,
        lovo_ab_mse=panicle_mean(seeds_tab["lovo_mse"]) if lovo else None,
        lovo_ab_ssim=panicle_mean(seeds_tab["lovo_ssim"]) if lovo else None,
        lovo_psnr=panicle_mean(seeds_tab["lovo_psnr"]) if lovo else None,
        rel_ab_mse=_finite_mean(seeds_tab["rel_mse"]),
        lovo_rel_ab_mse=_finite_mean(seeds_tab["lovo_rel_mse"]) if lovo else None,
        seeds=seeds_tab,
        config=config,
    )
    log.info(
        "%s: ab_mse %.4g ab_ssim %.4g over %d seeds in %d images (%s, point size %d)",
        result.panicle_id, result.ab_mse, result.ab_ssim, n_seeds, result.n_images, renderer.name, renderer.point_size,
    )  # fmt: skip
    return result
