"""Units reused only when made the same way: completion records, keys, damaged and stale units."""

from __future__ import annotations

import json
import logging
import os
import shutil
from dataclasses import replace

import numpy as np
import pytest

from bench import experiments
from bench.experiments.reconstruction import read_recon_row
from metrics.panicle_score import ScoreConfig
from metrics.sampler import SamplerConfig
from reconstruct.config import PipelineConfig
from reconstruct.frames import frame_clouds
from reconstruct.io import load_panicle
from reconstruct.units import file_digest, record_problem, unit_key, write_record


def test_a_record_tells_a_finished_intact_unit_from_every_other(tmp_path):
    data = tmp_path / "in.txt"
    data.write_text("input")
    out = tmp_path / "unit" / "a.bin"
    out.parent.mkdir()
    out.write_bytes(b"x" * 100)
    key = unit_key({"k": 3, "cfg": ScoreConfig()}, [data])
    record = out.parent / "unit.record.json"
    assert record_problem(record, key).startswith("not finished")
    write_record(record, key, [out])
    assert record_problem(record, key) is None
    assert json.loads(record.read_text())["files"]["a.bin"]["sha256"] == file_digest(out)
    # other settings, an input changed in place (same size, other time), another input added
    assert unit_key({"k": 4, "cfg": ScoreConfig()}, [data]) != key
    assert unit_key({"k": 3, "cfg": ScoreConfig(smooth_sigma_px=2.0)}, [data]) != key
    st = data.stat()
    os.utime(data, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    assert unit_key({"k": 3, "cfg": ScoreConfig()}, [data]) != key
    assert record_problem(record, unit_key({"k": 4, "cfg": ScoreConfig()}, [data])).startswith(
        "made with other"
    )
    # damaged: truncated, altered in place, removed; a damaged record
    out.write_bytes(b"x" * 99)
    assert "a.bin is damaged" in record_problem(record, key)
    out.write_bytes(b"y" * 100)
    assert "a.bin is damaged" in record_problem(record, key)
    out.unlink()
    assert "a.bin is missing" in record_problem(record, key)
    record.write_text("{not json")
    assert "damaged" in record_problem(record, key)


@pytest.fixture
def p000_run(tiny_dataset, tmp_path):
    """A run folder with p000's stereo clouds (made here: the records name this session's code)."""
    run = tmp_path / "run"
    experiments.prepare_frames(str(tiny_dataset), str(run), "p000", PipelineConfig())
    return run


def _noise(tiny_dataset, run, score):
    experiments.noise_run(tiny_dataset, run, ["p000"], [0.0, 2.0], 1, 7, PipelineConfig(), score)
    return (run / "noise.csv").read_bytes()


def test_a_noise_run_with_other_settings_recomputes(tiny_dataset, p000_run, tmp_path, caplog):
    """Issue 20: a re-run with another --smooth returned the old table byte for byte."""
    a = ScoreConfig(smooth_sigma_px=1.0, sampler=replace(SamplerConfig(), k=10))
    b = replace(a, smooth_sigma_px=2.0)
    first = _noise(tiny_dataset, p000_run, a)
    fresh = tmp_path / "fresh"
    shutil.copytree(p000_run / "p000" / "_frames", fresh / "p000" / "_frames")
    want = _noise(tiny_dataset, fresh, b)
    assert want != first
    with caplog.at_level(logging.WARNING):
        got = _noise(tiny_dataset, p000_run, b)
    assert got == want
    assert "2 finished noise unit(s) cannot be reused" in caplog.text
    assert "made with other settings, inputs or code" in caplog.text
    # the same settings again: reused, silently
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        assert _noise(tiny_dataset, p000_run, b) == want
    assert "cannot be reused" not in caplog.text


def test_a_damaged_or_stale_reconstruction_is_made_again(tiny_dataset, p000_run, caplog):
    """Issue 20: a truncated cloud.ply was kept as finished; a score.json made with other settings
    was kept."""
    score = ScoreConfig(sampler=replace(SamplerConfig(), k=10))

    def run(s):
        return experiments.reconstruct_run(
            tiny_dataset, p000_run, ["p000"], ["ours"], PipelineConfig(), score=s
        )[0]

    unit = p000_run / "p000" / "ours"
    row = run(score)
    cloud, score_json = (unit / "cloud.ply").read_bytes(), (unit / "score.json").read_bytes()
    (unit / "cloud.ply").write_bytes(cloud[: len(cloud) // 2])
    with caplog.at_level(logging.WARNING):
        assert run(score) == row
    assert "cloud.ply is damaged" in caplog.text
    assert (unit / "cloud.ply").read_bytes() == cloud
    other = replace(score, smooth_sigma_px=2.0)
    row2 = run(other)
    assert (unit / "score.json").read_bytes() != score_json and row2["ab_mse"] != row["ab_mse"]
    assert "ab_mse" not in run(None) and not (unit / "score.json").exists()  # no stale score left


def test_stale_or_damaged_frame_clouds_are_made_again(tiny_dataset, p000_run, caplog):
    p = load_panicle(tiny_dataset / "p000")
    cache = p000_run / "p000" / "_frames"
    npz = sorted(cache.rglob("*.npz"))
    ref = [f.read_bytes() for f in npz]
    npz[0].write_bytes(ref[0][:1000])  # truncated
    npz[1].with_suffix(".record.json").write_text('{"key": "other"}')  # made by other code or inputs
    with caplog.at_level(logging.WARNING):
        frames = frame_clouds(p, PipelineConfig(), cache_dir=cache)
    assert "2 cached frame cloud(s) cannot be reused" in caplog.text
    assert [f.read_bytes() for f in npz] == ref
    assert len(frames) == len(p.frame_ids) and all(np.isfinite(f.points).all() for f in frames)


def test_a_low_coverage_score_does_not_enter_the_table(tmp_path):
    """The ablation row of a unit whose render missed most circles has no scores (they cannot rank)."""
    unit = tmp_path / "p000" / "ours"
    unit.mkdir(parents=True)
    (unit / "count.json").write_text(json.dumps({"count": 5, "clusters": 5}))
    base = {"ab_mse": 0.001, "ab_ssim": 0.9, "n_seeds": 40, "mean_coverage": 0.2}
    (unit / "score.json").write_text(json.dumps({**base, "low_coverage": True}))
    row = read_recon_row(unit, "p000", "ours")
    assert row["ab_mse"] is None and row["ab_ssim"] is None and row["count"] == 5
    (unit / "score.json").write_text(json.dumps({**base, "low_coverage": False}))
    assert read_recon_row(unit, "p000", "ours")["ab_mse"] == 0.001
