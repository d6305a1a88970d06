"""Training the learned seed segmenter (``panicle train-segmenter DATASET ... --out MODEL``).

Adam with a cosine learning rate over :attr:`TrainConfig.steps` steps of augmented crops
(:mod:`bench.segmenter.data`); the loss is the binary cross-entropy of the foreground and of the
centre map (its peaks weighted up, as they are few) plus the mean absolute error of the distance map
over the seeds. Deterministic for a seed and thread count: one ``numpy.random.Generator`` draws every
crop, ``torch.manual_seed`` the initial weights, and torch's deterministic algorithms are on. Every
:attr:`TrainConfig.checkpoint_every` steps the model, the optimiser and the generator's state are
written to ``MODEL.ckpt`` (a temp file renamed into place); a run started again with the same
settings and data continues from it and ends with the same bytes as an uninterrupted one. The end
writes ``MODEL`` (:func:`reconstruct.segment.learned.save_seednet`) and ``MODEL.json`` (settings,
data, losses, time).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F
from tqdm import tqdm

from bench.segmenter.data import Augment, load_frames, sample_batch
from reconstruct.check import InputError
from reconstruct.io import write_json
from reconstruct.segment.learned import SeedNet, save_seednet, torch_bytes

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "panicle-seednet-checkpoint-1"
"""The ``format`` of a training checkpoint."""


@dataclass(frozen=True)
class TrainConfig:
    """Settings of a training run (recorded in ``MODEL.json``; a checkpoint is reused only with the same)."""

    steps: int = 3000
    """Optimiser steps."""
    batch: int = 12
    """Crops per step."""
    crop_px: int = 96
    """Side of a training crop, pixels (a multiple of 4)."""
    width: int = 8
    """Channels of the network at full resolution (:class:`~reconstruct.segment.learned.SeedNet`)."""
    lr: float = 3e-3
    """Peak learning rate (cosine decay to a twentieth of it)."""
    centre_weight: float = 20.0
    """Extra weight of the centre map's loss on its peaks (weight ``1 + centre_weight * target``)."""
    seed: int = 0
    """Seed of the initial weights and of every crop."""
    threads: int = 2
    """torch threads (results depend on it: recorded)."""
    frame_every: int = 1
    """Use every n-th frame of each panicle."""
    checkpoint_every: int = 250
    """Steps between checkpoints."""

    def __post_init__(self) -> None:
        """Refuse settings that cannot train (:class:`InputError`, one line)."""
        if min(self.steps, self.batch, self.width, self.threads, self.frame_every, self.checkpoint_every) < 1:
            raise InputError("steps, batch, width, threads, frame_every and checkpoint_every must be >= 1")
        if self.crop_px < 16 or self.crop_px % 4:
            raise InputError(f"crop_px must be a multiple of 4 and >= 16; got {self.crop_px}")
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise InputError(f"lr must be a positive number; got {self.lr}")


def _data_key(datasets: Sequence[Path]) -> list[dict]:
    """What the training data is: each dataset's folder name and its ``synth.json`` (or its panicles)."""
    out = []
    for d in datasets:
        d = Path(d)
        synth = d / "synth.json"
        cfg = json.loads(synth.read_text()).get("config") if synth.is_file() else None
        out.append({"dataset": d.name, "synth": cfg})
    return out


