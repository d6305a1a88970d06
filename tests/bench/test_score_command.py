"""``panicle score`` and the noise harness on a capture without seed masks (``--sampler features``).

A tiny-tier panicle with its ``masks/`` and ``scores/`` removed stands for a real capture that has
photos, poses and (optionally) object masks but no seed segmentation.  The cloud scored is
back-projected from the ground-truth depth of a few frames, placed with the true poses.
"""

from __future__ import annotations

import csv
import json
import shutil

import cv2
import numpy as np
import pytest
from scipy import ndimage

from bench.cli import build_parser, main
from bench.cli.options import score_config
from metrics.features import FeatureSamplerConfig
from metrics.patches import circle_mask
from metrics.sampler import SamplerConfig
from reconstruct import camera as cam
from reconstruct.io import load_panicle, write_ply


@pytest.fixture(scope="module")
def bare(tiny_dataset, tmp_path_factory):
    """A copy of tiny p000 without masks/ and scores/, and a GT-depth cloud of frames 0, 5, 10 (PLY)."""
    root = tmp_path_factory.mktemp("bare")
    dest = root / "data" / "p000"
    shutil.copytree(tiny_dataset / "p000", dest, ignore=shutil.ignore_patterns("masks", "scores"))
    p = load_panicle(dest)
    T_true = p.load_gt_poses()
    pts, cols, frame = [], [], []
    for i in (0, 5, 10):
        fid = p.frame_ids[i]
        P, pix = cam.backproject_depth(p.load_gt_depth(fid), p.calib.K_left)
        pts.append(cam.transform(T_true[i], P))
        cols.append(p.load_left(fid)[pix[:, 0], pix[:, 1]])
        frame.append(np.full(len(P), i))
    cloud = root / "cloud.ply"
    write_ply(cloud, np.concatenate(pts), np.concatenate(cols), np.concatenate(frame))
    return dest, cloud


def _score(panicle, cloud, out, *extra):
    args = ["score", "--cloud", str(cloud), "--panicle", str(panicle), "--out", str(out)]
    return main(args + ["--poses", str(panicle / "gt" / "poses_true.json"), *extra])


def _rows(out):
    with open(out.with_name(out.stem + "_seeds.csv"), newline="") as fh:
        return list(csv.DictReader(fh))


def test_features_score_a_capture_without_seed_masks(bare, tmp_path):
    panicle, cloud = bare
    out = tmp_path / "score.json"
    assert _score(panicle, cloud, out, "--sampler", "features") == 0
    s = json.loads(out.read_text())
    assert s["sampler"] == "features"
    assert s["config"]["sampler"] == {
        "k": 10,
        "radius_px": 10.0,
        "min_distance_px": 20.0,
        "quality_level": 0.01,
        "block_size": 3,
        "seed": 0,
    }
    assert s["n_seeds"] > 50 and s["n_images"] == 16
    for key in ("ab_mse", "ab_ssim", "psnr", "rel_ab_mse", "lovo_ab_mse", "lovo_ab_ssim"):
        assert np.isfinite(s[key]), key
    rows = _rows(out)
    assert len(rows) == s["n_seeds"] and {r["seed"] for r in rows} == {"0"}
    assert {float(r["radius"]) for r in rows} == {10.0}


def test_seeds_without_masks_is_one_line_that_names_the_feature_sampler(bare, tmp_path, capsys):
    panicle, cloud = bare
    out = tmp_path / "score.json"
    capsys.readouterr()
    assert _score(panicle, cloud, out) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no seed masks" in err and "--sampler features" in err
    assert list(tmp_path.iterdir()) == []


def test_feature_options_apply_to_the_feature_sampler_only(bare, tmp_path, capsys):
    panicle, cloud = bare
    out = tmp_path / "score.json"
    capsys.readouterr()
    assert _score(panicle, cloud, out, "--patch-radius", "6") == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--patch-radius applies to --sampler features" in err
    assert list(tmp_path.iterdir()) == []
    assert _score(panicle, cloud, out, "--sampler", "features", "--patch-radius", "0.5") == 2
    assert "radius_px must be a patch radius >= 1" in capsys.readouterr().err


