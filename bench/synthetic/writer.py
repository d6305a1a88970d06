"""TODO: module docstring."""

from __future__ import annotations

import csv
import io
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import numpy as np

from bench.synthetic.botany import build_panicle
from bench.synthetic.config import VARIETIES, SynthConfig
from bench.synthetic.mesh import build_scene_mesh, stem_radius
from bench.synthetic.rig import kinematic_poses, make_rig
from bench.synthetic.views import raycast_views, render_views
from reconstruct import camera as cam
from reconstruct.check import InputError
from reconstruct.io import write_json, write_npy, write_png, write_poses, write_text

# ------------------------------------------------------------------ writer


def frame_id(i: int) -> str:
    return f"{i:03d}"


def synth_panicle(
    root: Path, index: int, config: SynthConfig, progress: Callable[[], None] | None = None
) -> dict:
    """Generate panicle ``index`` into ``root/<panicle_id>``; returns its panicles.csv row."""
    ss = np.random.SeedSequence([config.seed, index])
    rng_geom, rng_tex, rng_pose, rng_noise = (np.random.default_rng(s) for s in ss.spawn(4))
    tier = config.tier
    variety = (
        VARIETIES[index % len(VARIETIES)]
        if tier.name == "paper"
        else VARIETIES[int(rng_geom.integers(len(VARIETIES)))]
    )
    target = int(rng_geom.integers(tier.seeds_range[0], tier.seeds_range[1] + 1))
    model = build_panicle(rng_geom, tier, variety, target)
    mesh = build_scene_mesh(rng_tex, model, config.seed_subdivisions)
    rig = make_rig(tier, model)
    poses_kin, E = kinematic_poses(rng_pose, rig.poses_true, config)
    pid = f"p{index:03d}"
    out = root / pid
    ids = [frame_id(i) for i in range(len(rig.poses_true))]
    n_seeds = len(model.seeds_xyz)
    seen = np.zeros(n_seeds + 1, dtype=bool)
    seed_px: list[float] = []

    for i, ((left, right), (mask, depth)) in enumerate(
        zip(
            render_views(mesh, rig, config.light_intensity, progress, config.lighting, config.ambient_level),
            raycast_views(mesh, rig.K, rig.poses_true, rig.width, rig.height),
        )
    ):
        fid = ids[i]
        for side, img in (("left", left), ("right", right)):
            noisy = img + rng_noise.normal(0, config.image_noise, size=img.shape)
            write_png(out / side / f"{fid}.png", np.clip(np.rint(noisy), 0, 255).astype(np.uint8))
        write_png(out / "masks" / f"{fid}.png", mask.astype(np.uint16))
        present, areas = np.unique(mask, return_counts=True)
        areas = areas[present > 0]
        present = present[present > 0]
        seed_px.extend(
            (2.0 * np.sqrt(areas[areas >= 0.5 * np.percentile(areas, 90)] / np.pi)).tolist()
            if len(areas)
            else []
        )
        write_json(out / "scores" / f"{fid}.json", {str(int(k)): 1.0 for k in present})
        write_npy(out / "gt" / "depth" / f"{fid}.npy", depth)
        # A seed is visible when its centre's own pixel shows it in some left image.
        uv, z = cam.project_world(model.seeds_xyz, rig.K, rig.poses_true[i])
        px = np.rint(uv)
        ok = (
            np.isfinite(px).all(axis=1)
            & (px[:, 0] >= 0)
            & (px[:, 0] < rig.width)
            & (px[:, 1] >= 0)
            & (px[:, 1] < rig.height)
        )
        sid = np.nonzero(ok)[0]
        hit = mask[px[sid, 1].astype(int), px[sid, 0].astype(int)] == sid + 1
        seen[sid[hit] + 1] = True

    calib = {
        "width": rig.width,
        "height": rig.height,
        "K_left": rig.K.tolist(),
        "K_right": rig.K.tolist(),
        "T_left_right": rig.T_left_right.tolist(),
    }
    write_json(out / "calib.json", calib)
    write_poses(out / "poses.json", ids, poses_kin)
    write_poses(out / "gt" / "poses_true.json", ids, rig.poses_true, extra={"hand_eye_error": E.tolist()})
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["seed_id", "x", "y", "z", "radius", "mass_mg", "visible"])
    for k in range(n_seeds):
        x, y, zz = model.seeds_xyz[k]
        w.writerow(
            [
                k + 1,
                repr(float(x)),
                repr(float(y)),
                repr(float(zz)),
                repr(float(model.seeds_radius[k])),
                f"{model.seeds_mass_mg[k]:.4f}",
                int(seen[k + 1]),
            ]
        )
    write_text(out / "gt" / "seeds.csv", buf.getvalue())
    weight_g = float(np.round(model.seeds_mass_mg.sum() / 1000.0, 4))
    write_json(
        out / "gt" / "panicle.json",
        {
            "variety": variety.name,
            "shape": variety.shape,
            "height_m": model.height,
            "radius_m": model.radius,
            "n_seeds": n_seeds,
            "n_visible": int(seen.sum()),
            "seed_weight_g": weight_g,
            "label": model.label_text,
            "target_seeds": target,
            "z0_m": model.z0,
            "stem_radius_m": stem_radius(model),
            "seed_px_median": float(np.median(seed_px)) if seed_px else 0.0,
            "lighting": config.lighting,
        },
    )
    return {
        "panicle_id": pid,
        "variety": variety.name,
        "gt_seed_count": n_seeds,
        "gt_seed_weight_g": f"{weight_g:.4f}",
    }


