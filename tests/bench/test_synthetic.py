"""Synthetic generator: determinism and ground truth checked in closed form against the written files."""

from __future__ import annotations

import csv
import filecmp
import json
import shutil

import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from bench import synthetic as synth
from bench.cli import main
from metrics.patches import luma
from reconstruct import camera as cam
from reconstruct.io import load_dataset, load_panicle


def _tree(root):
    return sorted(p.relative_to(root) for p in root.rglob("*") if p.is_file())


def test_same_seed_gives_identical_bytes(tmp_path):
    cfg = synth.make_config("tiny", 1, seed=7)
    a, b = tmp_path / "a", tmp_path / "b"
    synth.synth_dataset(a, cfg)
    synth.synth_dataset(b, cfg)
    files = _tree(a)
    assert files == _tree(b) and len(files) > 16 * 5
    _, mismatch, errors = filecmp.cmpfiles(a, b, [str(f) for f in files], shallow=False)
    assert mismatch == [] and errors == []
    c = tmp_path / "c"
    synth.synth_dataset(c, synth.make_config("tiny", 1, seed=8))
    assert (a / "p000" / "left" / "000.png").read_bytes() != (c / "p000" / "left" / "000.png").read_bytes()


def _seeds(p):
    return p.load_gt_seeds()


@pytest.mark.parametrize("pid", ["p000", "p001", "p002"])
def test_visible_flag_matches_masks(tiny_dataset, pid):
    """Visible seeds: centre projects into its own instance in >= 1 mask; hidden ones in none."""
    p = load_panicle(tiny_dataset / pid)
    seeds = _seeds(p)
    poses = p.load_gt_poses()
    hits = np.zeros(len(seeds["seed_id"]), dtype=int)
    for fid, T in zip(p.frame_ids, poses):
        mask = p.load_mask(fid)
        uv, z = cam.project_world(seeds["xyz"], p.calib.K_left, T)
        px = np.rint(uv)
        inside = (
            np.isfinite(px).all(1)
            & (px[:, 0] >= 0)
            & (px[:, 0] < p.calib.width)
            & (px[:, 1] >= 0)
            & (px[:, 1] < p.calib.height)
        )
        idx = np.nonzero(inside)[0]
        own = mask[px[idx, 1].astype(int), px[idx, 0].astype(int)] == seeds["seed_id"][idx]
        hits[idx[own]] += 1
    assert np.all(hits[seeds["visible"]] >= 1)
    assert np.all(hits[~seeds["visible"]] == 0)
    assert 0.5 < seeds["visible"].mean() <= 1.0


def test_gt_depth_lands_on_surfaces(tiny_panicle):
    """Seed pixels back-project onto their own seed's ellipsoid shell; stem pixels onto the stem cylinder."""
    p = tiny_panicle
    seeds = _seeds(p)
    info = json.loads((p.root / "gt" / "panicle.json").read_text())
    by_id = {int(s): i for i, s in enumerate(seeds["seed_id"])}
    poses = p.load_gt_poses()
    n_checked = 0
    for k in (0, 5, 11):
        fid = p.frame_ids[k]
        depth = p.load_gt_depth(fid)
        mask = p.load_mask(fid)
        pts_cam, pix = cam.backproject_depth(depth, p.calib.K_left)
        world = cam.transform(poses[k], pts_cam)
        ids = mask[pix[:, 0], pix[:, 1]]
        seed_px = ids > 0
        rows = np.array([by_id[i] for i in ids[seed_px]])
        dist = np.linalg.norm(world[seed_px] - seeds["xyz"][rows], axis=1) / seeds["radius"][rows]
        # semi-axes are 0.86-0.93 r and 1.16 r (equal volume, c = 1.25 a); facets shrink by < 2 %
        assert dist.min() > 0.8 and dist.max() < 1.2
        stem = (~seed_px) & (world[:, 2] < info["z0_m"] - 0.002)
        r_axis = np.linalg.norm(world[stem, :2], axis=1)
        assert stem.sum() > 20
        r_stem = info["stem_radius_m"]
        # the 16-gon stem lies within cos(pi/16) of its radius; the label wraps it at 1.15 r
        assert np.all((r_axis > 0.97 * r_stem) & (r_axis < 1.16 * r_stem))
        n_checked += seed_px.sum()
    assert n_checked > 1000


