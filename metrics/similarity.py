"""Patch similarity measures: SSIM, gradient MSE, Laplacian SSIM, PSNR.

The paper's per-seed scores (section "3D Reconstruction Metric") compare a
photo patch α with a render patch β, both grayscale and min/max normalised
(:mod:`metrics.patches`):

* ``MSE_ik = (1/N) Σ_pixels |∇α - ∇β|²`` — :func:`gradient_mse`.  ∇ is
  :func:`gradient`: ``numpy.gradient`` (central differences ``(f[i+1] - f[i-1]) / 2``
  inside, one-sided at the array border), unit pixel spacing; ``|·|²`` is the
  sum of the squared x and y differences.  N counts the pixels of the circle.
* ``REL_ik = MSE_ik / ((1/N) Σ_pixels |∇α|²)`` — :func:`relative_gradient_mse`, an
  extra: the gradient error relative to the photo patch's own gradient energy.
  0 is a perfect render, 1 is no better than an empty (flat) render.  The plain
  MSE grows with how textured a capture's seeds are (see ``docs/notes/scoring.md``),
  so only the relative error is comparable between captures.
* ``SSIM_ik = SSIM(L(α), L(β))`` — :func:`laplacian_ssim`.  L is
  :func:`laplacian`, the 5-point stencil ``[[0, 1, 0], [1, -4, 1], [0, 1, 0]]``.

How the seed's circle enters: the patches are squares that hold the circle
plus a context ring (:data:`metrics.patches.CONTEXT_PX`, 6 px = Laplacian
reach 1 + SSIM window reach 5), so every operator is evaluated on the circle's
pixels without touching the square's border.  The MSE averages over the
circle's pixels; the SSIM map (Gaussian window, computed on the whole square)
is averaged over the circle's pixels — the windows around edge pixels see up
to 5 px of context outside the circle, as a window always sees its
neighbourhood.  Without a mask both reduce to the usual whole-image means
(SSIM then drops the 5-pixel border, as Wang et al. and scikit-image do).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from reconstruct.check import InputError, shape_text

SSIM_SIGMA = 1.5
"""Standard deviation of the Gaussian SSIM window, pixels (Wang et al. 2004)."""

SSIM_K1 = 0.01
"""SSIM luminance constant: C1 = (K1 L)^2 with L the data range."""

SSIM_K2 = 0.03
"""SSIM contrast constant: C2 = (K2 L)^2."""

SSIM_TRUNCATE = 3.5
"""Gaussian window truncation in sigmas (scikit-image's): window side 2 * int(3.5 * 1.5 + 0.5) + 1 = 11."""

SSIM_HALF_WINDOW = int(SSIM_TRUNCATE * SSIM_SIGMA + 0.5)
"""Pixels the SSIM window reaches on each side of its centre (5)."""

PSNR_CAP_DB = 100.0
"""PSNR of identical patches (MSE 0), dB: a finite cap instead of inf."""


def _as_pair(a, b, what: str = "images") -> tuple[np.ndarray, np.ndarray]:
    """Two 2-D float64 arrays of one shape (``what`` names them in the message)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.ndim != 2 or a.shape != b.shape:
        raise InputError(
            f"{what} must be two 2-D arrays of the same shape; "
            f"got {shape_text(a.shape)} and {shape_text(b.shape)}"
        )
    return a, b


def _as_mask(mask, shape: tuple[int, int]) -> np.ndarray:
    """A bool mask of ``shape`` selecting at least one pixel (None = every pixel)."""
    if mask is None:
        return np.ones(shape, bool)
    m = np.asarray(mask)
    if m.shape != shape or m.dtype != bool:
        raise InputError(
            f"mask must be a bool array of shape {shape_text(shape)}; got {m.dtype} {shape_text(m.shape)}"
        )
    if not m.any():
        raise InputError("mask selects no pixel")
    return m


def _data_range(a: np.ndarray, b: np.ndarray) -> float:
    """max - min over both images (Laplacians are signed, so not a fixed dtype range)."""
    return float(max(a.max(), b.max()) - min(a.min(), b.min()))


def ssim_map(a, b, *, data_range: float | None = None) -> np.ndarray:
    """Per-pixel SSIM (h, w) float64 with a Gaussian window (σ 1.5, K1 0.01, K2 0.03, population covariance).

    The same map as ``skimage.metrics.structural_similarity(..., gaussian_weights=True,
    sigma=1.5, use_sample_covariance=False, full=True)`` (Gaussian truncated at 3.5 σ,
    reflected borders), computed with one ``scipy.ndimage.gaussian_filter`` call over the
    five moment images.  Values within :data:`SSIM_HALF_WINDOW` pixels of the border are
    not meaningful (the window leaves the image): :func:`ssim` and :func:`laplacian_ssim`
    exclude them.  ``data_range`` None = max - min over both images; it must be > 0.
    """
    a, b = _as_pair(a, b)
    side = 2 * SSIM_HALF_WINDOW + 1
    if min(a.shape) < side:
        raise InputError(
            f"SSIM needs images of at least {side}x{side} pixels (Gaussian window σ {SSIM_SIGMA}); "
            f"got {shape_text(a.shape)}"
        )
    L = _data_range(a, b) if data_range is None else float(data_range)
    if not L > 0:
        raise InputError(f"data_range must be > 0; got {L} (both images constant and equal?)")
    stack = np.stack([a, b, a * a, b * b, a * b])
    ux, uy, uxx, uyy, uxy = ndimage.gaussian_filter(
        stack, sigma=(0.0, SSIM_SIGMA, SSIM_SIGMA), truncate=SSIM_TRUNCATE, mode="reflect"
    )
    vx = uxx - ux * ux  # population (co)variances, as Wang et al.
    vy = uyy - uy * uy
    vxy = uxy - ux * uy
    c1 = (SSIM_K1 * L) ** 2
    c2 = (SSIM_K2 * L) ** 2
    return ((2 * ux * uy + c1) * (2 * vxy + c2)) / ((ux * ux + uy * uy + c1) * (vx + vy + c2))


def ssim(a, b, *, data_range: float | None = None) -> float:
    """Mean SSIM of two 2-D images (Wang et al. 2004).

    Gaussian window σ 1.5, K1 0.01, K2 0.03, population covariance.

    Equals ``skimage.metrics.structural_similarity(a, b, gaussian_weights=True, sigma=1.5,
    use_sample_covariance=False, data_range=L)``: the map averaged without the 5-pixel border.

    Parameters
    ----------
    a, b : (h, w) float arrays, h, w >= 11.
    data_range : L in the SSIM constants; None = max - min over both images.  When both
        images are one and the same constant the range is 0 and the result is 1.0.
    """
    a, b = _as_pair(a, b)
    if data_range is None and _data_range(a, b) == 0:
        return 1.0
    full = ssim_map(a, b, data_range=data_range)
    p = SSIM_HALF_WINDOW
    return float(full[p:-p, p:-p].mean())


def gradient(img) -> tuple[np.ndarray, np.ndarray]:
    """Image gradient ``(d/dy, d/dx)`` of an (h, w) image by ``numpy.gradient`` (central differences).

    Unit pixel spacing; returns two (h, w) float64 arrays: the derivative along the rows, then along
    the columns.
    """
    img = np.asarray(img, dtype=np.float64)
    if img.ndim != 2 or min(img.shape) < 2:
        raise InputError(
            f"gradient needs a 2-D image of at least 2x2 pixels; got shape {shape_text(img.shape)}"
        )
    gy, gx = np.gradient(img)
    return gy, gx


def gradient_mse(alpha, beta, mask=None) -> float:
    """``mean over mask of (∂x α - ∂x β)² + (∂y α - ∂y β)²`` (the paper's per-seed αβ-MSE).

    alpha, beta : (h, w) float patches (normalised intensities).
    mask : (h, w) bool, the pixels averaged over (the seed's circle); None = all.
    """
    a, b = _as_pair(alpha, beta, "alpha and beta")
    m = _as_mask(mask, a.shape)
    ay, ax = gradient(a)
    by, bx = gradient(b)
    d2 = (ax - bx) ** 2 + (ay - by) ** 2
    return float(d2[m].mean())


def gradient_energy(img, mask=None) -> float:
    """``mean over mask of (∂x img)² + (∂y img)²`` with :func:`gradient`: a patch's own gradient energy."""
    a = np.asarray(img, dtype=np.float64)
    m = _as_mask(mask, a.shape)
    gy, gx = gradient(a)
    return float((gx * gx + gy * gy)[m].mean())


def relative_gradient_mse(alpha, beta, mask=None) -> float:
    """:func:`gradient_mse` divided by the photo patch's :func:`gradient_energy` (α's, over the same mask).

    Dimensionless: 0 when the gradients agree, exactly 1 when β is flat (an empty
    render explains none of α's gradients), above 1 when β adds gradients α lacks.
    NaN when α itself is flat over the mask (nothing to be relative to).
    """
    e = gradient_energy(alpha, mask)
    mse = gradient_mse(alpha, beta, mask)
    return mse / e if e > 0 else float("nan")


def laplacian(img) -> np.ndarray:
    """5-point discrete Laplacian ``f[i-1,j] + f[i+1,j] + f[i,j-1] + f[i,j+1] - 4 f[i,j]``.

    Edge pixels are replicated (``mode="nearest"``); (h, w) in, (h, w) float64 out.
    """
    img = np.asarray(img, dtype=np.float64)
    if img.ndim != 2:
        raise InputError(f"laplacian needs a 2-D image; got shape {shape_text(img.shape)}")
    return ndimage.laplace(img, mode="nearest")


def laplacian_ssim(alpha, beta, mask=None, *, data_range: float | None = None) -> float:
    """SSIM of the Laplacians of two patches (the paper's per-seed αβ-SSIM).

    The SSIM map of ``laplacian(alpha)`` and ``laplacian(beta)`` is computed on the whole
    square and averaged over ``mask`` restricted to pixels at least 5 px from the border
    (mask None = the whole interior, i.e. ``ssim(laplacian(alpha), laplacian(beta))``).
    ``data_range`` None = max - min over both Laplacian squares; if that is 0 (both flat)
    the patches' Laplacians are identical and the result is 1.0.
    """
    a, b = _as_pair(alpha, beta, "alpha and beta")
    m = _as_mask(mask, a.shape)
    la, lb = laplacian(a), laplacian(b)
    L = _data_range(la, lb) if data_range is None else float(data_range)
    if L == 0:
        return 1.0
    full = ssim_map(la, lb, data_range=L)
    p = SSIM_HALF_WINDOW
    inner = np.zeros(a.shape, bool)
    inner[p:-p, p:-p] = True
    sel = m & inner
    if not sel.any():
        raise InputError(
            f"mask has no pixel at least {p} px from the patch border; add context around the circle"
        )
    return float(full[sel].mean())


def psnr(alpha, beta, mask=None, *, data_range: float = 1.0) -> float:
    """Peak signal-to-noise ratio ``min(10 log10(L² / MSE), PSNR_CAP_DB)`` in dB over ``mask`` (None = all).

    Intensity (not gradient) MSE; ``data_range`` L = 1 for normalised patches.  Identical
    patches give :data:`PSNR_CAP_DB` rather than inf, so means over seeds stay finite.
    """
    a, b = _as_pair(alpha, beta, "alpha and beta")
    m = _as_mask(mask, a.shape)
    if not data_range > 0:
        raise InputError(f"data_range must be > 0; got {data_range!r}")
    mse = float(((a - b) ** 2)[m].mean())
    floor = float(data_range) ** 2 * 10.0 ** (-PSNR_CAP_DB / 10.0)
    return float(10.0 * np.log10(float(data_range) ** 2 / max(mse, floor)))


# ---------------------------------------------------------------- stacks of patches
#
# The same measures on a stack of n patches of one size, each with its own circle, in one
# vectorised pass (what the score computes: every seed of a panicle at once).  Every operator
# acts plane by plane with the arithmetic of the per-patch function above (scipy filters with
# sigma 0 along the stack axis, numpy.gradient along the two image axes), so the filtered planes
# are those of the per-patch functions to the bit; only the means over each circle are summed in
# another order (a masked sum over the plane instead of the mean of the selected pixels), which
# moves the results by rounding (tests: within 1e-12 of the per-patch functions).


def _as_stack_pair(a, b, masks) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two (n, h, w) float64 stacks of one shape and their (n, h, w) bool masks, each selecting a pixel."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    m = np.asarray(masks)
    if a.ndim != 3 or a.shape != b.shape or m.shape != a.shape or m.dtype != bool:
        raise InputError(
            "stacks must be two (n, h, w) float arrays and an (n, h, w) bool mask of one shape; "
            f"got {shape_text(a.shape)}, {shape_text(b.shape)} and {m.dtype} {shape_text(m.shape)}"
        )
    if a.shape[0] and not m.any(axis=(1, 2)).all():
        raise InputError(f"mask {int(np.flatnonzero(~m.any(axis=(1, 2)))[0])} of the stack selects no pixel")
    return a, b, m


def circle_means(values: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """(n,) mean of each plane of an (n, h, w) stack over its (n, h, w) bool mask (each non-empty)."""
    return np.where(masks, values, 0.0).sum(axis=(1, 2)) / masks.sum(axis=(1, 2))


def gradient_stack(stack: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`gradient` of every plane of an (n, h, w) stack: ``(d/dy, d/dx)``, each (n, h, w)."""
    gy, gx = np.gradient(np.asarray(stack, dtype=np.float64), axis=(1, 2))
    return gy, gx


def laplacian_stack(stack: np.ndarray) -> np.ndarray:
    """:func:`laplacian` of every plane of an (n, h, w) stack.

    scipy's ``ndimage.laplace`` adds the second differences along the rows to those along the
    columns (``mode="nearest"``); the same two 1-D correlations along the stack's image axes.
    """
    stack = np.asarray(stack, dtype=np.float64)
    out = ndimage.correlate1d(stack, [1.0, -2.0, 1.0], axis=1, mode="nearest")
    out += ndimage.correlate1d(stack, [1.0, -2.0, 1.0], axis=2, mode="nearest")
    return out


def stack_ranges(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n,) max - min over both planes of each pair of two (n, h, w) stacks (:func:`ssim_map`'s default)."""
    return np.maximum(a.max(axis=(1, 2)), b.max(axis=(1, 2))) - np.minimum(
        a.min(axis=(1, 2)), b.min(axis=(1, 2))
    )


def ssim_map_stack(a: np.ndarray, b: np.ndarray, data_ranges: np.ndarray) -> np.ndarray:
    """:func:`ssim_map` of every pair of planes of two (n, h, w) stacks, with one data range per pair.

    data_ranges : (n,) L of each pair's SSIM constants.  A pair with L = 0 gets a NaN map (the
    per-patch callers give such pairs 1.0).  One Gaussian filtering of the (n, 5, h, w) stack of
    moment images.
    """
    n = a.shape[0]
    if a.shape[1] < 2 * SSIM_HALF_WINDOW + 1 or a.shape[2] < 2 * SSIM_HALF_WINDOW + 1:
        raise InputError(
            f"SSIM needs patches of at least {2 * SSIM_HALF_WINDOW + 1} pixels a side; "
            f"got {shape_text(a.shape[1:])}"
        )
    moments = np.stack([a, b, a * a, b * b, a * b], axis=1)
    f = ndimage.gaussian_filter(
        moments, sigma=(0.0, 0.0, SSIM_SIGMA, SSIM_SIGMA), truncate=SSIM_TRUNCATE, mode="reflect"
    )
    ux, uy, uxx, uyy, uxy = (f[:, k] for k in range(5))
    L = np.asarray(data_ranges, dtype=np.float64).reshape(n, 1, 1)
    c1 = (SSIM_K1 * L) ** 2
    c2 = (SSIM_K2 * L) ** 2
    vx = uxx - ux * ux
    vy = uyy - uy * uy
    vxy = uxy - ux * uy
    with np.errstate(invalid="ignore", divide="ignore"):
        return ((2 * ux * uy + c1) * (2 * vxy + c2)) / ((ux * ux + uy * uy + c1) * (vx + vy + c2))


def gradient_mse_stack(alpha, beta, masks) -> np.ndarray:
    """(n,) :func:`gradient_mse` of every pair of an (n, h, w) stack over its mask."""
    a, b, m = _as_stack_pair(alpha, beta, masks)
    ay, ax = gradient_stack(a)
    by, bx = gradient_stack(b)
    return circle_means((ax - bx) ** 2 + (ay - by) ** 2, m)


def gradient_energy_stack(stack, masks) -> np.ndarray:
    """(n,) :func:`gradient_energy` of every plane of an (n, h, w) stack over its mask."""
    a, _, m = _as_stack_pair(stack, stack, masks)
    gy, gx = gradient_stack(a)
    return circle_means(gx * gx + gy * gy, m)


def relative_gradient_mse_stack(alpha, beta, masks) -> np.ndarray:
    """(n,) :func:`relative_gradient_mse` of every pair: the gradient MSE over α's gradient energy
    (NaN where α is flat over its mask)."""
    e = gradient_energy_stack(alpha, masks)
    mse = gradient_mse_stack(alpha, beta, masks)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(e > 0, mse / np.where(e > 0, e, 1.0), np.nan)


def laplacian_ssim_stack(alpha, beta, masks) -> np.ndarray:
    """(n,) :func:`laplacian_ssim` of every pair of an (n, h, w) stack over its mask (restricted, as
    there, to the pixels at least :data:`SSIM_HALF_WINDOW` px from the border; data range per pair:
    max - min over both Laplacians; 1.0 where both are flat)."""
    a, b, m = _as_stack_pair(alpha, beta, masks)
    p = SSIM_HALF_WINDOW
    sel = np.zeros_like(m)
    sel[:, p:-p, p:-p] = m[:, p:-p, p:-p]
    empty = ~sel.any(axis=(1, 2))
    if empty.any():
        raise InputError(
            f"mask {int(np.flatnonzero(empty)[0])} of the stack has no pixel at least {p} px from the patch "
            "border; add context around the circle"
        )
    la, lb = laplacian_stack(a), laplacian_stack(b)
    L = stack_ranges(la, lb)
    flat = L == 0
    out = circle_means(ssim_map_stack(la, lb, np.where(flat, 1.0, L)), sel)
    out[flat] = 1.0
    return out


def psnr_stack(alpha, beta, masks, *, data_range: float = 1.0) -> np.ndarray:
    """(n,) :func:`psnr` (dB, capped at :data:`PSNR_CAP_DB`) of every pair of an (n, h, w) stack over
    its mask."""
    a, b, m = _as_stack_pair(alpha, beta, masks)
    if not data_range > 0:
        raise InputError(f"data_range must be > 0; got {data_range!r}")
    mse = circle_means((a - b) ** 2, m)
    floor = float(data_range) ** 2 * 10.0 ** (-PSNR_CAP_DB / 10.0)
    return 10.0 * np.log10(float(data_range) ** 2 / np.maximum(mse, floor))
