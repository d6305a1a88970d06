"""End-to-end reconstruction on the tiny tier: every variant runs and writes the run layout; bad input
exits 2."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from bench.cli import main
from reconstruct.config import VARIANT_NAMES, PipelineConfig, variant_config
from reconstruct.count import count_seeds
from reconstruct.frames import frame_clouds
from reconstruct.fuse import fuse, seed_centres
from reconstruct.io import load_panicle, read_cloud


def test_variants_are_configs():
    cfgs = {v: variant_config(v) for v in VARIANT_NAMES}
    assert not cfgs["arm-kinematics"].register.enabled
    assert not cfgs["no-shift"].register.use_shift_search and cfgs["ours"].register.use_shift_search
    assert not cfgs["no-final-opt"].register.use_pose_graph
    assert cfgs["full-cloud-icp"].register.icp_points == "full"
    with pytest.raises(ValueError, match="unknown variant"):
        variant_config("best")


@pytest.fixture(scope="module")
def tiny_run(tiny_dataset, tmp_path_factory):
    run = tmp_path_factory.mktemp("recon") / "run"
    code = main(
        [
            "reconstruct",
            str(tiny_dataset),
            "--out",
            str(run),
            "--panicle",
            "p000",
            "--variant",
            ",".join(VARIANT_NAMES),
        ]
    )
    assert code == 0
    return run


@pytest.mark.slow
def test_every_variant_writes_the_run_layout(tiny_run, tiny_dataset):
    for v in VARIANT_NAMES:
        d = tiny_run / "p000" / v
        for name in (
            "cloud.ply",
            "poses.json",
            "seeds.csv",
            "count.json",
            "score.json",
            "timing.json",
            "run.json",
            "pose_error.json",
            "seed_sites.ply",
            "score_seeds.csv",
        ):
            assert (d / name).is_file(), f"{v}: {name} missing"
        cloud = read_cloud(d / "cloud.ply")
        assert (
            len(cloud.points) > 1000
            and cloud.frame is not None
            and set(np.unique(cloud.frame)) <= set(range(16))
        )
        score = json.loads((d / "score.json").read_text())
        assert 0 < score["ab_mse"] and -1 <= score["ab_ssim"] <= 1 and score["n_seeds"] > 0
        run = json.loads((d / "run.json").read_text())
        assert run["variant"] == v and run["git_commit"] and run["config"]["register"]
    kin = json.loads((tiny_run / "p000" / "arm-kinematics" / "poses.json").read_text())
    prior = json.loads((tiny_dataset / "p000" / "poses.json").read_text())
    assert kin["frames"] == prior["frames"]  # arm-kinematics keeps the kinematic poses as given


@pytest.mark.slow
def test_rerun_skips_finished_units(tiny_run, tiny_dataset, capsys):
    before = (tiny_run / "p000" / "ours" / "run.json").stat().st_mtime_ns
    assert (
        main(
            [
                "reconstruct",
                str(tiny_dataset),
                "--out",
                str(tiny_run),
                "--panicle",
                "p000",
                "--variant",
                "ours",
            ]
        )
        == 0
    )
    assert (tiny_run / "p000" / "ours" / "run.json").stat().st_mtime_ns == before


@pytest.mark.slow
def test_recount_matches_the_pipeline_count(tiny_run, capsys):
    before = json.loads((tiny_run / "p000" / "ours" / "count.json").read_text())
    assert main(["count", str(tiny_run)]) == 0
    after = json.loads((tiny_run / "p000" / "ours" / "count.json").read_text())
    assert after["count"] == before["count"]
    # the hidden-seed completion is recomputed from the folder's files alone, to the same value
    assert after["total_estimate"] == before["total_estimate"] and after["total"]["visible"] == after["count"]
    assert after["total_estimate"] >= after["count"]


def test_missing_right_images_exit_2(tiny_dataset, tmp_path, capsys):
    ds = tmp_path / "ds"
    shutil.copytree(tiny_dataset / "p000", ds / "p000")
    shutil.rmtree(ds / "p000" / "right")
    code = main(["reconstruct", str(ds), "--out", str(tmp_path / "run"), "--no-score"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "right" in err[0]
    assert not (tmp_path / "run").exists() or not list((tmp_path / "run").rglob("cloud.ply"))


def _blank_frames(ds_panicle, frame_ids, what):
    """Overwrite the left images (``what="left"``: no valid disparity) or the seed masks (``"masks"``:
    no seeds)."""
    for fid in frame_ids:
        path = ds_panicle / what / f"{fid}.png"
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        assert cv2.imwrite(str(path), np.zeros_like(img))
        if what == "masks":
            (ds_panicle / "scores" / f"{fid}.json").write_text("{}")


def test_frames_without_depth_or_seeds_are_skipped_with_a_warning(tiny_dataset, tmp_path, caplog):
    ds = tmp_path / "ds"
    shutil.copytree(tiny_dataset / "p000", ds / "p000")
    _blank_frames(ds / "p000", ["003", "011"], "left")
    _blank_frames(ds / "p000", ["006"], "masks")
    with caplog.at_level("WARNING"):
        code = main(["reconstruct", str(ds), "--out", str(tmp_path / "run"), "--no-score"])
    assert code == 0
    text = caplog.text
    assert "frame 003: no valid disparity; frame skipped" in text and "frame 011: no valid disparity" in text
    assert "frame 006: no seeds in this frame" in text
    poses = json.loads((tmp_path / "run" / "p000" / "ours" / "poses.json").read_text())
    assert len(poses["frames"]) == 16  # every frame keeps a pose (skipped ones: their prior)


def test_too_few_usable_frames_exit_2(tiny_dataset, tmp_path, capsys):
    ds = tmp_path / "ds"
    shutil.copytree(tiny_dataset / "p000", ds / "p000")
    _blank_frames(ds / "p000", [f"{i:03d}" for i in range(3, 16)], "left")  # 3 of 16 frames left
    code = main(["reconstruct", str(ds), "--out", str(tmp_path / "run"), "--no-score"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert "only 3 frames with valid depth" in err[0] and "p000" in err[0]
    assert not list((tmp_path / "run").rglob("cloud.ply"))


def test_unknown_panicle_and_variant_exit_2(tiny_dataset, tmp_path, capsys):
    assert main(["reconstruct", str(tiny_dataset), "--out", str(tmp_path / "r"), "--panicle", "nope"]) == 2
    assert main(["reconstruct", str(tiny_dataset), "--out", str(tmp_path / "r"), "--variant", "best"]) == 2
    err = capsys.readouterr().err
    assert "nope" in err and "best" in err


@pytest.mark.slow
def test_count_with_true_poses_is_within_10_percent_of_visible_seeds(tiny_run, tiny_dataset):
    """GT masks, stereo clouds, true poses -> 3D count within 10 % of the GT visible seeds."""
    p = load_panicle(tiny_dataset / "p000")
    frames = frame_clouds(p, PipelineConfig(), cache_dir=tiny_run / "p000" / "_frames")
    true = p.load_gt_poses()
    cloud = fuse(frames, true)
    centres = seed_centres(frames, true)
    n = count_seeds(centres["xyz"], cloud.points[cloud.instance > 0].astype(np.float64)).count
    visible = int(p.load_gt_seeds()["visible"].sum())
    assert abs(n - visible) <= 0.1 * visible


@pytest.mark.slow
def test_monocular_capture_reconstructs_from_depth_maps(tiny_dataset, tmp_path, capsys):
    """No right images + --depth-dir reconstructs; without it the tiny tier's views make no stereo pair."""
    ds = tmp_path / "mono"
    shutil.copytree(tiny_dataset / "p000", ds / "p000", ignore=shutil.ignore_patterns("right"))
    calib = json.loads((ds / "p000" / "calib.json").read_text())
    calib["K_right"] = calib["T_left_right"] = None
    (ds / "p000" / "calib.json").write_text(json.dumps(calib))
    assert main(["reconstruct", str(ds), "--out", str(tmp_path / "r0"), "--no-score"]) == 2
    assert "no two frames make a stereo pair" in capsys.readouterr().err
    assert (
        main(
            [
                "reconstruct",
                str(ds),
                "--out",
                str(tmp_path / "r1"),
                "--no-score",
                "--variant",
                "ours,arm-kinematics",
                "--depth-dir",
                str(ds / "p000" / "gt" / "depth"),
            ]
        )
        == 0
    )
    ours = json.loads((tmp_path / "r1" / "p000" / "ours" / "pose_error.json").read_text())
    kin = json.loads((tmp_path / "r1" / "p000" / "arm-kinematics" / "pose_error.json").read_text())
    assert ours["trans_mm_median"] < 0.2 * kin["trans_mm_median"]  # exact depth: registration works as on GT