def test_kinematic_error_is_the_configured_one(tiny_panicle):
    p = tiny_panicle
    cfg = synth.make_config("tiny")
    true = p.load_gt_poses()
    kin = p.poses
    D = np.stack([cam.invert(Tt) @ Tk for Tt, Tk in zip(true, kin)])  # = E @ J_i
    E = np.array(json.loads((p.root / "gt" / "poses_true.json").read_text())["hand_eye_error"])
    assert np.linalg.norm(E[:3, 3]) == pytest.approx(cfg.hand_eye_trans_m, rel=1e-9)
    assert cam.pose_difference(E, np.eye(4))[1] == pytest.approx(cfg.hand_eye_rot_rad, rel=1e-6)
    # per-pose jitter: J_i = E^-1 D_i, spread close to the configured sigma (16 poses x 3 axes)
    J = np.stack([cam.invert(E) @ d for d in D])
    sd_t = J[:, :3, 3].std()
    sd_r = np.stack([cam.rotvec_from_rotation(j[:3, :3]) for j in J]).std()
    assert 0.6 * cfg.jitter_trans_m < sd_t < 1.5 * cfg.jitter_trans_m
    assert 0.6 * cfg.jitter_rot_rad < sd_r < 1.5 * cfg.jitter_rot_rad
    # the kinematic camera centres are a few mm off the truth
    dt = np.array([cam.pose_difference(k, t)[0] for k, t in zip(kin, true)])
    assert np.all(np.abs(dt - cfg.hand_eye_trans_m) < 5 * cfg.jitter_trans_m + 1e-3)


def test_panicles_csv_agrees_with_seeds(tiny_dataset):
    ds = load_dataset(tiny_dataset)
    for pid in ds.panicle_ids:
        row = ds.table[pid]
        with open(tiny_dataset / pid / "gt" / "seeds.csv", newline="") as fh:
            seeds = list(csv.DictReader(fh))
        assert int(row["gt_seed_count"]) == len(seeds)
        assert float(row["gt_seed_weight_g"]) == pytest.approx(
            sum(float(s["mass_mg"]) for s in seeds) / 1000, abs=1e-3
        )
        assert 20 < float(row["gt_seed_weight_g"]) * 1000 / len(seeds) < 35  # ~25 mg a seed


def test_seed_size_in_pixels(tiny_dataset):
    """At every tier a seed spans about 10-20 px."""
    for pid in ("p000", "p001", "p002"):
        info = json.loads((tiny_dataset / pid / "gt" / "panicle.json").read_text())
        assert 9.0 <= info["seed_px_median"] <= 21.0
        assert 100 <= info["n_seeds"] <= 250


def test_scores_list_every_instance(tiny_panicle):
    p = tiny_panicle
    fid = p.frame_ids[3]
    ids = set(np.unique(p.load_mask(fid)).tolist()) - {0}
    assert set(p.load_scores(fid)) == ids and set(p.load_scores(fid).values()) == {1.0}


