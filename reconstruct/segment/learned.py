"""The learned seed segmenter: a small U-Net (torch, CPU) predicting foreground, seed centres and a
distance map, decoded to instances by :func:`reconstruct.segment.decode.decode_instances`.

The network sees the photo divided by its own bright level (the 99.5th percentile of the brightest
channel), so that a flash and an ambient exposure of the same panicle look alike to it; it learns what
a seed looks like from the suite's synthetic frames and their exact masks (``panicle train-segmenter``,
:mod:`bench.segmenter`). :data:`SHIPPED_WEIGHTS` are the weights committed with the package, with the
command, seed and data that made them and their validation figures in the JSON beside them.

A weights file is ``torch.save`` of ``{"format": WEIGHTS_FORMAT, "width": int, "state_dict": ...}``,
read with ``weights_only=True`` (no code runs on load); a file that is not one, or whose tensors do
not fit, is one :class:`~reconstruct.check.InputError` line naming it.
"""

from __future__ import annotations

import functools
import io
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from reconstruct.check import InputError
from reconstruct.segment.config import Segmentation, SegmentConfig, shipped_weights
from reconstruct.segment.decode import DecodeConfig, decode_instances

WEIGHTS_FORMAT = "panicle-seednet-1"
"""The ``format`` of a weights file."""

SHIPPED_WEIGHTS = shipped_weights()
"""The weights shipped with the package (``reconstruct/segment/weights/seednet.pt``)."""

BRIGHT_PERCENTILE = 99.5
"""The photo is divided by this percentile of its brightest channel (see the module docstring)."""


def _block(c_in: int, c_out: int) -> nn.Sequential:
    """Two 3x3 convolutions, each with batch norm and ReLU."""
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, padding=1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
        nn.Conv2d(c_out, c_out, 3, padding=1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class SeedNet(nn.Module):
    """A three-level U-Net: (n, 3, h, w) normalised RGB in, (n, 3, h, w) logits out (foreground, centre,
    distance); ``h`` and ``w`` multiples of 4. ``width`` channels at full resolution, doubled per level."""

    def __init__(self, width: int = 16):
        super().__init__()
        w = int(width)
        self.width = w
        self.enc1, self.enc2, self.enc3 = _block(3, w), _block(w, 2 * w), _block(2 * w, 4 * w)
        self.dec2, self.dec1 = _block(6 * w, 2 * w), _block(3 * w, w)
        self.head = nn.Conv2d(w, 3, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """The three maps' logits."""
        e1 = self.enc1(x)
        e2 = self.enc2(F.max_pool2d(e1, 2))
        e3 = self.enc3(F.max_pool2d(e2, 2))
        d2 = self.dec2(torch.cat([F.interpolate(e3, scale_factor=2.0, mode="nearest"), e2], 1))
        d1 = self.dec1(torch.cat([F.interpolate(d2, scale_factor=2.0, mode="nearest"), e1], 1))
        return self.head(d1)


def normalise_photo(image: np.ndarray) -> np.ndarray:
    """(3, h, w) float32 network input of an (h, w, 3) uint8 photo (or (h, w) gray): divided by its
    :data:`BRIGHT_PERCENTILE` brightness (at least 1/20 of full scale)."""
    img = np.asarray(image)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] != 3:
        raise InputError(f"image must be (h, w, 3) or (h, w); got shape {img.shape}")
    x = img.astype(np.float32) / 255.0
    level = max(float(np.percentile(x.max(axis=2), BRIGHT_PERCENTILE)), 0.05)
    return np.ascontiguousarray(np.moveaxis(np.minimum(x / level, 2.0), 2, 0))


def torch_bytes(obj) -> bytes:
    """``torch.save`` of ``obj`` into memory: the archive is named ``archive`` whatever file it goes to,
    so that the same object gives the same bytes under any file name."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def save_seednet(model: SeedNet, path: Path) -> None:
    """Write ``model``'s weights to ``path`` (:data:`WEIGHTS_FORMAT`; a temp file renamed into place)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    tmp.write_bytes(torch_bytes({"format": WEIGHTS_FORMAT, "width": model.width, "state_dict": state}))
    tmp.replace(path)


def load_seednet(path: Path | str | None = None) -> SeedNet:
    """The :class:`SeedNet` of a weights file (None = :data:`SHIPPED_WEIGHTS`), in eval mode.

    Raises :class:`InputError` naming the file when it is missing, not a weights file, or its tensors
    do not fit the network it describes.
    """
    return _load(str(Path(path) if path is not None else SHIPPED_WEIGHTS))


@functools.lru_cache(maxsize=4)
def _load(path: str) -> SeedNet:
    """:func:`load_seednet`, cached by path (a frame at a time asks for it)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such weights file (train one with `panicle train-segmenter`)")
    try:
        blob = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises RuntimeError, UnpicklingError, EOFError, ... on a bad file
        raise InputError(f"{p}: not a seed-segmenter weights file ({type(exc).__name__})") from None
    if not isinstance(blob, dict) or blob.get("format") != WEIGHTS_FORMAT:
        raise InputError(f"{p}: not a seed-segmenter weights file (no format {WEIGHTS_FORMAT!r})")
    width = blob.get("width")
    if not isinstance(width, int) or not 1 <= width <= 256:
        raise InputError(f"{p}: bad network width {width!r}")
    model = SeedNet(width)
    try:
        model.load_state_dict(blob["state_dict"], strict=True)
    except (RuntimeError, KeyError, TypeError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"{p}: weights do not fit SeedNet(width={width}) ({first})") from None
    model.eval()
    return model


def predict_maps(model: SeedNet, image: np.ndarray) -> np.ndarray:
    """(3, h, w) float32 probabilities (foreground, centre, distance) of one photo (padded to a multiple
    of 4 by edge replication, cropped back)."""
    x = normalise_photo(image)
    h, w = x.shape[1:]
    ph, pw = (-h) % 4, (-w) % 4
    x = np.pad(x, ((0, 0), (0, ph), (0, pw)), mode="edge")
    with torch.inference_mode():
        y = torch.sigmoid(model(torch.from_numpy(x)[None]))[0, :, :h, :w]
    return y.numpy()


def segment_learned(image_rgb: np.ndarray, config: SegmentConfig | None = None) -> Segmentation:
    """Seed instances of one photo by the learned segmenter (``config.model``, else the shipped weights).

    image_rgb : (h, w, 3) uint8 RGB (or (h, w) gray).
    Returns a :class:`~reconstruct.segment.config.Segmentation` (ids 1..n, confidence per id).
    """
    config = config or SegmentConfig()
    maps = predict_maps(load_seednet(config.model), image_rgb)
    return decode_instances(maps[0], maps[1], maps[2], DecodeConfig())
