"""Write a synthetic dataset: one folder per panicle in dataset format v1, plus its ground truth in ``gt/``.

:func:`synth_panicle` runs the stages for one panicle (botany, mesh, rig, kinematic poses, photos
and ray-cast truth) and writes its files; :func:`synth_dataset` does that for every panicle,
keeps the panicles an interrupted run completed, and writes ``panicles.csv`` and ``synth.json``.

Everything random is drawn from ``numpy.random.default_rng`` generators spawned from
``SeedSequence([seed, panicle_index])``, one each for geometry, texture, poses and sensor noise:
the same seed gives the same bytes, and a panicle does not depend on the others.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import numpy as np

from bench.synthetic.botany import PanicleModel, build_panicle
from bench.synthetic.config import VARIETIES, SynthConfig, Tier, Variety
from bench.synthetic.mesh import SceneMesh, build_scene_mesh, stem_radius
from bench.synthetic.rig import KinematicPoses, Rig, kinematic_poses, make_rig
from bench.synthetic.views import centres_seen, raycast_views, render_views
from reconstruct.check import InputError
from reconstruct.io import dumps_json, write_json, write_npy, write_png, write_poses, write_text

_PANICLES_COLUMNS = ["panicle_id", "variety", "gt_seed_count", "gt_seed_weight_g"]
"""Columns of ``panicles.csv``."""

_SEEDS_COLUMNS = ["seed_id", "x", "y", "z", "radius", "mass_mg", "visible"]
"""Columns of ``gt/seeds.csv``."""


def frame_id(i: int) -> str:
    """The id (file stem) of frame ``i``: ``000``, ``001``, ..."""
    return f"{i:03d}"


def _panicle_id(i: int) -> str:
    """The id (folder name) of panicle ``i``: ``p000``, ``p001``, ..."""
    return f"p{i:03d}"


def synth_panicle(
    root: Path, index: int, config: SynthConfig, progress: Callable[[], None] | None = None
) -> dict:
    """Generate panicle ``index`` into ``root/<panicle_id>``; returns its panicles.csv row.

    Parameters
    ----------
    root : the dataset folder.
    index : the panicle's index (its id is ``p{index:03d}``; its generators are seeded with it).
    config : the dataset's settings.
    progress : called once per rendered pose.

    ``gt/panicle.json`` is written last, so its presence marks a complete panicle.
    """
    ss = np.random.SeedSequence([config.seed, index])
    rng_geom, rng_tex, rng_pose, rng_noise = (np.random.default_rng(s) for s in ss.spawn(4))
    variety, target = _draw_variety(rng_geom, config.tier, index)
    model = build_panicle(rng_geom, config.tier, variety, target)
    mesh = build_scene_mesh(rng_tex, model, config.seed_subdivisions)
    rig = make_rig(config.tier, model)
    kin = kinematic_poses(rng_pose, rig.poses_true, config)
    pid = _panicle_id(index)
    out = root / pid
    ids = [frame_id(i) for i in range(len(rig.poses_true))]
    seen, seed_px = _write_views(out, ids, model, mesh, rig, config, rng_noise, progress)
    _write_calibration_and_poses(out, ids, rig, kin)
    write_text(out / "gt" / "seeds.csv", _seeds_csv(model, seen))
    weight_g = float(np.round(model.seeds_mass_mg.sum() / 1000.0, 4))
    info = _panicle_info(model, target, seen, weight_g, seed_px, config)
    write_json(out / "gt" / "panicle.json", info)
    return _panicles_row(pid, variety.name, len(model.seeds_xyz), weight_g)


def _draw_variety(rng_geom: np.random.Generator, tier: Tier, index: int) -> tuple[Variety, int]:
    """The panicle's variety and target seed count, the first draws of its geometry generator.

    The paper tier cycles through the varieties (panicle i is variety ``i % 10``, ten of each on
    its 100 panicles); other tiers draw one.
    """
    variety = (
        VARIETIES[index % len(VARIETIES)]
        if tier.name == "paper"
        else VARIETIES[int(rng_geom.integers(len(VARIETIES)))]
    )
    target = int(rng_geom.integers(tier.seeds_range[0], tier.seeds_range[1] + 1))
    return variety, target


def _write_views(
    out: Path,
    ids: list[str],
    model: PanicleModel,
    mesh: SceneMesh,
    rig: Rig,
    config: SynthConfig,
    rng_noise: np.random.Generator,
    progress: Callable[[], None] | None,
) -> tuple[np.ndarray, list[float]]:
    """Write every frame's photos, mask, scores and depth.

    Returns ``(seen, seed_px)``: (n,) bool, the seeds whose centre is seen in some left view
    (:func:`centres_seen`), and the equivalent diameters (pixels) of the larger instances of every mask.
    """
    seen = np.zeros(len(model.seeds_xyz), dtype=bool)
    seed_px: list[float] = []
    photos = render_views(mesh, rig, config.light_intensity, progress, config.lighting, config.ambient_level)
    truth = raycast_views(mesh, rig.K, rig.poses_true, rig.width, rig.height)
    for i, ((left, right), (mask, depth)) in enumerate(zip(photos, truth)):
        fid = ids[i]
        for side, img in (("left", left), ("right", right)):
            noisy = img + rng_noise.normal(0, config.image_noise, size=img.shape)
            write_png(out / side / f"{fid}.png", np.clip(np.rint(noisy), 0, 255).astype(np.uint8))
        write_png(out / "masks" / f"{fid}.png", mask.astype(np.uint16))
        present, diameters = _instances(mask)
        seed_px.extend(diameters)
        write_json(out / "scores" / f"{fid}.json", {str(int(k)): 1.0 for k in present})
        write_npy(out / "gt" / "depth" / f"{fid}.npy", depth)
        seen |= centres_seen(model.seeds_xyz, rig.K, rig.poses_true[i], mask)
    return seen, seed_px


def _instances(mask: np.ndarray) -> tuple[np.ndarray, list[float]]:
    """Seed ids in ``mask`` (h, w), and the equivalent diameters (pixels) of the larger ones.

    Only instances of at least half the 90th-percentile area count towards the size, so that seeds
    cut by occlusion or the image border do not pull the median seed size down.
    """
    present, areas = np.unique(mask, return_counts=True)
    areas = areas[present > 0]
    present = present[present > 0]
    if not len(areas):
        return present, []
    return present, (2.0 * np.sqrt(areas[areas >= 0.5 * np.percentile(areas, 90)] / np.pi)).tolist()


def _write_calibration_and_poses(out: Path, ids: list[str], rig: Rig, kin: KinematicPoses) -> None:
    """Write ``calib.json``, the arm's ``poses.json`` and ``gt/poses_true.json`` (with the hand-eye error)."""
    calib = {
        "width": rig.width,
        "height": rig.height,
        "K_left": rig.K.tolist(),
        "K_right": rig.K.tolist(),
        "T_left_right": rig.T_left_right.tolist(),
    }
    write_json(out / "calib.json", calib)
    write_poses(out / "poses.json", ids, kin.poses)
    extra = {"hand_eye_error": kin.hand_eye_error.tolist()}
    write_poses(out / "gt" / "poses_true.json", ids, rig.poses_true, extra=extra)


