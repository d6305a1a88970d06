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

from bench.synthetic.botany import PanicleModel, build_panicle
from bench.synthetic.config import (
    LIGHTINGS,
    TIERS,
    VARIETIES,
    SynthConfig,
    Tier,
    Variety,
    make_config,
)
from bench.synthetic.mesh import SceneMesh, build_scene_mesh
from bench.synthetic.rig import KinematicPoses, Rig, kinematic_poses, make_rig
from bench.synthetic.views import centres_seen, raycast_views, render_views
from bench.synthetic.writer import synth_dataset, synth_panicle

__all__ = [
    "Tier",
    "TIERS",
    "Variety",
    "VARIETIES",
    "SynthConfig",
    "LIGHTINGS",
    "make_config",
    "PanicleModel",
    "build_panicle",
    "SceneMesh",
    "build_scene_mesh",
    "Rig",
    "make_rig",
    "KinematicPoses",
    "kinematic_poses",
    "render_views",
    "raycast_views",
    "centres_seen",
    "synth_panicle",
    "synth_dataset",
]