def _check_resume(out: Path, config: SynthConfig) -> None:
    """Refuse to add to a folder synthesised with other settings (any but the panicle count)."""
    import json

    meta = out / "synth.json"
    if meta.is_file():
        try:
            old = json.loads(meta.read_text())["config"]
        except (ValueError, KeyError, TypeError) as exc:
            raise InputError(f"{meta}: unreadable ({exc}); synthesise into a new folder") from None
        old.setdefault("lighting", "flash")  # written before lighting was a setting
        from reconstruct.io import dumps_json

        new = json.loads(
            dumps_json({**asdict(config), "tier": asdict(config.tier)})
        )  # as synth.json holds it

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
    for done in sorted(out.glob("p*/gt/panicle.json")):
        lighting = json.loads(done.read_text()).get(
            "lighting", "flash"
        )  # written before lighting was a setting
        if lighting != config.lighting:
            raise InputError(
                f"{done}: this panicle was rendered with lighting {lighting!r}, not {config.lighting!r}; "
                "synthesise into a new folder"
            )


def synth_dataset(out: Path, config: SynthConfig, progress_factory=None) -> list[dict]:
    """Write a whole synthetic dataset (dataset v1 + gt/) to ``out``.

    Panicles already complete (their ``gt/panicle.json`` exists, which is
    written last) are kept, so an interrupted run resumes.  A folder written
    with other settings (a finished dataset's ``synth.json``, or a kept
    panicle's lighting) is refused with a ValueError instead of being mixed.
    """
    out = Path(out)
    _check_resume(out, config)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    total = config.n_panicles * config.tier.n_views
    bar = progress_factory(total) if progress_factory else None
    for i in range(config.n_panicles):
        pid = f"p{i:03d}"
        done = out / pid / "gt" / "panicle.json"
        if done.is_file() and (out / pid / "calib.json").is_file():
            import json

            info = json.loads(done.read_text())
            rows.append(
                {
                    "panicle_id": pid,
                    "variety": info["variety"],
                    "gt_seed_count": info["n_seeds"],
                    "gt_seed_weight_g": f"{info['seed_weight_g']:.4f}",
                }
            )
            if bar:
                bar.update(config.tier.n_views)
            continue
        rows.append(synth_panicle(out, i, config, progress=(lambda: bar.update(1)) if bar else None))
    if bar:
        bar.close()
    buf = io.StringIO()
    w = csv.DictWriter(
        buf, fieldnames=["panicle_id", "variety", "gt_seed_count", "gt_seed_weight_g"], lineterminator="\n"
    )
    w.writeheader()
    w.writerows(rows)
    write_text(out / "panicles.csv", buf.getvalue())
    tier = asdict(config.tier)
    write_json(
        out / "synth.json",
        {"format_version": 1, "generator": "panicle-bench synth", "config": {**asdict(config), "tier": tier}},
    )
    return rows
