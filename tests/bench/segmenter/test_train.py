"""Training the learned segmenter: the same seed gives the same bytes, an interrupted run continues to
them, and bad data is one line."""

from __future__ import annotations

import shutil

import pytest

from bench.cli import main
from bench.segmenter import data as seg_data
from bench.segmenter.train import TrainConfig, train_segmenter
from reconstruct.segment import SegmentConfig
from reconstruct.segment.learned import load_seednet, segment_learned

SMOKE = TrainConfig(steps=4, batch=2, crop_px=32, width=4, threads=1, frame_every=8, checkpoint_every=2)
"""A training run of seconds (make test never trains a real model)."""


def test_same_seed_same_bytes_and_an_interrupted_run_resumes_to_them(tiny_dataset, tmp_path, monkeypatch):
    a, b, c = tmp_path / "a.pt", tmp_path / "b.pt", tmp_path / "c.pt"
    meta = train_segmenter([tiny_dataset], a, SMOKE, show_progress=False)
    train_segmenter([tiny_dataset], b, SMOKE, show_progress=False)
    assert a.read_bytes() == b.read_bytes()
    assert meta["n_frames"] == 3 * 2 and meta["config"]["steps"] == 4 and (tmp_path / "a.json").is_file()
    # interrupted after the checkpoint at step 2: the next run continues from it
    real, calls = seg_data.sample_batch, {"n": 0}

    def stop_at_third(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr("bench.segmenter.train.sample_batch", stop_at_third)
    with pytest.raises(KeyboardInterrupt):
        train_segmenter([tiny_dataset], c, SMOKE, show_progress=False)
    assert not c.exists() and (tmp_path / "c.pt.ckpt").is_file()
    monkeypatch.setattr("bench.segmenter.train.sample_batch", real)
    train_segmenter([tiny_dataset], c, SMOKE, show_progress=False)
    assert c.read_bytes() == a.read_bytes()
    # another seed: other weights; the file loads and segments a frame
    train_segmenter([tiny_dataset], c, TrainConfig(**{**SMOKE.__dict__, "seed": 1}), show_progress=False)
    assert c.read_bytes() != a.read_bytes()
    img = seg_data.load_frames([tiny_dataset], 16)[0].image
    seg = segment_learned(img, SegmentConfig(segmenter="learned", model=str(a)))
    assert seg.mask.shape == img.shape[:2] and set(seg.scores) == set(range(1, seg.mask.max() + 1))
    assert load_seednet(a).width == 4


def test_a_dataset_without_masks_is_one_line(tiny_dataset, tmp_path, capsys):
    data = tmp_path / "data"
    shutil.copytree(tiny_dataset, data)
    for m in data.glob("*/masks"):
        shutil.rmtree(m)
    out = tmp_path / "m.pt"
    assert main(["train-segmenter", str(data), "--out", str(out), "--steps", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no frame with a masks/ file" in err[0] and str(data) in err[0]
    assert not out.exists()


def test_the_cli_trains_and_reports(tiny_dataset, tmp_path, capsys):
    out = tmp_path / "m.pt"
    args = [
        "--steps",
        "2",
        "--batch",
        "2",
        "--crop",
        "32",
        "--width",
        "4",
        "--threads",
        "1",
        "--frame-every",
        "8",
    ]
    assert main(["train-segmenter", str(tiny_dataset), "--out", str(out), *args]) == 0
    assert out.is_file() and "wrote" in capsys.readouterr().out
    assert main(["train-segmenter", str(tiny_dataset), "--out", str(out), "--crop", "30"]) == 2
