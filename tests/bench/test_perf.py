"""The benchmarks' own machinery (the benchmarks are run by hand: ``python -m bench.perf.<name>``)."""

from __future__ import annotations

import os

import numpy as np
import pytest

import reconstruct.count as count_pkg
from bench.perf import count as perf_count
from bench.perf import fingerprint


def test_count_benchmark_finds_every_step():
    """Each timed step of count_seeds is a function of reconstruct.count.count3d (guards against renames)."""
    for name in perf_count.STEPS:
        assert perf_count.step_function(name)


def test_timed_steps_time_count_seeds_and_restore_the_functions():
    rng = np.random.default_rng(0)
    seeds = rng.uniform(-0.02, 0.02, (30, 3))
    centres = np.repeat(seeds, 4, axis=0) + rng.normal(0, 2e-4, (120, 3))
    mask = np.repeat(seeds, 40, axis=0) + rng.normal(0, 1e-3, (1200, 3))
    before = {n: perf_count.step_function(n) for n in perf_count.STEPS}
    plain = count_pkg.count_seeds(centres, mask).count
    steps: dict[str, float] = {}
    with perf_count.timed_steps(steps):
        timed = count_pkg.count_seeds(centres, mask).count
    assert timed == plain
    assert set(steps) == set(perf_count.STEPS) and all(t > 0 for t in steps.values())
    after = {n: perf_count.step_function(n) for n in perf_count.STEPS}
    assert after == before


def test_fingerprint_runs_a_moved_module_where_the_code_has_it():
    """A step names a module's paths newest first; the first that imports is run (a revision where a
    parent of the newer path is a plain module, as bench/gate.py was, falls through to the older one)."""
    step = fingerprint.Step(
        "gate",
        ["NEW", "BASE"],
        codes=(0, 1),
        modules=("bench.gate.score_gate.moved", "bench.gate.score_gate"),
    )
    assert fingerprint.command(step, dict(os.environ))[-4:] == ["-m", "bench.gate.score_gate", "NEW", "BASE"]


def test_fingerprint_hashes_a_rewritten_file_again(tmp_path):
    """The tree is hashed after every step; a file rewritten with other content gets its new digest."""
    known: dict = {}
    (tmp_path / "a.json").write_text('{"x": 1, "date": "today"}')
    (tmp_path / "j.xml").write_text('<testsuite time="1.5"/>')
    first = fingerprint.hash_tree(tmp_path, known)
    (tmp_path / "j.xml").write_text('<testsuite time="2.5"/>')  # only its wall time changed
    assert fingerprint.hash_tree(tmp_path, known) == first
    (tmp_path / "a.json").write_text('{"x": 20, "date": "today"}')  # another size: whatever the clock
    assert fingerprint.hash_tree(tmp_path, known)["a.json"] != first["a.json"]
    assert fingerprint.hash_tree(tmp_path) == fingerprint.hash_tree(tmp_path, known)


def test_metric_bias_perturbations_move_each_camera_in_its_own_frame():
    from bench.perf import metric_bias
    from reconstruct import camera as cam

    true = np.stack([cam.look_at([0.3 * np.cos(a), 0.3 * np.sin(a), 0.1], [0, 0, 0]) for a in range(4)])
    got = dict(metric_bias.perturbations(true))
    assert len(got) == 1 + 3 * len(metric_bias.SHIFTS_MM) + len(metric_bias.ROLLS_DEG) + len(
        metric_bias.NOISE_SCALES
    )
    for i, T in enumerate(got["lateral x +0.10 mm"]):  # centre 0.1 mm along the camera's own x axis
        np.testing.assert_allclose(T[:3, 3] - true[i, :3, 3], 1e-4 * true[i, :3, 0], atol=1e-15)
        np.testing.assert_allclose(T[:3, :3], true[i, :3, :3])
    for i, T in enumerate(got["axial -0.30 mm"]):
        np.testing.assert_allclose(T[:3, 3] - true[i, :3, 3], -3e-4 * true[i, :3, 2], atol=1e-15)
    for i, T in enumerate(got["roll +0.05 deg"]):  # same centre and optical axis, x axis turned 0.05 deg
        np.testing.assert_allclose(T[:3, 3], true[i, :3, 3])
        np.testing.assert_allclose(T[:3, 2], true[i, :3, 2], atol=1e-15)
        assert np.degrees(np.arccos(np.clip(T[:3, 0] @ true[i, :3, 0], -1, 1))) == pytest.approx(
            0.05, rel=1e-6
        )


