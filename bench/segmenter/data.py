"""Training crops for the learned seed segmenter: the suite's synthetic frames, their exact instance
masks, and augmentation that covers what real photos vary in.

:func:`load_frames` reads every frame with a ``masks/`` file of the given datasets (made by
``panicle synth``, flash or ambient light). :func:`sample_batch` draws a batch of square crops from
one ``numpy.random.Generator`` (so a seed fixes every crop): a frame, a centre on a seed (or, one
time in ten, anywhere), a scale in ±30 %, a rotation, a flip, then the photometric changes of
:class:`Augment` (exposure, white balance, gamma, blur, sensor noise, JPEG). The targets are
:func:`reconstruct.segment.decode.instance_targets` of the warped mask (nearest-neighbour, so ids stay
whole).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

from reconstruct.check import InputError
from reconstruct.io import load_dataset
from reconstruct.segment.decode import instance_targets
from reconstruct.segment.learned import normalise_photo


@dataclass(frozen=True)
class Augment:
    """Ranges of the random changes of a training crop (uniform in each range)."""

    scale: tuple[float, float] = (0.7, 1.3)
    """Zoom of the crop (±30 %)."""
    exposure: tuple[float, float] = (0.45, 1.6)
    """Gain on the linear intensities."""
    white_balance: tuple[float, float] = (0.8, 1.25)
    """Gain per channel."""
    gamma: tuple[float, float] = (0.8, 1.25)
    """Exponent on the intensities in [0, 1]."""
    blur_sigma_px: tuple[float, float] = (0.0, 1.2)
    """Gaussian blur (drawn one time in two)."""
    noise_sigma: tuple[float, float] = (0.0, 0.03)
    """Gaussian sensor noise, fraction of full scale."""
    jpeg_quality: tuple[int, int] = (40, 95)
    """JPEG round trip quality (one time in two)."""


class Frame(NamedTuple):
    """One training frame in memory."""

    image: np.ndarray
    """(h, w, 3) uint8 RGB left image."""
    mask: np.ndarray
    """(h, w) int32 instance ids."""
    seeds: np.ndarray
    """(k, 2) int row, col of the seed pixels (where a crop centre is drawn from)."""
    name: str
    """``<dataset>/<panicle>/<frame>`` for messages."""


def load_frames(datasets: Sequence[Path], every: int = 1) -> list[Frame]:
    """Every ``every``-th frame with a ``masks/`` file of each panicle of each dataset, in order.

    Raises :class:`InputError` naming the dataset when it has no masked frame at all.
    """
    frames: list[Frame] = []
    for d in datasets:
        ds = load_dataset(Path(d))
        n0 = len(frames)
        for pid in ds.panicle_ids:
            p = ds.panicle(pid, require_right=False)
            for fid in p.frame_ids[::every]:
                if not p.mask_path(fid).is_file():
                    continue
                mask = p.load_mask(fid).astype(np.int32)
                seeds = np.argwhere(mask > 0)
                frames.append(Frame(p.load_left(fid), mask, seeds, f"{Path(d).name}/{pid}/{fid}"))
        if len(frames) == n0:
            raise InputError(f"{d}: no frame with a masks/ file to learn from")
    return frames


def _warp(frame: Frame, rng: np.random.Generator, size: int, aug: Augment) -> tuple[np.ndarray, np.ndarray]:
    """A (size, size) crop of a frame's image and mask, centred on a seed (9 times in 10), zoomed,
    rotated and maybe flipped."""
    h, w = frame.mask.shape
    if len(frame.seeds) and rng.random() < 0.9:
        cy, cx = frame.seeds[rng.integers(len(frame.seeds))]
    else:
        cy, cx = rng.integers(h), rng.integers(w)
    zoom = rng.uniform(*aug.scale)
    angle = rng.uniform(0.0, 360.0)
    M = cv2.getRotationMatrix2D((float(cx), float(cy)), angle, zoom)
    M[:, 2] += np.array([size / 2.0 - cx, size / 2.0 - cy])
    img = cv2.warpAffine(frame.image, M, (size, size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    lab = cv2.warpAffine(
        frame.mask.astype(np.float32), M, (size, size), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_REFLECT
    ).astype(np.int32)
    if rng.random() < 0.5:
        img, lab = img[:, ::-1], lab[:, ::-1]
    return np.ascontiguousarray(img), np.ascontiguousarray(lab)


def photometric(img: np.ndarray, rng: np.random.Generator, aug: Augment) -> np.ndarray:
    """(h, w, 3) uint8 of ``img`` with a random exposure, white balance, gamma, blur, noise and JPEG."""
    x = img.astype(np.float32) / 255.0
    x = x * rng.uniform(*aug.exposure) * rng.uniform(*aug.white_balance, size=3).astype(np.float32)
    x = np.clip(x, 0.0, 1.0) ** rng.uniform(*aug.gamma)
    if rng.random() < 0.5:
        s = rng.uniform(*aug.blur_sigma_px)
        if s > 0.05:
            x = cv2.GaussianBlur(x, (0, 0), s)
    x = x + rng.normal(0.0, rng.uniform(*aug.noise_sigma), x.shape).astype(np.float32)
    out = np.clip(np.rint(x * 255.0), 0, 255).astype(np.uint8)
    if rng.random() < 0.5:
        q = int(rng.integers(aug.jpeg_quality[0], aug.jpeg_quality[1] + 1))
        ok, buf = cv2.imencode(".jpg", out[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, q])
        if ok:
            out = cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1]
    return np.ascontiguousarray(out)


def sample_batch(
    frames: Sequence[Frame], rng: np.random.Generator, n: int, size: int, aug: Augment | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` augmented crops: (n, 3, size, size) float32 network inputs and (n, 3, size, size) targets."""
    aug = aug or Augment()
    xs, ys = [], []
    for _ in range(n):
        frame = frames[int(rng.integers(len(frames)))]
        img, lab = _warp(frame, rng, size, aug)
        xs.append(normalise_photo(photometric(img, rng, aug)))
        ys.append(instance_targets(lab))
    return np.stack(xs), np.stack(ys)
