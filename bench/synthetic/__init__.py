"""The synthetic panicle generator: seeded botany, meshes, a stereo rig, rendered views with full ground truth."""

from bench.synthetic.botany import PanicleModel, build_panicle, orthonormal_frame
from bench.synthetic.config import (
    LIGHTINGS,
    TIERS,
    VARIETIES,
    SynthConfig,
    Tier,
    Variety,
    make_config,
)
from bench.synthetic.mesh import SceneMesh, build_scene_mesh, stem_radius
from bench.synthetic.rig import Rig, kinematic_poses, make_rig
from bench.synthetic.views import raycast_views, render_views
from bench.synthetic.writer import frame_id, synth_dataset, synth_panicle

__all__ = [
    "Tier",
    "TIERS",
    "Variety",
    "VARIETIES",
    "SynthConfig",
    "LIGHTINGS",
    "make_config",
    "PanicleModel",
    "orthonormal_frame",
    "build_panicle",
    "SceneMesh",
    "build_scene_mesh",
    "stem_radius",
    "Rig",
    "make_rig",
    "kinematic_poses",
    "render_views",
    "raycast_views",
    "frame_id",
    "synth_panicle",
    "synth_dataset",
]
