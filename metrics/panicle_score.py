"""Ground-truth-free score of a point-cloud reconstruction (the paper's αβ-MSE and αβ-SSIM).

For every frame i of a panicle: the sampler λ picks up to K seeds in the left
image's seed mask (:mod:`metrics.sampler`; where the panicle has object masks,
only seeds centred on the object; for a capture without seed masks, texture
corners instead: :mod:`metrics.features`, ``ScoreConfig(sampler=FeatureSamplerConfig())``);
for each seed k the photo patch
α_ik is cut from ``left/<frame>.png`` and the render patch β_ik from the cloud
rendered into the same camera (only the patch windows are rendered); both are
grayscale and min/max normalised (:mod:`metrics.patches`); then
(:func:`metrics.seed_scores.score_seeds`, all seeds at once; measures from :mod:`metrics.similarity`)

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

:func:`score_panicle` reads as its steps: check and prepare the inputs; per frame, load
the mask, scores and photo, sample the seeds and cut their photo crops (in reader threads, which
start before the renderer's back end is imported); render the seeds' patch windows; score the
seeds in batches, all at once (:mod:`metrics.seed_scores`) into the per-seed table; summarise it
into a :class:`PanicleScore`.
"""

from __future__ import annotations

import collections
import contextlib
import functools
import logging
import queue
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from typing import Any, NamedTuple

import numpy as np

from metrics.aggregate import panicle_mean
from metrics.features import FeatureSamplerConfig, sample_features
from metrics.patches import CONTEXT_PX
from metrics.render import (
    RENDERERS,
    PreparedCloud,
    Render,
    Renderer,
    get_renderer,
    label_words,
    prepare_cloud,
)
from metrics.sampler import SamplerConfig, sample_seeds
from metrics.seed_scores import PatchSample, SeedColumns, patch_windows, photo_crops, score_seeds
from reconstruct.check import InputError, check_labels, shape_text
from reconstruct.io.cloud import Tracks

log = logging.getLogger(__name__)

SEED_COLUMNS = (
    "image", "frame_id", "seed", "u", "v", "radius", "coverage",
    "mse", "ssim", "psnr", "rel_mse", "lovo_mse", "lovo_ssim", "lovo_psnr", "lovo_rel_mse",
)  # fmt: skip
"""Columns of :attr:`PanicleScore.seeds` (one row per sampled seed)."""


SAMPLERS = (SamplerConfig, FeatureSamplerConfig)
"""The sampler configs :class:`ScoreConfig` takes; each class's ``name`` is what ``score.json`` records."""


@dataclass(frozen=True)
class ScoreConfig:
    """Configuration of :func:`score_panicle`."""

    sampler: SamplerConfig | FeatureSamplerConfig = field(default_factory=SamplerConfig)
    """Where the patches are centred: a :class:`~metrics.sampler.SamplerConfig` samples seeds from the
    seed masks (the paper's λ: K per image, confidence, band, patch radius); a
    :class:`~metrics.features.FeatureSamplerConfig` samples texture corners, for captures without
    seed masks.  ``score.json`` names the one used (``"sampler": "seeds"`` or ``"features"``)."""

    renderer: str = "splat"
    """Back end: "splat" (fast, default), "surfel" (surface splatting), "osmesa" (pyrender reference) or
    "numpy" (see :mod:`metrics.render`)."""

    point_size: int = 1
    """Side of each rendered point's square, pixels."""

    leave_one_view_out: bool = False
    """Also score each view rendered without the points from its own frame (needs per-point frames)."""

    device: str = "cpu"
    """Torch device of the splat and surfel renderers ("cpu" or "cuda")."""

    prefetch: bool = True
    """Read and sample the frames' images, masks and scores in background threads (:data:`READERS`)
    while the renderer scores the frames already read."""

    smooth_sigma_px: float = 1.0
    """Gaussian pre-smoothing (pixels) of both grey patches before the gradient and the Laplacian
    (derivative-of-Gaussian / Laplacian-of-Gaussian); 0 = the paper's plain operators.  Renders of
    point clouds are speckled per pixel, and plain 3x3 derivatives mostly compare that speckle
    instead of the seeds' shape (measurements in ``docs/notes/scoring.md``).  PSNR is always
    computed on the unsmoothed patches."""

    torch_threads: int | None = 1
    """The splat renderer's torch intra-op threads while scoring (restored after; None = leave torch's
    setting).  The patch renders are many small tensor ops, which run faster on one thread than spread
    over busy cores."""

    def __post_init__(self):
        if self.renderer not in RENDERERS:
            raise InputError(f"unknown renderer {self.renderer!r}; valid names: {', '.join(RENDERERS)}")
        if not isinstance(self.sampler, SAMPLERS):
            raise InputError(
                "sampler must be a SamplerConfig or a FeatureSamplerConfig; "
                f"got {type(self.sampler).__name__}"
            )


