"""Similarity measures (metrics.similarity): SSIM against scikit-image, gradients and Laplacians against
naive loops, PSNR, and the measures' response to blur and shift."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage
from skimage.metrics import structural_similarity

from metrics import scores, similarity
from metrics.similarity import (
    PSNR_CAP_DB,
    gradient_energy,
    gradient_mse,
    laplacian,
    laplacian_ssim,
    psnr,
    relative_gradient_mse,
    ssim,
    ssim_map,
)


def skimage_ssim(a, b, L):
    return structural_similarity(
        a, b, gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=L
    )


def textured(shape=(40, 40), seed=0):
    rng = np.random.default_rng(seed)
    return ndimage.gaussian_filter(rng.normal(size=shape), 1.5)


# ---------------------------------------------------------------- SSIM


def test_ssim_identity():
    x = textured()
    assert ssim(x, x) == 1.0
    assert ssim(np.zeros((20, 20)), np.zeros((20, 20))) == 1.0  # both constant and equal


@pytest.mark.parametrize("shape", [(11, 11), (32, 32), (23, 47)])
@pytest.mark.parametrize("seed", [0, 1])
def test_ssim_matches_skimage(shape, seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=shape)
    b = a + 0.7 * rng.normal(size=shape) - 0.3
    L = max(a.max(), b.max()) - min(a.min(), b.min())
    assert abs(ssim(a, b) - skimage_ssim(a, b, L)) < 1e-6
    assert abs(ssim(a, b, data_range=2.0) - skimage_ssim(a, b, 2.0)) < 1e-6
    _, full = structural_similarity(
        a, b, gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=L, full=True
    )
    assert np.abs(ssim_map(a, b) - full).max() < 1e-9


def test_ssim_errors():
    with pytest.raises(ValueError, match="at least 11x11"):
        ssim(np.zeros((10, 30)), np.ones((10, 30)))
    with pytest.raises(ValueError, match="same shape"):
        ssim(np.zeros((20, 20)), np.zeros((20, 21)))


# ---------------------------------------------------------------- gradient MSE, Laplacian, PSNR


def test_gradient_mse_matches_naive_loop():
    rng = np.random.default_rng(3)
    a, b = rng.random((9, 12)), rng.random((9, 12))
    mask = rng.random((9, 12)) > 0.4

    def grad(f, r, c):  # central differences inside, one-sided at the border, unit spacing
        h, w = f.shape
        gx = (
            (f[r, c + 1] - f[r, c - 1]) / 2
            if 0 < c < w - 1
            else (f[r, 1] - f[r, 0] if c == 0 else f[r, -1] - f[r, -2])
        )
        gy = (
            (f[r + 1, c] - f[r - 1, c]) / 2
            if 0 < r < h - 1
            else (f[1, c] - f[0, c] if r == 0 else f[-1, c] - f[-2, c])
        )
        return gx, gy

    total, n = 0.0, 0
    for r in range(9):
        for c in range(12):
            if mask[r, c]:
                ax, ay = grad(a, r, c)
                bx, by = grad(b, r, c)
                total += (ax - bx) ** 2 + (ay - by) ** 2
                n += 1
    assert gradient_mse(a, b, mask) == pytest.approx(total / n, rel=1e-12)
    assert gradient_mse(a, a) == 0.0
    assert gradient_mse(a, a + 5.0) == pytest.approx(0.0, abs=1e-25)  # gradients ignore offsets


def test_relative_gradient_mse():
    rng = np.random.default_rng(5)
    a, b = textured((20, 24), 1), textured((20, 24), 2)
    mask = rng.random((20, 24)) > 0.3
    # energy: the same error with an all-zero beta (np.gradient of zeros is zero)
    assert gradient_energy(a, mask) == pytest.approx(gradient_mse(a, np.zeros_like(a), mask), rel=1e-14)
    gy, gx = np.gradient(a)
    assert gradient_energy(a, mask) == pytest.approx(float(np.mean((gx**2 + gy**2)[mask])), rel=1e-14)
    assert relative_gradient_mse(a, b, mask) == pytest.approx(
        gradient_mse(a, b, mask) / gradient_energy(a, mask), rel=1e-14
    )
    assert relative_gradient_mse(a, np.full_like(a, 0.7), mask) == pytest.approx(
        1.0, rel=1e-14
    )  # an empty render
    assert relative_gradient_mse(a, a + 0.3, mask) == pytest.approx(0.0, abs=1e-20)
    # dimensionless: scaling the photo's contrast and the render's by the same factor changes nothing
    assert relative_gradient_mse(3 * a, 3 * b, mask) == pytest.approx(
        relative_gradient_mse(a, b, mask), rel=1e-12
    )
    assert math.isnan(
        relative_gradient_mse(np.ones((8, 8)), a[:8, :8])
    )  # a flat photo: nothing to be relative to


def test_laplacian_is_five_point_stencil():
    f = np.random.default_rng(4).random((7, 8))
    lap = laplacian(f)
    for r in range(1, 6):
        for c in range(1, 7):
            assert lap[r, c] == pytest.approx(
                f[r - 1, c] + f[r + 1, c] + f[r, c - 1] + f[r, c + 1] - 4 * f[r, c]
            )


def test_laplacian_ssim_without_mask_is_ssim_of_laplacians():
    a, b = textured(seed=1), textured(seed=2)
    la, lb = laplacian(a), laplacian(b)
    L = max(la.max(), lb.max()) - min(la.min(), lb.min())
    assert laplacian_ssim(a, b) == pytest.approx(skimage_ssim(la, lb, L), abs=1e-9)
    assert laplacian_ssim(a, a) == 1.0
    assert laplacian_ssim(np.ones((20, 20)), np.ones((20, 20)) * 3) == 1.0  # flat: identical Laplacians


def test_laplacian_ssim_averages_the_map_over_the_mask():
    a, b = textured(seed=5), textured(seed=6)
    mask = np.zeros(a.shape, bool)
    mask[12:25, 15:30] = True
    la, lb = laplacian(a), laplacian(b)
    full = ssim_map(la, lb)
    assert laplacian_ssim(a, b, mask) == pytest.approx(full[mask].mean(), abs=1e-12)
    border = np.zeros(a.shape, bool)
    border[:5] = True
    with pytest.raises(ValueError, match="5 px from the patch border"):
        laplacian_ssim(a, b, border)


def shift(img, d):
    return ndimage.shift(img, (0, d), order=1, mode="nearest")


def test_scores_respond_monotonically_to_blur_and_shift():
    x = textured((48, 48), seed=7)
    x = (x - x.min()) / (x.max() - x.min())
    mask = np.zeros(x.shape, bool)
    mask[12:36, 12:36] = True
    mses = [gradient_mse(x, shift(x, d), mask) for d in (0, 0.5, 1.0, 2.0)]
    ssims = [laplacian_ssim(x, shift(x, d), mask) for d in (0, 0.5, 1.0, 2.0)]
    assert mses == sorted(mses) and mses[0] == 0 and len(set(mses)) == 4
    assert ssims == sorted(ssims, reverse=True) and ssims[0] == 1.0
    blur_mse = [gradient_mse(x, ndimage.gaussian_filter(x, s), mask) for s in (0.5, 1.0, 2.0, 4.0)]
    blur_ssim = [laplacian_ssim(x, ndimage.gaussian_filter(x, s), mask) for s in (0.5, 1.0, 2.0, 4.0)]
    assert blur_mse == sorted(blur_mse)
    assert blur_ssim == sorted(blur_ssim, reverse=True)


def test_psnr():
    a = np.zeros((4, 4))
    b = np.full((4, 4), 0.1)
    assert psnr(a, b) == pytest.approx(20.0)  # 10 log10(1 / 0.01)
    assert psnr(a, a) == PSNR_CAP_DB
    mask = np.zeros((4, 4), bool)
    mask[0, 0] = True
    b[1:, :] = 1.0
    assert psnr(a, b, mask) == pytest.approx(20.0)
    with pytest.raises(ValueError, match="mask selects no pixel"):
        psnr(a, b, np.zeros((4, 4), bool))


# ---------------------------------------------------------------- the module's public faces


def test_scores_is_the_stable_name_of_the_measures():
    """``metrics.scores`` (the name in docs/design.md's public API) re-exports metrics.similarity."""
    assert scores.ssim is ssim and scores.laplacian_ssim is laplacian_ssim
    assert all(getattr(scores, name) is getattr(similarity, name) for name in scores.__all__)


def test_similarity_imports_without_torch():
    """The measures are light: importing them (or the metrics package) loads neither torch nor OpenGL."""
    root = Path(__file__).resolve().parents[2]
    code = "import sys, metrics, metrics.similarity, metrics.scores; "
    code += "print('torch' in sys.modules, 'OpenGL' in sys.modules)"
    env = {**os.environ, "PYTHONPATH": str(root)}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]