def settings_key(cfg: TrainConfig, datasets: Sequence[Path]) -> str:
    """SHA-256 of the settings and the data description: a checkpoint is resumed only under the same."""
    blob = json.dumps({"config": asdict(cfg), "data": _data_key(datasets)}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def loss_terms(logits: torch.Tensor, target: torch.Tensor, centre_weight: float) -> dict[str, torch.Tensor]:
    """The three losses of a batch: ``fg``, ``centre`` and ``distance`` (see the module docstring)."""
    fg, centre, dist = target[:, 0], target[:, 1], target[:, 2]
    l_fg = F.binary_cross_entropy_with_logits(logits[:, 0], fg)
    w = 1.0 + centre_weight * centre
    l_c = (F.binary_cross_entropy_with_logits(logits[:, 1], centre, reduction="none") * w).sum() / w.sum()
    l_d = (torch.abs(torch.sigmoid(logits[:, 2]) - dist) * fg).sum() / fg.sum().clamp(min=1.0)
    return {"fg": l_fg, "centre": l_c, "distance": l_d}


def _lr(cfg: TrainConfig, step: int) -> float:
    """Cosine schedule from ``lr`` to ``lr / 20``."""
    return cfg.lr * (0.05 + 0.95 * 0.5 * (1.0 + math.cos(math.pi * step / cfg.steps)))


def _save_checkpoint(path: Path, model, opt, step: int, rng: np.random.Generator, key: str, losses) -> None:
    tmp = path.with_name(path.name + ".tmp")
    blob = torch_bytes(
        {
            "format": CHECKPOINT_FORMAT,
            "key": key,
            "step": step,
            "model": model.state_dict(),
            "optimiser": opt.state_dict(),
            "rng": json.dumps(rng.bit_generator.state),
            "losses": losses,
        }
    )
    tmp.write_bytes(blob)
    tmp.replace(path)


def train_segmenter(
    datasets: Sequence[Path], out: Path, cfg: TrainConfig | None = None, *, show_progress: bool = True
) -> dict:
    """Train :class:`SeedNet` on the masked frames of ``datasets`` and write ``out`` and ``out.json``.

    Parameters
    ----------
    datasets : sequence of Path, dataset folders with ``masks/`` (``panicle synth``).
    out : Path, the weights file to write; ``out.ckpt`` holds the checkpoint meanwhile.
    cfg : TrainConfig or None, the settings (defaults: the shipped model's).
    show_progress : bool, a progress bar on stderr (when it is a terminal).

    Returns the metadata written to ``out.json``.
    """
    cfg = cfg or TrainConfig()
    out = Path(out)
    if out.parent and not out.parent.is_dir():
        raise InputError(f"{out.parent}: not a folder (the weights file's folder must exist)")
    torch.set_num_threads(cfg.threads)
    torch.use_deterministic_algorithms(True)
    torch.manual_seed(cfg.seed)
    frames = load_frames(datasets, cfg.frame_every)
    key = settings_key(cfg, datasets)
    model = SeedNet(cfg.width)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    rng = np.random.default_rng(cfg.seed)
    step, losses = 0, []
    ckpt = out.with_name(out.name + ".ckpt")
    if ckpt.is_file():
        try:
            state = torch.load(ckpt, map_location="cpu", weights_only=True)
        except Exception:  # a torn or foreign file: start again
            state = None
        if isinstance(state, dict) and state.get("format") == CHECKPOINT_FORMAT and state.get("key") == key:
            model.load_state_dict(state["model"])
            opt.load_state_dict(state["optimiser"])
            rng.bit_generator.state = json.loads(state["rng"])
            step, losses = int(state["step"]), list(state["losses"])
    aug = Augment()
    t0 = time.perf_counter()
    model.train()
    bar = tqdm(
        total=cfg.steps,
        initial=step,
        desc="train-segmenter",
        unit="step",
        disable=None if show_progress else True,
    )
    while step < cfg.steps:
        for g in opt.param_groups:
            g["lr"] = _lr(cfg, step)
        x, y = sample_batch(frames, rng, cfg.batch, cfg.crop_px, aug)
        terms = loss_terms(model(torch.from_numpy(x)), torch.from_numpy(y), cfg.centre_weight)
        loss = terms["fg"] + terms["centre"] + terms["distance"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        losses.append([float(v.detach()) for v in terms.values()])
        bar.update(1)
        bar.set_postfix(loss=f"{float(loss.detach()):.3f}")
        if step % cfg.checkpoint_every == 0 or step == cfg.steps:
            _save_checkpoint(ckpt, model, opt, step, rng, key, losses)
            recent = np.array(losses[-cfg.checkpoint_every :]).mean(axis=0)
            log.info(
                "step %d/%d, %.0f s: loss fg %.4f centre %.4f distance %.4f",
                step,
                cfg.steps,
                time.perf_counter() - t0,
                *recent,
            )
    bar.close()
    model.eval()
    save_seednet(model, out)
    tail = np.array(losses[-min(100, len(losses)) :])
    meta = {
        "weights": out.name,
        "command": "panicle train-segmenter " + " ".join(str(Path(d)) for d in datasets) + f" --out {out}",
        "config": asdict(cfg),
        "data": _data_key(datasets),
        "n_frames": len(frames),
        "n_parameters": int(sum(p.numel() for p in model.parameters())),
        "loss_first": dict(zip(("fg", "centre", "distance"), losses[0])) if losses else None,
        "loss_last_100": dict(zip(("fg", "centre", "distance"), tail.mean(axis=0).tolist()))
        if len(tail)
        else None,
        "seconds_this_run": round(time.perf_counter() - t0, 1),
        "torch": torch.__version__,
    }
    write_json(out.with_name(out.stem + ".json"), meta)
    return meta