def test_tier_geometry_has_5cm_spacing():
    for tier in synth.TIERS.values():
        spacing = 2 * tier.ring_radius_m * np.sin(np.pi / (tier.n_views // 2))
        assert spacing == pytest.approx(0.05, rel=0.05)


def _photo_transfer_error(p, j: int, v: int, shifts) -> dict[float, float]:
    """Mean |grey difference| between photo j's GT seed pixels and photo v at their true reprojection
    + (du, 0).

    The geometry is the ground truth (GT depth of frame j, true poses); only pixels that frame v's GT depth
    shows (visible there) count.  Grey levels 0-255, bilinear sampling of photo v.
    """
    K = p.calib.K_left
    G = p.load_gt_poses()
    depth = np.where(p.load_mask(p.frame_ids[j]) > 0, p.load_gt_depth(p.frame_ids[j]), 0)
    pts, pix = cam.backproject_depth(depth, K)
    uv, z = cam.project_world(cam.transform(G[j], pts), K, G[v])
    dv = p.load_gt_depth(p.frame_ids[v])
    ui, vi = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
    ok = (ui >= 2) & (ui < p.calib.width - 2) & (vi >= 2) & (vi < p.calib.height - 2)
    ok[ok] &= np.abs(dv[vi[ok], ui[ok]] - z[ok]) < 2e-4
    assert ok.sum() > 1000
    a = luma(p.load_left(p.frame_ids[j]))[pix[ok, 0], pix[ok, 1]] * 255
    gv = luma(p.load_left(p.frame_ids[v])) * 255
    return {
        du: float(np.mean(np.abs(a - map_coordinates(gv, [uv[ok, 1], uv[ok, 0] + du], order=1))))
        for du in shifts
    }


def test_ambient_lighting_makes_views_photo_consistent(tmp_path, tiny_panicle):
    """Ambient light: true geometry carries one photo onto another down to the sensor noise, best unshifted.

    With the flash the same panicle's seeds look different from each view (their lit side faces the camera),
    so even the true geometry leaves a large difference and a horizontal shift lowers it: the appearance a
    render-based score compares is view-dependent (see ``bench/perf/metric_bias.py``).
    """
    synth.synth_dataset(tmp_path / "amb", synth.make_config("tiny", 1, seed=0, lighting="ambient"))
    amb = load_panicle(tmp_path / "amb" / "p000")
    assert np.array_equal(
        amb.load_gt_depth("000"), tiny_panicle.load_gt_depth("000")
    )  # same geometry, other light
    shifts = (-1.0, -0.5, 0.0, 0.5, 1.0)
    cfg = synth.make_config("tiny")
    noise_floor = (
        2 * cfg.image_noise / np.sqrt(np.pi)
    )  # E|n1 - n2| for n1, n2 ~ N(0, sigma): 2.26 grey levels
    for j, v in ((0, 1), (1, 0), (0, 8)):
        e_amb = _photo_transfer_error(amb, j, v, shifts)
        e_flash = _photo_transfer_error(tiny_panicle, j, v, shifts)
        assert min(e_amb, key=e_amb.get) == 0.0
        assert e_amb[0.0] < 2.0 * noise_floor
        assert e_flash[0.0] > 5 * e_amb[0.0] and min(e_flash, key=e_flash.get) != 0.0
    with pytest.raises(ValueError, match="lighting"):
        synth.make_config("tiny", lighting="sun")


def test_resume_refuses_other_settings(tmp_path, tiny_dataset):
    """Adding to a folder made with other settings fails naming the file; the same settings resume."""
    data = tmp_path / "d"
    shutil.copytree(tiny_dataset, data)
    before = (data / "p000" / "left" / "000.png").read_bytes()
    with pytest.raises(ValueError, match=r"synth\.json.*lighting 'flash', not 'ambient'"):
        synth.synth_dataset(data, synth.make_config("tiny", seed=0, lighting="ambient"))
    with pytest.raises(ValueError, match=r"seed 0, not 1"):
        synth.synth_dataset(data, synth.make_config("tiny", seed=1))
    assert main(["synth", str(data), "--tier", "tiny", "--lighting", "ambient"]) == 2
    synth.synth_dataset(data, synth.make_config("tiny", seed=0))  # the same settings resume a finished folder
    assert main(["synth", str(data), "--tier", "tiny"]) == 0
    # an interrupted folder (no synth.json yet) is checked panicle by panicle
    (data / "synth.json").unlink()
    with pytest.raises(
        ValueError, match=r"p000.gt.panicle\.json: this panicle was rendered with lighting 'flash'"
    ):
        synth.synth_dataset(data, synth.make_config("tiny", seed=0, lighting="ambient"))
    assert (data / "p000" / "left" / "000.png").read_bytes() == before
    synth.synth_dataset(data, synth.make_config("tiny", seed=0))  # same settings: every panicle is kept
    assert (data / "synth.json").is_file() and (data / "p000" / "left" / "000.png").read_bytes() == before


def test_a_run_killed_mid_way_refuses_to_resume_with_another_seed(tmp_path):
    """Issue 20: killed after its first panicle and resumed with --seed 1, synth mixed panicles of two
    seeds under a synth.json naming only the second.  synth.json is written before the first panicle."""
    cfg = synth.make_config("tiny", n_panicles=2, seed=0)

    class Killed(Exception):
        pass

    class Bar:
        def __init__(self, total):
            self.n = 0

        def update(self, n):
            self.n += n
            if self.n > cfg.tier.n_views:  # the first panicle is complete, the second under way
                raise Killed

        def close(self):
            pass

    data = tmp_path / "d"
    with pytest.raises(Killed):
        synth.synth_dataset(data, cfg, progress_factory=Bar)
    assert (data / "p000" / "gt" / "panicle.json").is_file() and not (data / "panicles.csv").exists()
    with pytest.raises(ValueError, match=r"synth\.json.*seed 0, not 1"):
        synth.synth_dataset(data, synth.make_config("tiny", n_panicles=2, seed=1))
    assert main(["synth", str(data), "--tier", "tiny", "--panicles", "2", "--seed", "1"]) == 2
