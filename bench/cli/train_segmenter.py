"""``panicle train-segmenter``: train the learned seed segmenter on synthetic frames and their masks."""

from __future__ import annotations

import argparse
from dataclasses import fields
from pathlib import Path

from bench.cli.common import EXIT_OK


def run(args: argparse.Namespace) -> int:
    """Train (or continue training) and write MODEL and MODEL.json."""
    from bench.segmenter.train import TrainConfig, train_segmenter

    given = {
        "steps": args.steps,
        "batch": args.batch,
        "crop_px": args.crop,
        "width": args.width,
        "seed": args.seed,
        "threads": args.threads,
        "frame_every": args.frame_every,
    }
    names = {f.name for f in fields(TrainConfig)}
    cfg = TrainConfig(**{k: v for k, v in given.items() if v is not None and k in names})
    meta = train_segmenter([Path(d) for d in args.datasets], Path(args.out), cfg)
    last = meta["loss_last_100"] or {}
    print(
        f"wrote {args.out} ({meta['n_parameters']} parameters, {meta['n_frames']} frames, {cfg.steps} steps; "
        + ", ".join(f"{k} loss {v:.4f}" for k, v in last.items())
        + ")"
    )
    return EXIT_OK
