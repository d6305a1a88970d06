"""Procedural sorghum panicles with full ground truth, written as dataset v1.

A panicle is a rachis (main axis, world +z up) with primary branches leaving
it along a golden-angle spiral; seeds (ellipsoids, ~3.3 mm mean diameter) sit
in nested phyllotactic layers, without interpenetration, up to the panicle's
envelope (conical, oval or cylindrical).  Glumes (husks) are thin shells
around seed bases, the stem carries an optional printed label.  Seeds close
to the rachis are hidden behind outer seeds, as on real panicles.

Images are rendered off-screen with pyrender/OSMesa from a calibrated,
rectified stereo rig on a double ring of poses (about 5 cm between
neighbours), lit by a point light at the rig ("flash"; ``SynthConfig.lighting =
"ambient"`` lights it uniformly instead).  Ground truth
(instance masks, depth) is ray-cast exactly with Open3D/Embree on the same
triangles.  ``poses.json`` holds arm kinematics: the true poses corrupted by a
fixed hand-eye calibration error plus small per-pose jitter; the truth is in
``gt/poses_true.json``.

Everything random is drawn from ``numpy.random.default_rng`` seeded by
``SeedSequence([seed, panicle_index])``: the same seed gives the same bytes.

Modules, in the order the stages run: ``config`` (tiers, varieties, settings),
``botany`` (the panicle's seeds, branches and glumes), ``mesh`` (its
triangles), ``rig`` (cameras and kinematic poses), ``views`` (photos and
ray-cast truth), ``writer`` (the dataset's files).
"""

import lazy_loader as _lazy

# Imported on first use, so that importing one module of the package does not import the others.
__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submod_attrs={
        "botany": ["PanicleModel", "build_panicle"],
        "config": ["LIGHTINGS", "TIERS", "VARIETIES", "SynthConfig", "Tier", "Variety", "make_config"],
        "mesh": ["SceneMesh", "build_scene_mesh"],
        "rig": ["KinematicPoses", "Rig", "kinematic_poses", "make_rig"],
        "views": ["centres_seen", "raycast_views", "render_views"],
        "writer": ["synth_dataset", "synth_panicle"],
    },
)