@dataclass(frozen=True)
class PanicleScore:
    """Scores of one panicle's reconstruction.

    Which way each score improves: :data:`metrics.score_fields.LOWER_IS_BETTER`.

    panicle_id : the panicle's id.
    ab_mse, ab_ssim, psnr : means over all sampled seeds (NaN never: a panicle without
        seeds raises).  lower ab_mse / higher ab_ssim = better.
    n_seeds : sampled seeds (or feature patches) in all images.  n_images : images that contributed one.
    renderer, point_size : how β was rendered.
    lovo_ab_mse, lovo_ab_ssim, lovo_psnr : leave-one-view-out means, None when not requested.
    rel_ab_mse, lovo_rel_ab_mse : means of the per-seed relative gradient error
        (:func:`metrics.similarity.relative_gradient_mse`) over the seeds whose photo patch is not flat;
        the lovo one None when not requested.  Unlike ab_mse they do not grow with how
        textured the photos are, so they are the scores to compare between captures.
    seeds : per-seed columns (:data:`SEED_COLUMNS`), arrays of length n_seeds; ``image`` is
        the frame's index, ``frame_id`` its id, ``seed`` the mask instance id (0 for a feature
        patch, which has none: its row is told apart by frame and centre), ``u, v`` the
        seed centroid or corner (px), ``radius`` the circle radius (px), ``coverage`` the fraction of
        circle pixels the render covered; the ``lovo_*`` columns are NaN when not requested.
    config : the ScoreConfig used (its ``sampler`` says which sampler placed the patches).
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
        """The ``score.json`` object (no per-seed rows): scores, counts, renderer, sampler and config.

        ``"sampler"`` is ``"seeds"`` or ``"features"`` (the sampler config's ``name``); its settings are
        ``config["sampler"]``.
        """
        cov = self.seeds["coverage"]
        return {
            "ab_mse": self.ab_mse,
            "ab_ssim": self.ab_ssim,
            "psnr": self.psnr,
            "n_seeds": self.n_seeds,
            "n_images": self.n_images,
            "renderer": self.renderer,
            "point_size": self.point_size,
            "sampler": self.config.sampler.name,
            "lovo_ab_mse": self.lovo_ab_mse,
            "lovo_ab_ssim": self.lovo_ab_ssim,
            "lovo_psnr": self.lovo_psnr,
            "rel_ab_mse": self.rel_ab_mse,
            "lovo_rel_ab_mse": self.lovo_rel_ab_mse,
            "mean_coverage": float(cov.mean()) if cov.size else None,
            "low_coverage": self.low_coverage,
            "panicle_id": self.panicle_id,
            "config": asdict(self.config),
        }

    @property
    def low_coverage(self) -> bool:
        """Whether the render covered less than :data:`MIN_COVERAGE` of the sampled circles on
        average: such a score compares photos mostly with background and does not rank with covered
        ones (``score.json`` says so, and the commands warn)."""
        cov = self.seeds["coverage"]
        return bool(cov.size == 0 or float(cov.mean()) < MIN_COVERAGE)

    def seed_rows(self) -> list[dict]:
        """The per-seed table as a list of dicts (for CSV writers)."""
        cols = {k: v.tolist() for k, v in self.seeds.items()}
        return [{k: cols[k][j] for k in SEED_COLUMNS} for j in range(self.n_seeds)]


SeedHook = Callable[[int, PatchSample, np.ndarray, Render, Render | None], None]
"""What :func:`score_panicle` calls for every sampled seed (its ``on_seed``)."""

MIN_COVERAGE = 0.5
"""Smallest mean coverage of the sampled circles (share of circle pixels the render covered) of a
score that counts as covering the photos (:attr:`PanicleScore.low_coverage`).  A reconstruction's
own cloud covers most of its seeds' circles; one that covers less than half renders mostly
background, which the αβ-fit can match better than a real, slightly misplaced cloud."""


def _panicle_name(panicle: Any) -> str:
    """How messages name a panicle: its folder, else its id."""
    return getattr(panicle, "root", getattr(panicle, "id", "panicle"))


def _frame_ids(panicle: Any) -> list[str]:
    """The panicle's frame ids, in frame order."""
    return list(panicle.frame_ids) if hasattr(panicle, "frame_ids") else [f.id for f in panicle.frames]


# ---------------------------------------------------------------- step 1: inputs


def _check_inputs(
    panicle: Any, poses: Any, frame_ids_of_points: Any, n_points: int, config: ScoreConfig
) -> tuple[np.ndarray, np.ndarray | None]:
    """Validate the panicle, the poses and the per-point frame labels; returns ``(poses, labels)``.

    poses : (n_frames, 4, 4) float, ``panicle.poses`` when ``poses`` is None.
    labels : (n_points,) int64 frame index per point, or None.
    """
    where = _panicle_name(panicle)
    if isinstance(config.sampler, SamplerConfig) and not getattr(panicle, "has_masks", False):
        raise InputError(
            f"{where}: no seed masks (masks/ folder with one uint16 PNG per frame); "
            "the seed sampler samples seeds from the masks; without them, score texture patches "
            "with --sampler features (ScoreConfig(sampler=FeatureSamplerConfig()))"
        )
    n_frames = len(panicle.frames)
    P = panicle.poses if poses is None else np.asarray(poses, dtype=np.float64)
    if P.shape != (n_frames, 4, 4):
        raise InputError(
            f"{where}: poses must be ({n_frames}, 4, 4), one camera-to-world pose per frame; "
            f"got {shape_text(P.shape)}"
        )
    if not np.all(np.isfinite(P)):
        bad = ~np.isfinite(P).all(axis=(1, 2))
        raise InputError(
            f"{where}: poses must be finite; {int(bad.sum())} of {n_frames} contain NaN or inf "
            f"(first: frame {int(np.flatnonzero(bad)[0])})"
        )
    if frame_ids_of_points is None:
        if config.leave_one_view_out:
            raise InputError(
                "leave_one_view_out needs frame_ids_of_points (the source frame index of every point)"
            )
        return P, None
    return P, point_labels(frame_ids_of_points, n_points, n_frames, str(where))


def _check_in_view(points: np.ndarray, poses: np.ndarray, panicle: Any, sample: int = 20_000) -> None:
    """:class:`InputError` when no point of the cloud (an evenly strided sample of at most ``sample``)
    lies in front of a camera and inside its image: nothing would be rendered, and an empty render
    must not be scored (it once scored better than the real cloud)."""
    if len(points) == 0:
        return
    pts = points[:: max(1, len(points) // sample)].astype(np.float64)
    calib = panicle.calib
    K = np.asarray(calib.K_left, dtype=np.float64)
    for T in poses:
        R, t = T[:3, :3], T[:3, 3]
        cam_pts = (pts - t) @ R  # world -> camera: R.T (p - t)
        z = cam_pts[:, 2]
        front = z > 1e-9
        if not front.any():
            continue
        uv = cam_pts[front] @ K.T
        u, v = uv[:, 0] / uv[:, 2], uv[:, 1] / uv[:, 2]
        if np.any((u >= -0.5) & (u < calib.width - 0.5) & (v >= -0.5) & (v < calib.height - 0.5)):
            return
    centre = np.median(pts, axis=0)
    nearest = float(np.min(np.linalg.norm(poses[:, :3, 3] - centre, axis=1)))
    raise InputError(
        f"{_panicle_name(panicle)}: no point of the cloud lies in any camera's view (the cloud's centre "
        f"is {nearest:.3g} m from the nearest camera); are the cloud and the poses in the same frame "
        "and unit?"
    )


def point_labels(frame_ids_of_points: Any, n_points: int, n_frames: int, where: str) -> np.ndarray:
    """(n,) int64 source frame per point, or (n, w) bit words of each point's track (a
    :class:`~reconstruct.io.cloud.Tracks`, :func:`metrics.render.label_words`)."""
    if isinstance(frame_ids_of_points, Tracks):
        tracks = frame_ids_of_points
        if tracks.offsets.shape != (n_points + 1,):
            raise InputError(
                f"{where}: tracks cover {tracks.offsets.size - 1} points; the cloud has {n_points}"
            )
        if tracks.frames.size and tracks.frames.max() >= n_frames:
            raise InputError(
                f"{where}: tracks name frame {int(tracks.frames.max())}; the panicle has {n_frames} frames"
            )
        return label_words(tracks.offsets, tracks.frames, n_frames)
    return check_labels(
        frame_ids_of_points, n_points, what="frame_ids_of_points", where=where, upper=n_frames
    )


def _viewpoints(labels: np.ndarray, P: np.ndarray, tracks: Any) -> np.ndarray:
    """(n, 3) camera centre each point was seen from: its frame's, or its track's first frame's
    (the panicle's mean camera centre for a point without any)."""
    centres = P[:, :3, 3]
    if labels.ndim == 1:
        return centres[labels]
    first = tracks.first_frame()
    out = np.repeat(centres.mean(axis=0)[None], first.size, axis=0)
    out[first >= 0] = centres[first[first >= 0]]
    return out


def _prepare_inputs(
    points: Any, colors: Any, frame_ids_of_points: Any, panicle: Any, poses: Any, config: ScoreConfig
) -> tuple[PreparedCloud, np.ndarray]:
    """The validated cloud (labelled with its source frames when given) and the poses to render with.

    The labels are checked once, against the panicle's frames (:func:`_check_inputs`), and given to
    the prepared cloud as they are, with each point's viewpoint: the centre of its frame's camera
    under the poses scored (so that the ``surfel`` renderer turns discs towards the camera that saw
    them).  Without labels no viewpoint is known.
    """
    cloud = prepare_cloud(points, colors, None)
    P, labels = _check_inputs(panicle, poses, frame_ids_of_points, len(cloud), config)
    _check_in_view(cloud.points, P, panicle)
    if labels is not None:
        cloud = PreparedCloud(cloud.points, cloud.colors, labels, _viewpoints(labels, P, frame_ids_of_points))
    return cloud, P


# ---------------------------------------------------------------- step 2: frames


def _object_mask(panicle: Any, fid: str) -> np.ndarray | None:
    """Frame ``fid``'s object mask ((h, w) bool), None where the panicle has none (or cannot have one)."""
    load = getattr(panicle, "load_object", None)
    return None if load is None else load(fid)


class _Frame(NamedTuple):
    """One frame, read and sampled: its patches, their photo crops, and the photo for an ``on_seed`` hook."""

    seeds: list[PatchSample]
    crops: list[np.ndarray]
    photo: np.ndarray | None


def _load_frame(
    panicle: Any,
    frame_ids: list[str],
    sampler: SamplerConfig | FeatureSamplerConfig,
    keep_photo: bool,
    i: int,
) -> _Frame:
    """Sample frame i's patches, read its photo (only when a patch was sampled) and cut their crops.

    Seeds come from the frame's seed mask and scores, texture features from its photo; both stay
    on the object where the panicle has object masks.  keep_photo : keep the photo in the result
    (for an ``on_seed`` hook); otherwise only the crops are kept, so that a read frame is small.
    """
    fid = frame_ids[i]
    obj = _object_mask(panicle, fid)
    if isinstance(sampler, FeatureSamplerConfig):
        photo = panicle.load_left(fid)
        seeds = sample_features(photo, sampler, i, object_mask=obj)
    else:
        seeds = sample_seeds(panicle.load_mask(fid), panicle.load_scores(fid), sampler, i, object_mask=obj)
        photo = panicle.load_left(fid) if seeds else None
    if not seeds:
        return _Frame([], [], None)
    return _Frame(seeds, photo_crops(photo, seeds), photo if keep_photo else None)


READERS = 2
"""Threads that read and sample frames while the main thread renders and compares: decoding a PNG
releases the GIL, so two readers keep up with the renderer on two cores where one could not."""

READ_AHEAD_WITH_PHOTOS = 2
"""Frames read ahead when whole photos are kept (for an ``on_seed`` hook).  Otherwise every frame
is queued at once: a read frame is then only its patches and crops, and reading starts before the
renderer's back end is imported."""


@contextlib.contextmanager
def _frame_reader(
    load: Callable[[int], _Frame], n_frames: int, threads: bool, ahead: int
) -> Iterator[Iterator[_Frame]]:
    """The frames ``load(0), load(1), ...`` in order.  With ``threads``, :data:`READERS` threads start
    reading the first ``ahead`` frames at once, and one more each time one is taken (each frame is
    the same whichever thread read it); on leaving, reads not yet taken are dropped."""
    if not threads:
        yield (load(i) for i in range(n_frames))
        return
    with ThreadPoolExecutor(max_workers=READERS) as pool:
        pending = collections.deque(pool.submit(load, j) for j in range(min(ahead, n_frames)))

        def frames() -> Iterator[_Frame]:
            for i in range(n_frames):
                frame = pending.popleft().result()
                if i + ahead < n_frames:
                    pending.append(pool.submit(load, i + ahead))
                yield frame

        try:
            yield frames()
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


SCORE_BATCH = 4096
"""Most seeds scored in one batch (:func:`metrics.seed_scores.score_seeds`): bounds the memory of the
stacked patches while keeping each stack large enough to amortise numpy's per-call cost."""


class _SeedBatch:
    """The sampled seeds of the frames seen so far, scored in batches into the seed table's columns.

    ``add`` takes one frame's seeds with their photo crops and render windows (and the
    leave-one-view-out windows, or None); every :data:`SCORE_BATCH` seeds, and at ``columns``,
    the pending seeds are scored all at once.
    """

    def __init__(self, smooth_sigma_px: float, lovo: bool):
        self.smooth = smooth_sigma_px
        self.lovo = lovo
        self.ident: list[tuple] = []
        self.scores: list[np.ndarray] = []
        self._pending: list[tuple] = []

    def add(self, i: int, fid: str, seeds: list[PatchSample], crops, windows, lovo_windows) -> None:
        for j, s in enumerate(seeds):
            self.ident.append((i, fid, s.instance, s.u, s.v, s.radius_px))
            self._pending.append(
                (crops[j], s.radius_px, windows[j], None if lovo_windows is None else lovo_windows[j])
            )
        if len(self._pending) >= SCORE_BATCH:
            self._flush()

    def _flush(self) -> None:
        if not self._pending:
            return
        crops, radii, windows, lovo = zip(*self._pending)
        sets = [windows, lovo] if self.lovo else [windows]
        cols = score_seeds(crops, radii, sets, self.smooth)
        plain = cols[0]
        lv = (
            cols[1] if self.lovo else SeedColumns(*(np.full(len(crops), np.nan) for _ in SeedColumns._fields))
        )
        self.scores.append(
            np.stack(
                [
                    plain.coverage,
                    plain.mse,
                    plain.ssim,
                    plain.psnr,
                    plain.rel_mse,
                    lv.mse,
                    lv.ssim,
                    lv.psnr,
                    lv.rel_mse,
                ],
                axis=1,
            )
        )
        self._pending = []

    def columns(self) -> dict[str, np.ndarray]:
        """The per-seed columns of :attr:`PanicleScore.seeds` (:data:`SEED_COLUMNS`), empty when no seed."""
        self._flush()
        ident = list(zip(*self.ident)) if self.ident else [[] for _ in range(6)]
        scores = np.concatenate(self.scores) if self.scores else np.zeros((0, 9))
        return {
            "image": np.asarray(ident[0], dtype=np.int64),
            "frame_id": np.asarray(ident[1], dtype=str),
            "seed": np.asarray(ident[2], dtype=np.int64),
            **{c: np.asarray(v, dtype=np.float64) for c, v in zip(SEED_COLUMNS[3:6], ident[3:6])},
            **{c: scores[:, k].copy() for k, c in enumerate(SEED_COLUMNS[6:])},
        }


RENDER_THREADS = 2
"""Views rendered at once, each by its own renderer instance in its own thread, where the back end
allows it (:attr:`metrics.render.Renderer.concurrent_views`): torch releases the GIL in its ops, so a
second core renders while the first culls and decodes; results are taken in frame order."""


def _view_windows(
    renderers: queue.SimpleQueue, cloud: PreparedCloud, camera, T: np.ndarray, seeds, i: int, lovo: bool
) -> tuple[list[Render], list[Render] | None]:
    """The plain and the leave-one-view-out windows of frame i's seeds, by one free renderer (the same
    one for both, so that the held-out render reuses the plain one's projection)."""
    renderer = renderers.get()
    try:
        windows = patch_windows(renderer, cloud, camera, T, seeds)
        return windows, (patch_windows(renderer, cloud, camera, T, seeds, i) if lovo else None)
    finally:
        renderers.put(renderer)


def _score_frames(
    frames: Iterator[_Frame],
    frame_ids: list[str],
    panicle: Any,
    cloud: PreparedCloud,
    poses: np.ndarray,
    renderer: Renderer,
    config: ScoreConfig,
    on_seed: SeedHook | None = None,
) -> dict[str, np.ndarray]:
    """The seed table of every frame, in frame order (frames without a sampled seed add no row).

    With a back end that renders views concurrently, :data:`RENDER_THREADS` views are rendered at
    once (instances like ``renderer``, its per-cloud data built first); the windows, the ``on_seed``
    calls and the table are taken in frame order, so the result does not depend on the threads.
    """
    calib = panicle.calib
    camera = (calib.K_left, int(calib.width), int(calib.height))
    batch = _SeedBatch(config.smooth_sigma_px, config.leave_one_view_out)
    lovo = config.leave_one_view_out
    workers = RENDER_THREADS if renderer.concurrent_views else 1
    renderers: queue.SimpleQueue = queue.SimpleQueue()
    renderers.put(renderer)
    for _ in range(workers - 1):
        renderers.put(get_renderer(config.renderer, point_size=config.point_size, device=config.device))
    renderer.warm(cloud)

    def take(pending: collections.deque) -> None:
        i, frame, job = pending.popleft()
        windows, held_out = job.result() if workers > 1 else job
        if on_seed is not None:
            for j, s in enumerate(frame.seeds):
                on_seed(i, s, frame.photo, windows[j], None if held_out is None else held_out[j])
        batch.add(i, frame_ids[i], frame.seeds, frame.crops, windows, held_out)

    with renderer.threads(config.torch_threads), _render_pool(workers) as pool:
        pending: collections.deque = collections.deque()
        for i, frame in enumerate(frames):
            if not frame.seeds:
                log.debug(
                    "%s frame %s: no seed passed the sampler", getattr(panicle, "id", "?"), frame_ids[i]
                )
                continue
            args = (renderers, cloud, camera, poses[i], frame.seeds, i, lovo)
            pending.append((i, frame, pool.submit(_view_windows, *args) if pool else _view_windows(*args)))
            while len(pending) > workers:
                take(pending)
        while pending:
            take(pending)
    return batch.columns()


@contextlib.contextmanager
def _render_pool(workers: int) -> Iterator[ThreadPoolExecutor | None]:
    """A pool of ``workers`` render threads (None for one: render in the calling thread)."""
    if workers < 2:
        yield None
        return
    with ThreadPoolExecutor(max_workers=workers) as pool:
        try:
            yield pool
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


# ---------------------------------------------------------------- step 3: the seed table and its summary


def _no_seed_error(panicle: Any, n_images: int, sampler: SamplerConfig | FeatureSamplerConfig) -> InputError:
    """The error for a panicle in which no image yielded a seed (or feature), naming the sampler's filters."""
    if isinstance(sampler, FeatureSamplerConfig):
        bound = (
            f"with their whole {sampler.radius_px:g} px circle on the object masks"
            if getattr(panicle, "has_objects", False)
            else f"at least {sampler.radius_px:g} + {CONTEXT_PX} px from the border"
        )
        return InputError(
            f"{_panicle_name(panicle)}: no texture feature passed the sampler in any of {n_images} images "
            f"(Shi-Tomasi corners of at least {sampler.quality_level:g} x the strongest, {bound})"
        )
    return InputError(
        f"{_panicle_name(panicle)}: no seed passed the sampler in any of {n_images} images "
        f"(confidence >= {sampler.min_confidence}, centroid within {sampler.band_frac:.0%} of the width "
        f"from the centre line, patch of +{CONTEXT_PX} px inside the image)"
    )


def _finite_mean(values: np.ndarray) -> float:
    """Mean over the seeds where the value is defined (a flat photo patch has no relative error)."""
    v = values[np.isfinite(values)]
    return panicle_mean(v)


def _summarise(
    panicle: Any, seeds: dict[str, np.ndarray], renderer: Renderer, config: ScoreConfig
) -> PanicleScore:
    """The panicle's scores: means over the seed table (``lovo_*`` only when requested)."""
    lovo = config.leave_one_view_out
    return PanicleScore(
        panicle_id=str(getattr(panicle, "id", "")),
        ab_mse=panicle_mean(seeds["mse"]),
        ab_ssim=panicle_mean(seeds["ssim"]),
        psnr=panicle_mean(seeds["psnr"]),
        n_seeds=len(seeds["image"]),
        n_images=int(np.unique(seeds["image"]).size),
        renderer=renderer.name,
        point_size=renderer.point_size,
        lovo_ab_mse=panicle_mean(seeds["lovo_mse"]) if lovo else None,
        lovo_ab_ssim=panicle_mean(seeds["lovo_ssim"]) if lovo else None,
        lovo_psnr=panicle_mean(seeds["lovo_psnr"]) if lovo else None,
        rel_ab_mse=_finite_mean(seeds["rel_mse"]),
        lovo_rel_ab_mse=_finite_mean(seeds["lovo_rel_mse"]) if lovo else None,
        seeds=seeds,
        config=config,
    )


# ---------------------------------------------------------------- the driver


def score_panicle(
    points: Any,
    colors: Any,
    frame_ids_of_points: Any,
    panicle: Any,
    poses: Any = None,
    config: ScoreConfig | None = None,
    *,
    on_seed: SeedHook | None = None,
) -> PanicleScore:
    """Score a reconstruction of one panicle against its own photos (no ground truth).

    Parameters
    ----------
    points : (n, 3) float, world frame, metres (the cloud being scored).
    colors : (n, 3) uint8 RGB (or float in [0, 1]).
    frame_ids_of_points : (n,) int frame index (position in ``panicle.frames``), or the
        :class:`~reconstruct.io.cloud.Tracks` (the frames that observed each point), of each
        point's source frame, or None (then leave-one-view-out is unavailable).
    panicle : a :class:`reconstruct.io.Panicle` (anything with ``frames``, ``poses``,
        ``calib``, ``has_masks``, ``load_left``, ``load_mask``, ``load_scores``; and
        ``load_object``, where it has object masks: no patch centre is taken off the object).
    poses : (n_frames, 4, 4) camera-to-world poses of the left camera to render with,
        or None = ``panicle.poses`` (the dataset's arm poses).
    config : :class:`ScoreConfig` (default: K = 10, splat renderer, point size 1).
    on_seed : called for every sampled seed as ``on_seed(frame index, seed, photo, window, lovo
        window or None)`` with the render windows already made, so that other comparisons of the
        same patches cost no render (:mod:`bench.experiments.sweep`).

    Raises InputError (a ValueError) for a panicle without seed masks, for inconsistent
    inputs, and when no image yields a single sampled seed.
    """
    config = config or ScoreConfig()
    cloud, P = _prepare_inputs(points, colors, frame_ids_of_points, panicle, poses, config)
    frame_ids = _frame_ids(panicle)
    keep = on_seed is not None
    load = functools.partial(_load_frame, panicle, frame_ids, config.sampler, keep)
    threads = config.prefetch and len(frame_ids) > 1
    ahead = READ_AHEAD_WITH_PHOTOS if keep else len(frame_ids)
    with _frame_reader(load, len(frame_ids), threads, ahead) as frames:
        # the back end (torch) is imported here, while the readers decode the first frames
        renderer = get_renderer(config.renderer, point_size=config.point_size, device=config.device)
        seeds = _score_frames(frames, frame_ids, panicle, cloud, P, renderer, config, on_seed)
    if not seeds["image"].size:
        raise _no_seed_error(panicle, len(frame_ids), config.sampler)
    result = _summarise(panicle, seeds, renderer, config)
    log.info(
        "%s: ab_mse %.4g ab_ssim %.4g over %d seeds in %d images (%s, point size %d)",
        result.panicle_id, result.ab_mse, result.ab_ssim, result.n_seeds, result.n_images,
        renderer.name, renderer.point_size,
    )  # fmt: skip
    return result