def _seeds_csv(model: PanicleModel, seen: np.ndarray) -> str:
    """Text of ``gt/seeds.csv``: one row per seed, coordinates as ``repr`` (exact round trip)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(_SEEDS_COLUMNS)
    for k in range(len(model.seeds_xyz)):
        x, y, zz = model.seeds_xyz[k]
        w.writerow(
            [
                k + 1,
                repr(float(x)),
                repr(float(y)),
                repr(float(zz)),
                repr(float(model.seeds_radius[k])),
                f"{model.seeds_mass_mg[k]:.4f}",
                int(seen[k]),
            ]
        )
    return buf.getvalue()


def _panicle_info(
    model: PanicleModel,
    target: int,
    seen: np.ndarray,
    weight_g: float,
    seed_px: list[float],
    config: SynthConfig,
) -> dict:
    """Contents of ``gt/panicle.json``: the panicle's variety, envelope, counts and settings."""
    return {
        "variety": model.variety.name,
        "shape": model.variety.shape,
        "height_m": model.height,
        "radius_m": model.radius,
        "n_seeds": len(model.seeds_xyz),
        "n_visible": int(seen.sum()),
        "seed_weight_g": weight_g,
        "label": model.label_text,
        "target_seeds": target,
        "z0_m": model.z0,
        "stem_radius_m": stem_radius(model),
        "seed_px_median": float(np.median(seed_px)) if seed_px else 0.0,
        "lighting": config.lighting,
    }