def test_metric_bias_margin_is_how_much_the_best_beats_the_truth():
    from bench.perf import metric_bias

    rows = [{"poses": "true poses", **dict.fromkeys(metric_bias.SCORES, 1.0)}, {"poses": "x"}]
    rows[1].update({k: (0.8 if metric_bias.LOWER_IS_BETTER[k] else 1.2) for k in metric_bias.SCORES})
    best = metric_bias.best_poses(rows)
    for k in metric_bias.SCORES:
        assert best[k]["poses"] == "x" and best[k]["margin"] == pytest.approx(0.2)
    rows[1].update({k: (1.3 if metric_bias.LOWER_IS_BETTER[k] else 0.7) for k in metric_bias.SCORES})
    assert all(b["true_is_best"] and b["margin"] == 0 for b in metric_bias.best_poses(rows).values())


def test_coco_benchmark_reference_writes_the_same_masks_and_is_unbound_after(tmp_path):
    """bench.perf.coco's full-frame reference writes the masks the import writes (so its ratio compares
    the same work), and ``import_coco`` makes its masks its own way again after the block."""
    from bench.perf import coco as perf_coco

    coco = perf_coco.write_case(tmp_path, frames=2, width=320, height=240, instances=40, seed=0)
    _, fast = perf_coco.timed_import(coco, tmp_path / "p000")
    with perf_coco.reference_masks():
        _, reference = perf_coco.timed_import(coco, tmp_path / "p000")
    assert len(fast) == 2 and fast == reference
    assert perf_coco.coco_module._frame_mask is not perf_coco.full_frame_mask


def test_score_profile_times_every_stage_and_restores_the_functions(tiny_panicle):
    """bench.perf.score wraps the functions score_panicle calls: every stage gets time, the score is
    the unwrapped one's, and the functions are the originals afterwards."""
    from types import SimpleNamespace

    import metrics.panicle_score as ps
    from bench.perf import score as perf_score
    from metrics.panicle_score import ScoreConfig, score_panicle
    from metrics.render.splat import SplatRenderer
    from reconstruct.camera import backproject_depth, transform
    from reconstruct.io.dataset import Panicle

    p = tiny_panicle
    poses = p.load_gt_poses()
    pts, cols, frames = [], [], []
    for i, fid in enumerate(p.frame_ids):
        pc, pix = backproject_depth(p.load_gt_depth(fid), p.calib.K_left)
        pts.append(transform(poses[i], pc))
        cols.append(p.load_left(fid)[pix[:, 0], pix[:, 1]])
        frames.append(np.full(len(pc), i))
    cloud = SimpleNamespace(
        points=np.concatenate(pts), colors=np.concatenate(cols), sources=np.concatenate(frames)
    )

    def wrapped():
        return [
            ps.patch_windows,
            ps.score_seeds,
            ps.sample_seeds,
            Panicle.load_left,
            SplatRenderer.device_cloud,
        ]

    before = wrapped()
    cfg = ScoreConfig(leave_one_view_out=True)
    stages, wall, timed = perf_score.profile_stages(p, cloud, cfg)
    assert set(stages) == {name for name, _ in perf_score.STAGES}
    assert all(stages[name] > 0 for name in stages), stages
    assert wall > 0
    assert wrapped() == before
    plain = score_panicle(cloud.points, cloud.colors, cloud.sources, p, None, cfg)
    assert plain.n_seeds > 50
    assert (timed.ab_mse, timed.lovo_ab_ssim) == (plain.ab_mse, plain.lovo_ab_ssim)
    assert perf_score.decode_floor(p) > 0 and perf_score.project_floor(cloud.points, p) > 0


