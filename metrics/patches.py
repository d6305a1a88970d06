"""Seed patches: a circle of pixels around a seed, grayscale and min/max normalised.

A patch is the square ``[c - s, c + s]²`` around the integer centre pixel
``c = floor(centre + 1/2)`` with half size ``s = ceil(radius) + CONTEXT_PX``.
The seed's circle is the pixels within ``radius`` of ``c``; the ring of
context around it lets the gradient, the Laplacian and the SSIM window be
evaluated on every circle pixel without reaching the square's border (see
:mod:`metrics.similarity`).

Intensity: ITU-R BT.601 luma ``0.299 R + 0.587 G + 0.114 B`` of the RGB values
/ 255, then min/max normalisation with the minimum and maximum taken over the
circle: the circle spans exactly [0, 1] and the context ring goes through the
same affine map (unclipped, so gradients at the circle's edge stay honest).  A
patch whose circle is constant has no contrast to normalise and becomes all
zeros.

Render patches go through the same function.  Pixels the render leaves empty
are black (value 0 before normalising): a hole in the reconstruction is part
of its failure to reproduce the photo, not something to mask out.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterator
from typing import NamedTuple

import numpy as np

from metrics.similarity import SSIM_HALF_WINDOW
from reconstruct.check import InputError, shape_text

CONTEXT_PX = SSIM_HALF_WINDOW + 1
"""Context ring around the circle, pixels: SSIM window reach (5) + Laplacian reach (1)."""

LUMA_601 = (0.299, 0.587, 0.114)
"""ITU-R BT.601 luma weights for R, G, B."""


class Patch(NamedTuple):
    """A normalised seed patch.

    gray : (2s + 1, 2s + 1) float64, normalised luma (circle in [0, 1]).
    circle : (2s + 1, 2s + 1) bool, the seed's circle.
    origin : (column, row) of the patch's top-left pixel in the image.
    """

    gray: np.ndarray
    circle: np.ndarray
    origin: tuple[int, int]


def luma(image) -> np.ndarray:
    """(h, w) float64 luma in [0, 1] of an (h, w, 3) uint8 RGB image (or an (h, w) uint8 gray one)."""
    img = np.asarray(image)
    if img.dtype != np.uint8 or not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3)):
        raise InputError(f"image must be (h, w, 3) or (h, w) uint8; got {img.dtype} {shape_text(img.shape)}")
    if img.ndim == 2:
        return img.astype(np.float64) / 255.0
    r, g, b = LUMA_601
    f = img.astype(np.float64)
    return (r * f[..., 0] + g * f[..., 1] + b * f[..., 2]) / 255.0


def half_size(radius: float) -> int:
    """Half side s of the square patch holding a circle of ``radius`` px plus the context ring."""
    return int(math.ceil(radius)) + CONTEXT_PX


def centre_pixel(centre) -> tuple[int, int]:
    """Integer pixel (column, row) of a sub-pixel centre (u, v): ``floor(u + 1/2)``, ``floor(v + 1/2)``."""
    u, v = float(centre[0]), float(centre[1])
    return int(math.floor(u + 0.5)), int(math.floor(v + 0.5))


def circle_mask(radius: float) -> np.ndarray:
    """(2s + 1, 2s + 1) bool: pixels within ``radius`` of the centre pixel (s = :func:`half_size`).

    The array is cached and shared, hence read-only.
    """
    return _circle_mask(float(radius))


@functools.lru_cache(maxsize=4096)
def _circle_mask(radius: float) -> np.ndarray:
    """Cached body of :func:`circle_mask` (read-only, since every caller shares the array)."""
    s = half_size(radius)
    yy, xx = np.mgrid[-s : s + 1, -s : s + 1]
    out = xx * xx + yy * yy <= radius * radius
    out.flags.writeable = False
    return out


def patch_fits(centre, radius: float, width: int, height: int) -> bool:
    """Whether the square patch of a seed lies inside a width x height image."""
    x, y = centre_pixel(centre)
    s = half_size(radius)
    return x - s >= 0 and y - s >= 0 and x + s < width and y + s < height


def normalise(gray: np.ndarray, circle: np.ndarray) -> np.ndarray:
    """Affine map taking the circle's min/max to 0/1 (all zeros when the circle is constant)."""
    vals = gray[circle]
    lo, hi = float(vals.min()), float(vals.max())
    if hi <= lo:
        return np.zeros_like(gray)
    return (gray - lo) / (hi - lo)


