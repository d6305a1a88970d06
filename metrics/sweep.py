"""Every patch comparison the paper considered, on one seed's photo and render patches.

The paper chose αβ-MSE on gradients and αβ-SSIM on Laplacians after checking "all combinations of
RGB/grayscale, normalized/unnormalized, and intensity/gradient/Laplacian" against injected pose
noise.  :data:`COMBINATIONS` lists them: colour (``rgb``, ``grey``) × normalisation (``minmax`` per
patch over the circle, ``none``) × representation (``intensity``, ``gradient``, ``laplacian``) ×
comparison (``mse``, ``ssim``), plus PSNR of the intensities for each colour × normalisation.
:func:`combination_values` computes all of them for one seed from the two crops its score already
has (render once, compare many).

Definitions, on the circle's pixels (as :mod:`metrics.similarity`):

* grey is :func:`metrics.patches.luma`; rgb compares each channel and averages the three results;
* ``minmax`` maps the circle's min/max to 0/1 per patch and channel; ``none`` keeps 0-255 as 0-1;
* intensity is the patch; gradient the pair ``(∂x, ∂y)`` (:func:`metrics.similarity.gradient`),
  whose MSE is the mean of ``|∇α - ∇β|²`` and whose SSIM the mean of the two components' SSIMs;
  laplacian is :func:`metrics.similarity.laplacian`;
* the SSIM map (Gaussian window, Wang et al.) is averaged over the circle, with the data range of
  :func:`metrics.similarity.ssim_map`'s default;
* the Gaussian pre-smoothing of :class:`metrics.panicle_score.ScoreConfig` (``smooth``) applies to
  the gradient and Laplacian representations only, as in the score.

So ``grey/minmax/gradient/mse`` is the score's ``mse`` and ``grey/minmax/laplacian/ssim`` its
``ssim``, to the last bit (tested).  Higher is better for SSIM and PSNR, lower for MSE
(:data:`LOWER_IS_BETTER`).
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy import ndimage
from scipy.ndimage import gaussian_filter

from metrics.patches import luma, normalise
from metrics.seed_scores import SMOOTH_TRUNCATE
from metrics.similarity import (
    SSIM_K1,
    SSIM_K2,
    SSIM_SIGMA,
    SSIM_TRUNCATE,
    _data_range,
    gradient,
    gradient_mse,
    laplacian,
    psnr,
)

COLOURS = ("grey", "rgb")
NORMALISATIONS = ("minmax", "none")
REPRESENTATIONS = ("intensity", "gradient", "laplacian")
COMPARISONS = ("mse", "ssim")
COMBINATIONS = tuple(
    "/".join(c) for c in itertools.product(COLOURS, NORMALISATIONS, REPRESENTATIONS, COMPARISONS)
) + tuple(f"{c}/{n}/intensity/psnr" for c in COLOURS for n in NORMALISATIONS)
"""Every combination, named ``colour/normalisation/representation/comparison``."""
PAPER = ("grey/minmax/gradient/mse", "grey/minmax/laplacian/ssim")
"""The paper's two choices."""
LOWER_IS_BETTER = {c: c.endswith("/mse") for c in COMBINATIONS}
"""Which way each combination improves."""


def _channels(crop: np.ndarray, colour: str) -> list[np.ndarray]:
    """The float planes compared, in [0, 1]: one grey plane (:func:`metrics.patches.luma`) or the
    three RGB channels."""
    crop = np.asarray(crop)
    if colour == "grey" or crop.ndim == 2:
        return [luma(crop)]
    return [crop[..., k].astype(np.float64) / 255.0 for k in range(3)]


def _prepare(plane: np.ndarray, circle: np.ndarray, norm: str) -> np.ndarray:
    """A plane normalised as ``norm`` says (:func:`metrics.patches.normalise` for ``minmax``)."""
    return normalise(plane, circle) if norm == "minmax" else plane


def _smooth(plane: np.ndarray, sigma: float) -> np.ndarray:
    return gaussian_filter(plane, sigma, mode="nearest", truncate=SMOOTH_TRUNCATE) if sigma > 0 else plane


