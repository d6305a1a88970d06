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
``ssim``: to the last bit of the per-patch functions of :mod:`metrics.similarity`, and within 1e-12
of the score's batched values, which sum each circle's mean in another order (both tested).
Higher is better for SSIM and PSNR, lower for MSE (:data:`LOWER_IS_BETTER`).
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy import ndimage
from scipy.ndimage import gaussian_filter

from metrics.patches import luma
from metrics.seed_scores import SMOOTH_TRUNCATE
from metrics.similarity import (
    PSNR_CAP_DB,
    SSIM_K1,
    SSIM_K2,
    SSIM_SIGMA,
    SSIM_TRUNCATE,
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


def _planes(crop: np.ndarray) -> np.ndarray:
    """(4, s, s) float64 planes in [0, 1] of an (s, s, 3) uint8 crop: the grey plane
    (:func:`metrics.patches.luma`), then the three RGB channels."""
    crop = np.asarray(crop)
    rgb = np.moveaxis(crop.astype(np.float64) / 255.0, -1, 0)
    return np.concatenate([luma(crop)[None], rgb])


_PLANES = {"grey": [0], "rgb": [1, 2, 3]}
"""Which of :func:`_planes`' planes each colour compares."""


def _minmax(planes: np.ndarray, circle: np.ndarray) -> np.ndarray:
    """:func:`metrics.patches.normalise` of every plane of a (n, s, s) stack (the same arithmetic)."""
    vals = planes[:, circle]
    lo, hi = vals.min(axis=1), vals.max(axis=1)
    span = hi - lo
    flat = span <= 0
    out = (planes - lo[:, None, None]) / np.where(flat, 1.0, span)[:, None, None]
    out[flat] = 0.0
    return out


def _stack(crop: np.ndarray, circle: np.ndarray) -> np.ndarray:
    """(8, s, s): the planes of every (colour, normalisation) of :data:`_GROUPS`, in that order."""
    planes = _planes(crop)
    by_norm = {"minmax": _minmax(planes, circle), "none": planes}
    return np.concatenate([by_norm[norm][_PLANES[colour]] for colour, norm in _GROUPS])


_GROUPS = tuple(itertools.product(COLOURS, NORMALISATIONS))
"""(colour, normalisation) in :data:`COMBINATIONS`' order; :func:`_stack` holds their planes in turn."""


def _circle_means(stack: np.ndarray, circle: np.ndarray) -> np.ndarray:
    """(n,) mean over the circle of each plane of a (n, s, s) stack, plane by plane: numpy sums a row of a
    2-D array in another order than a 1-D array, and the paper's pair must be the per-patch functions'
    to the bit."""
    return np.array([float(plane[circle].mean()) for plane in stack])


def _laplacian(stack: np.ndarray) -> np.ndarray:
    """:func:`metrics.similarity.laplacian` of every plane of a (n, s, s) stack: scipy's
    ``ndimage.laplace`` sums the second differences along the rows, then the columns (the same
    arithmetic, plane by plane)."""
    out = ndimage.correlate1d(stack, [1.0, -2.0, 1.0], axis=1, mode="nearest")
    out += ndimage.correlate1d(stack, [1.0, -2.0, 1.0], axis=2, mode="nearest")
    return out


def _ssim_means(pairs: list[tuple[np.ndarray, np.ndarray]], circle: np.ndarray) -> np.ndarray:
    """The SSIM map of every pair averaged over the circle, all pairs in one Gaussian filtering of a
    stack of their moment images (the same arithmetic, pair by pair, as
    :func:`metrics.similarity.ssim_map`: the paper's Laplacian SSIM comes out bit for bit).  A pair
    whose images are one and the same constant gives 1."""
    n = len(pairs)
    stack = np.stack([m for a, b in pairs for m in (a, b, a * a, b * b, a * b)])
    xa, xb = stack[0::5], stack[1::5]
    ranges = np.maximum(xa.max(axis=(1, 2)), xb.max(axis=(1, 2))) - np.minimum(
        xa.min(axis=(1, 2)), xb.min(axis=(1, 2))
    )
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
    out = _circle_means(maps, circle)  # pair by pair: the same summation as ssim_map's users
    out[ranges == 0] = 1.0
    return out


def combination_values(
    alpha_crop: np.ndarray, beta_crop: np.ndarray, circle: np.ndarray, smooth: float = 0.0
) -> np.ndarray:
    """(len(COMBINATIONS),) float: every combination of one seed's photo crop α and render crop β.

    alpha_crop, beta_crop : (s, s, 3) uint8 RGB squares around the seed (the score's α square and
        its render window), circle : (s, s) bool, smooth : pre-smoothing sigma, pixels.
    A flat patch gives what the underlying measure gives (:mod:`metrics.similarity`).
    """
    a, b = _stack(alpha_crop, circle), _stack(beta_crop, circle)
    sa, sb = a, b
    if smooth > 0:
        sa = gaussian_filter(a, (0.0, smooth, smooth), mode="nearest", truncate=SMOOTH_TRUNCATE)
        sb = gaussian_filter(b, (0.0, smooth, smooth), mode="nearest", truncate=SMOOTH_TRUNCATE)
    gya, gxa = np.gradient(sa, axis=(1, 2))
    gyb, gxb = np.gradient(sb, axis=(1, 2))
    la, lb = _laplacian(sa), _laplacian(sb)
    direct = {
        "intensity/mse": _circle_means((a - b) ** 2, circle),
        "gradient/mse": _circle_means((gxa - gxb) ** 2 + (gya - gyb) ** 2, circle),
        "laplacian/mse": _circle_means((la - lb) ** 2, circle),
    }
    floor = 10.0 ** (-PSNR_CAP_DB / 10.0)  # metrics.similarity.psnr's, data range 1
    direct["intensity/psnr"] = np.array(
        [float(10.0 * np.log10(1.0 / max(m, floor))) for m in direct["intensity/mse"]]
    )
    pairs = [
        p for k in range(len(a)) for p in ((a[k], b[k]), (gya[k], gyb[k]), (gxa[k], gxb[k]), (la[k], lb[k]))
    ]
    ssims = _ssim_means(pairs, circle).reshape(len(a), 4)
    values: dict[str, float] = {}
    k = 0
    for colour, norm in _GROUPS:
        n = len(_PLANES[colour])
        rows = slice(k, k + n)
        for key, v in direct.items():
            values[f"{colour}/{norm}/{key}"] = float(np.mean(v[rows]))
        acc = {"intensity/ssim": 0.0, "gradient/ssim": 0.0, "laplacian/ssim": 0.0}
        for j in range(k, k + n):  # the plane-by-plane sums of the per-seed reference, in its order
            acc["intensity/ssim"] += 1.0 / n * float(ssims[j, 0])
            acc["gradient/ssim"] += 0.5 / n * float(ssims[j, 1])
            acc["gradient/ssim"] += 0.5 / n * float(ssims[j, 2])
            acc["laplacian/ssim"] += 1.0 / n * float(ssims[j, 3])
        values.update({f"{colour}/{norm}/{key}": v for key, v in acc.items()})
        k += n
    return np.array([values[name] for name in COMBINATIONS], dtype=np.float64)