def _panicles_row(pid: str, variety: str, n_seeds: int, weight_g: float) -> dict:
    """One row of ``panicles.csv``."""
    return {
        "panicle_id": pid,
        "variety": variety,
        "gt_seed_count": n_seeds,
        "gt_seed_weight_g": f"{weight_g:.4f}",
    }


def _synth_record(config: SynthConfig) -> dict:
    """The config as ``synth.json`` records it."""
    return {**asdict(config), "tier": asdict(config.tier)}


def _check_resume(out: Path, config: SynthConfig) -> None:
    """Refuse to add to a folder synthesised with other settings (any but the panicle count)."""
    meta = out / "synth.json"
    if meta.is_file():
        _check_synth_json(meta, config)
    for done in sorted(out.glob("p*/gt/panicle.json")):
        # A panicle.json without "lighting" was written before lighting was a setting: it is "flash".
        lighting = json.loads(done.read_text()).get("lighting", "flash")
        if lighting != config.lighting:
            raise InputError(
                f"{done}: this panicle was rendered with lighting {lighting!r}, not {config.lighting!r}; "
                "synthesise into a new folder"
            )


def _check_synth_json(meta: Path, config: SynthConfig) -> None:
    """Raise :class:`InputError` naming each setting in which ``meta`` (synth.json) and ``config`` differ."""
    try:
        old = json.loads(meta.read_text())["config"]
    except (ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{meta}: unreadable ({exc}); synthesise into a new folder") from None
    old.setdefault("lighting", "flash")  # written before lighting was a setting
    new = json.loads(dumps_json(_synth_record(config)))  # as synth.json holds it (lists, not tuples)

    def show(d: dict, k: str):
        return d[k].get("name") if k == "tier" and isinstance(d[k], dict) else d[k]

    diff = [
        f"{k} {show(old, k)!r}, not {show(new, k)!r}"
        for k in new
        if k != "n_panicles" and k in old and old[k] != new[k]
    ]
    if diff:
        raise InputError(
            f"{meta}: this dataset was synthesised with other settings ({'; '.join(diff)}); "
            "synthesise into a new folder"
        )


def _kept_row(out: Path, pid: str) -> dict | None:
    """The panicles.csv row of a panicle a previous run completed, ``None`` if it is not complete."""
    done = out / pid / "gt" / "panicle.json"
    if not (done.is_file() and (out / pid / "calib.json").is_file()):
        return None
    info = json.loads(done.read_text())
    return _panicles_row(pid, info["variety"], info["n_seeds"], info["seed_weight_g"])


def synth_dataset(out: Path, config: SynthConfig, progress_factory=None) -> list[dict]:
    """Write a whole synthetic dataset (dataset v1 + gt/) to ``out``.

    Panicles already complete (their ``gt/panicle.json`` exists, which is
    written last) are kept, so an interrupted run resumes.  ``synth.json`` is
    written before the first panicle and ``panicles.csv`` last, so a folder
    written with other settings (its ``synth.json``, or a kept panicle's
    lighting), finished or not, is refused with an :class:`InputError` instead
    of being mixed.

    Parameters
    ----------
    out : the dataset folder (created if missing).
    config : the settings.
    progress_factory : ``progress_factory(total)`` returns a bar with ``update(n)`` and ``close()``,
        advanced once per pose; ``None`` for none.

    Returns
    -------
    The rows of ``panicles.csv``, one dict per panicle.
    """
    out = Path(out)
    _check_resume(out, config)
    out.mkdir(parents=True, exist_ok=True)
    # Before the first panicle: a run killed mid-way and resumed with other settings is refused.
    _write_synth_json(out, config)
    rows = []
    total = config.n_panicles * config.tier.n_views
    bar = progress_factory(total) if progress_factory else None
    for i in range(config.n_panicles):
        kept = _kept_row(out, _panicle_id(i))
        if kept is not None:
            rows.append(kept)
            if bar:
                bar.update(config.tier.n_views)
            continue
        rows.append(synth_panicle(out, i, config, progress=(lambda: bar.update(1)) if bar else None))
    if bar:
        bar.close()
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=_PANICLES_COLUMNS, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    write_text(out / "panicles.csv", buf.getvalue())  # last: the dataset is complete
    return rows


def _write_synth_json(out: Path, config: SynthConfig) -> None:
    """``synth.json``: the generator and its settings."""
    write_json(
        out / "synth.json",
        {"format_version": 1, "generator": "panicle-bench synth", "config": _synth_record(config)},
    )