def test_speed_table_divides_each_figure_by_the_floor_of_its_own_run(tmp_path, capsys):
    """bench.perf.table reads the benchmarks' JSON and quotes each time beside its run's own floor."""
    import json

    from bench.perf import table

    score = {
        "views": 85,
        "points": 1_000_000,
        "image": [1440, 1080],
        "floors_s": {"decode": 2.0, "project": 0.3, "read_cloud": 0.1},
        "score_s": [{"source": "png", "case": "lovo", "seconds": 2.5, "n_seeds": 850}],
        "stages_s": {"read": 1.8, "render": 0.6},
        "command_s": 3.0,
        "machine": {
            "platform": "Linux-x",
            "cpus": 2,
            "loadavg_before": [0.1, 0, 0],
            "loadavg_after": [0.9, 0, 0],
        },
        "git_commit": "abcdef0123",
    }
    (tmp_path / "perf_score.json").write_text(json.dumps(score))
    assert table.main(["--results", str(tmp_path), "--score", "perf_score.json"]) == 0
    out = capsys.readouterr()
    assert "| 2.50 | 1.25× decode |" in out.out and "**1.50× decode**" in out.out
    assert "2 cores, load 0.10 → 0.90, commit abcdef0" in out.out
    assert "perf_render.json" in out.err  # absent benchmarks are named, not invented


def test_stereo_benchmark_times_every_part_of_the_pipelines_matching(tiny_panicle):
    """bench.perf.stereo reproduces disparity_in_roi step by step (it exits otherwise), times every part
    once per frame, and records each frame's region inside the image; no timing is asserted."""
    from bench.perf import stereo as perf_stereo

    res = perf_stereo.stereo_parts(tiny_panicle)
    assert list(res["parts_s"]) == list(perf_stereo.PARTS)
    assert all(s >= 0 for s in res["parts_s"].values()) and res["floor_s"] > 0
    assert res["n_frames"] == len(tiny_panicle.frame_ids) == len(res["roi"])
    w, h = tiny_panicle.calib.width, tiny_panicle.calib.height
    for r in res["roi"]:
        assert 0 <= r["rows"][0] < r["rows"][1] <= h and 0 <= r["left_cols"][0] < r["left_cols"][1] <= w


def test_reconstruct_benchmark_rows_add_up_to_the_stages():
    """The table's rows: the floor and decoding first, then the command, its stages and their steps; the
    reconstruction's rest is its stage minus the steps timing.json names."""
    from bench.perf import reconstruct as perf_reconstruct

    timing = {"register_prepare": 5.0, "register_total": 9.0, "register": 9.0, "fuse": 4.0, "count": 2.0}
    res = {"wall_s": 50.0, "stages_s": {"stereo": 20.0, "reconstruct": 25.0}, "timing_s": timing}
    parts = {"floor_s": 40.0, "parts_s": {"decode": 4.0, "sgbm_left": 8.0}, "count2d_s": 1.0}
    rows = dict(perf_reconstruct.share_rows(res, parts))
    assert list(rows)[:3] == [
        "SGBM floor: full frame, 128 d, block 5, 2 threads",
        "PNG decode of the pairs, once",
        "reconstruct, wall (whole command)",
    ]
    assert rows["  start, imports, harness (wall - stages)"] == 5.0
    assert rows["    rest: load clouds, gt errors, write files"] == 25.0 - 9.0 - 4.0 - 2.0
    assert rows["      prepare"] == 5.0 and "      total" not in rows
    assert rows["    sgbm_left (one core, summed)"] == 8.0