def _ssim_means(pairs: list[tuple[np.ndarray, np.ndarray]], circle: np.ndarray) -> np.ndarray:
    """The SSIM map of every pair averaged over the circle, all pairs in one Gaussian filtering of a
    stack of their moment images (the same arithmetic, pair by pair, as
    :func:`metrics.similarity.ssim_map`: the paper's Laplacian SSIM comes out bit for bit).  A pair
    whose images are one and the same constant gives 1."""
    n = len(pairs)
    ranges = np.array([_data_range(a, b) for a, b in pairs], dtype=np.float64)
    stack = np.stack([m for a, b in pairs for m in (a, b, a * a, b * b, a * b)])
    f = ndimage.gaussian_filter(
        stack, sigma=(0.0, SSIM_SIGMA, SSIM_SIGMA), truncate=SSIM_TRUNCATE, mode="reflect"
    )
    f = f.reshape(n, 5, *stack.shape[1:])
    ux, uy, uxx, uyy, uxy = (f[:, k] for k in range(5))
    c1 = ((SSIM_K1 * ranges) ** 2)[:, None, None]
    c2 = ((SSIM_K2 * ranges) ** 2)[:, None, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        vx, vy, vxy = uxx - ux * ux, uyy - uy * uy, uxy - ux * uy
        maps = ((2 * ux * uy + c1) * (2 * vxy + c2)) / ((ux * ux + uy * uy + c1) * (vx + vy + c2))
    out = np.array([m[circle].mean() for m in maps])  # pair by pair: the same summation as ssim_map's users
    out[ranges == 0] = 1.0
    return out


def _plane_values(a: np.ndarray, b: np.ndarray, circle: np.ndarray, smooth: float) -> tuple[dict, list]:
    """The MSE and PSNR values of one plane pair by ``representation/comparison``, and the pairs whose
    SSIM is wanted (``(key, weight, a, b)``); smoothing, gradients and Laplacians are made once."""
    out = {
        "intensity/mse": float(((a - b) ** 2)[circle].mean()),
        "intensity/psnr": psnr(a, b, circle),
    }
    sa, sb = _smooth(a, smooth), _smooth(b, smooth)
    (ax, ay), (bx, by) = gradient(sa), gradient(sb)
    out["gradient/mse"] = gradient_mse(sa, sb, circle)
    la, lb = laplacian(sa), laplacian(sb)
    out["laplacian/mse"] = float(((la - lb) ** 2)[circle].mean())
    wanted = [
        ("intensity/ssim", 1.0, a, b),
        ("gradient/ssim", 0.5, ax, bx),
        ("gradient/ssim", 0.5, ay, by),
        ("laplacian/ssim", 1.0, la, lb),
    ]
    return out, wanted


def combination_values(
    alpha_crop: np.ndarray, beta_crop: np.ndarray, circle: np.ndarray, smooth: float = 0.0
) -> np.ndarray:
    """(len(COMBINATIONS),) float: every combination of one seed's photo crop α and render crop β.

    alpha_crop, beta_crop : (s, s, 3) uint8 RGB squares around the seed (the score's α square and
        its render window), circle : (s, s) bool, smooth : pre-smoothing sigma, pixels.
    A flat patch gives what the underlying measure gives (:mod:`metrics.similarity`).
    """
    sums: dict[str, list[float]] = {}
    requests: list[tuple[str, float]] = []
    pairs: list[tuple[np.ndarray, np.ndarray]] = []
    for colour in COLOURS:
        planes = list(zip(_channels(alpha_crop, colour), _channels(beta_crop, colour)))
        for norm in NORMALISATIONS:
            for a, b in planes:
                direct, wanted = _plane_values(
                    _prepare(a, circle, norm), _prepare(b, circle, norm), circle, smooth
                )
                for key, v in direct.items():
                    sums.setdefault(f"{colour}/{norm}/{key}", []).append(v)
                for key, weight, x, y in wanted:
                    requests.append((f"{colour}/{norm}/{key}", weight / len(planes)))
                    pairs.append((x, y))
    ssim_sums: dict[str, float] = {}
    for (name, weight), v in zip(requests, _ssim_means(pairs, circle)):
        ssim_sums[name] = ssim_sums.get(name, 0.0) + weight * float(v)
    out = np.empty(len(COMBINATIONS), dtype=np.float64)
    for k, name in enumerate(COMBINATIONS):
        out[k] = ssim_sums[name] if name in ssim_sums else float(np.mean(sums[name]))
    return out