def cut_crop(image, centre, radius: float) -> tuple[np.ndarray, tuple[int, int]]:
    """The raw square crop of a seed's patch (no grey conversion) and its origin (column, row).

    image : (h, w, 3) or (h, w) uint8; centre : (u, v) sub-pixel seed centre; radius : px, > 0.
    The crop is a view of ``image``, (2s + 1, 2s + 1[, 3]) with s = :func:`half_size`.
    Raises InputError when the square leaves the image (the sampler skips such seeds).
    """
    if not (radius > 0 and math.isfinite(radius)):
        raise InputError(f"radius must be a positive number of pixels; got {radius!r}")
    img = np.asarray(image)
    h, w = img.shape[:2]
    if not patch_fits(centre, radius, w, h):
        raise InputError(
            f"patch of radius {radius:.1f} px (+{CONTEXT_PX} px context) at "
            f"{tuple(float(c) for c in centre)} leaves the {w}x{h} image"
        )
    x, y = centre_pixel(centre)
    s = half_size(radius)
    return img[y - s : y + s + 1, x - s : x + s + 1], (x - s, y - s)


def cut_patch(image, centre, radius: float) -> Patch:
    """Cut, grayscale and normalise the patch of a seed.

    Parameters
    ----------
    image : (h, w, 3) uint8 RGB (photo or render; black = empty render pixel), or (h, w) uint8.
    centre : (u, v) sub-pixel seed centre (OpenCV pixel coordinates).
    radius : circle radius in pixels, > 0.

    Raises InputError when the square leaves the image (the sampler skips such seeds).
    """
    crop, origin = cut_crop(image, centre, radius)
    return patch_from_crop(crop, radius, origin)


def patch_from_crop(crop, radius: float, origin: tuple[int, int] = (0, 0)) -> Patch:
    """Normalised patch from an already cut (2s + 1)-square crop (e.g. a window from ``render_patches``)."""
    circle = circle_mask(radius)
    crop = np.asarray(crop)
    if crop.shape[:2] != circle.shape:
        raise InputError(
            f"crop must be {shape_text(circle.shape)} for radius {radius}; got {shape_text(crop.shape[:2])}"
        )
    return Patch(normalise(luma(crop), circle), circle, (int(origin[0]), int(origin[1])))


def luma_stack(crops) -> np.ndarray:
    """(n, h, w) float64 :func:`luma` of an (n, h, w, 3) uint8 stack of RGB crops (the same arithmetic)."""
    img = np.asarray(crops)
    if img.dtype != np.uint8 or img.ndim != 4 or img.shape[3] != 3:
        raise InputError(f"crops must be (n, h, w, 3) uint8; got {img.dtype} {shape_text(img.shape)}")
    r, g, b = LUMA_601
    f = img.astype(np.float64)
    return (r * f[..., 0] + g * f[..., 1] + b * f[..., 2]) / 255.0


def normalise_stack(gray: np.ndarray, circles: np.ndarray) -> np.ndarray:
    """:func:`normalise` of every plane of an (n, h, w) stack with its own (n, h, w) circle (each
    non-empty): the same affine map, all zeros where a circle is constant."""
    lo = np.where(circles, gray, np.inf).min(axis=(1, 2))
    hi = np.where(circles, gray, -np.inf).max(axis=(1, 2))
    flat = hi <= lo
    out = (gray - lo[:, None, None]) / np.where(flat, 1.0, hi - lo)[:, None, None]
    out[flat] = 0.0
    return out


def size_groups(crops, radii) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """The seeds of equal patch size, for scoring them as stacks: ``(indices, circles)`` per size.

    crops : n square crops (2s + 1 a side, s = :func:`half_size` of each radius); radii : n circle
    radii, pixels.  indices : (m,) int64 positions of one size's seeds, ascending; circles : (m, 2s + 1,
    2s + 1) bool, their circles.  A crop whose side is not its radius's patch is an :class:`InputError`.
    """
    sides = np.array([np.shape(c)[0] for c in crops], dtype=np.int64)
    for side in np.unique(sides):
        idx = np.flatnonzero(sides == side)
        circles = np.stack([circle_mask(float(radii[j])) for j in idx])
        if circles.shape[1] != side:
            raise InputError(
                f"crop of side {side} px does not hold the circle of radius {float(radii[idx[0]])} px "
                f"(side {circles.shape[1]})"
            )
        yield idx, circles