def test_object_masks_bound_the_feature_patches(bare, tmp_path):
    """Object masks where the GT depth hit the panicle: every circle lies on the object."""
    panicle, cloud = bare
    dest = tmp_path / "p000"
    shutil.copytree(panicle, dest)
    p = load_panicle(dest)
    objects = {fid: p.load_gt_depth(fid) > 0 for fid in p.frame_ids}
    (dest / "object").mkdir()
    for fid, obj in objects.items():
        cv2.imwrite(str(dest / "object" / f"{fid}.png"), obj.astype(np.uint8) * 255)
    out = tmp_path / "score.json"
    extra = ("--sampler", "features", "--patch-radius", "6", "--min-distance", "12", "--k", "5")
    assert _score(dest, cloud, out, *extra) == 0
    s = json.loads(out.read_text())
    assert s["config"]["sampler"]["radius_px"] == 6.0 and s["config"]["sampler"]["min_distance_px"] == 12.0
    assert s["config"]["sampler"]["k"] == 5 and 0 < s["n_seeds"] <= 5 * 16
    assert load_panicle(dest).has_objects
    for r in _rows(out):
        inside = ndimage.binary_erosion(objects[r["frame_id"]], structure=circle_mask(6.0), border_value=0)
        assert inside[int(float(r["v"])), int(float(r["u"]))], r


def test_bad_object_masks_are_one_line_and_leave_nothing(bare, tmp_path, capsys):
    panicle, cloud = bare
    dest = tmp_path / "p000"
    shutil.copytree(panicle, dest)
    (dest / "object").mkdir()
    for fid in load_panicle(panicle).frame_ids:
        cv2.imwrite(str(dest / "object" / f"{fid}.png"), np.full((240, 320), 255, np.uint8))
    runs = tmp_path / "out"
    runs.mkdir()
    cases = [
        ("003.png", lambda f: cv2.imwrite(str(f), np.zeros((24, 32), np.uint8)), "object mask is 32x24"),
        ("004.png", lambda f: cv2.imwrite(str(f), np.zeros((240, 320), np.uint16)), "8-bit single-channel"),
        ("005.png", lambda f: f.unlink(), "missing object mask for frame 005"),
        ("006.png", lambda f: f.write_bytes(f.read_bytes()[:50]), "corrupt PNG"),
    ]
    for name, spoil, message in cases:
        f = dest / "object" / name
        keep = f.read_bytes()
        spoil(f)
        capsys.readouterr()
        assert _score(dest, cloud, runs / "score.json", "--sampler", "features") == 2, name
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"object/{name}" in err and message in err, err
        assert list(runs.iterdir()) == []
        f.write_bytes(keep)


def test_the_noise_harness_takes_the_sampler(bare, tmp_path):
    """`panicle noise --sampler features` scores every unit with texture patches, on a panicle without
    seed masks too; the sampler options reach the noise harness's score config."""
    parser = build_parser()
    args = parser.parse_args(["noise", "DS", "--out", "RUN", "--sampler", "features", "--k", "4"])
    assert score_config(args).sampler == FeatureSamplerConfig(k=4)
    assert score_config(parser.parse_args(["noise", "DS", "--out", "RUN"])).sampler == SamplerConfig()
    panicle, _ = bare
    run = tmp_path / "run"
    cmd = ["noise", str(panicle.parent), "--out", str(run), "--scales", "0,8", "--trials", "1"]
    assert main(cmd + ["--sampler", "features", "--no-lovo"]) == 0
    with open(run / "noise.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [float(r["scale"]) for r in rows] == [0.0, 8.0]
    mse = [float(r["ab_mse"]) for r in rows]
    assert all(np.isfinite(mse)) and all(int(r["n_seeds"]) > 0 for r in rows)
    assert mse[1] > mse[0]  # 3.2 mm and 4 mrad of pose noise: the patches match worse


def test_help_states_the_feature_defaults(capsys):
    """The parser imports no config (``panicle --help`` stays light), so its defaults are text: in step."""
    with pytest.raises(SystemExit):
        main(["score", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    d = FeatureSamplerConfig()
    assert f"--sampler features only; default {d.radius_px:g})" in text
    assert f"--sampler features only; default {d.min_distance_px:g})" in text
    assert f"sampled per image (default {d.k})" in text and d.k == SamplerConfig().k
