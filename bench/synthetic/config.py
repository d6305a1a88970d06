"""What decides a synthetic dataset: benchmark tiers, sorghum varieties and the generator's settings.

A :class:`Tier` sets the scale (panicles, seeds, views, image size) and the camera geometry derived
from it; a :class:`Variety` sets a panicle's botany (shape, packing, seed size, colours, mass);
a :class:`SynthConfig` is everything :func:`bench.synthetic.writer.synth_dataset` needs and is
written into the dataset's ``synth.json``, so that a dataset says how it was made.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reconstruct.check import InputError


@dataclass(frozen=True)
class Tier:
    """Scale of a synthetic benchmark tier (see docs/design.md, "Synthetic tiers").

    The camera geometry is derived so that a seed spans ``seed_px`` pixels:
    ring radius from the 5 cm spacing between neighbouring poses, focal length
    from the seed size at the panicle's near surface.
    """

    name: str
    """Tier name, the key in :data:`TIERS` (``tiny``, ``small``, ``paper``)."""
    n_panicles: int
    """Default number of panicles."""
    seeds_range: tuple[int, int]
    """Target seed count per panicle is drawn uniformly from this range."""
    n_views: int
    """Total number of stereo pairs (two rings of ``n_views // 2``)."""
    width: int
    """Image width, pixels."""
    height: int
    """Image height, pixels."""
    pose_spacing_m: float = 0.05
    """Distance between neighbouring poses along a ring (the paper: 5 cm)."""
    ring_dz_m: float = 0.05
    """Vertical distance between the two rings."""
    seed_px: float = 15.0
    """Target image diameter of a seed on the near side of the panicle, pixels."""
    baseline_ratio: float = 0.125
    """Stereo baseline as a fraction of the camera-to-axis distance.

    0.125 gives a near-surface disparity of about f/8: with SGBM's 1/16 px sub-pixel steps the
    depth step is far below a seed, while the two views stay close enough that few seed flanks
    are seen by one camera only (the disparities per tier are in docs/notes/synthetic.md).
    """
    aspect_range: tuple[float, float] = (2.2, 3.2)
    """Panicle height / maximum diameter."""
    label: bool = True
    """Draw a printed label on the stem."""

    @property
    def ring_radius_m(self) -> float:
        """Radius of each ring of poses, metres: ``n_views // 2`` poses ``pose_spacing_m`` apart along it."""
        return (self.n_views // 2) * self.pose_spacing_m / (2 * np.pi)


TIERS: dict[str, Tier] = {
    "tiny": Tier("tiny", 3, (100, 250), 16, 320, 240, ring_dz_m=0.02),
    "small": Tier("small", 10, (400, 1200), 48, 640, 480, ring_dz_m=0.04),
    "paper": Tier("paper", 100, (1000, 4000), 86, 1440, 1080, ring_dz_m=0.05),
}
"""The benchmark tiers by name (docs/design.md, "Synthetic tiers")."""


@dataclass(frozen=True)
class Variety:
    """Traits of one sorghum variety."""

    name: str
    """Variety name, written to ``panicles.csv``."""
    shape: str
    """Envelope along the height: ``conical`` (widest at the base), ``oval`` (widest mid-way) or
    ``cylindrical``."""
    packing: float
    """Fraction of the envelope volume filled by seeds: compact ~0.35, loose ~0.18."""
    height_scale: float
    """Multiplies the aspect ratio (taller, narrower panicles > 1)."""
    seed_diameter_mm: float
    """Mean seed diameter (equivalent sphere)."""
    seed_rgb: tuple[int, int, int]
    """Mean seed colour."""
    husk_density: float
    """Fraction of seeds with glumes around their base."""
    husk_rgb: tuple[int, int, int]
    """Mean glume colour."""
    seed_mass_mg: float
    """Mean mass of one seed (milligrams)."""


VARIETIES: tuple[Variety, ...] = (
    Variety("redlan", "oval", 0.33, 1.0, 3.3, (170, 72, 40), 0.35, (120, 90, 60), 26.0),
    Variety("btx623", "conical", 0.30, 1.1, 3.2, (215, 180, 120), 0.25, (190, 160, 110), 24.0),
    Variety("sc170", "cylindrical", 0.34, 1.2, 3.4, (200, 150, 90), 0.45, (90, 70, 50), 27.0),
    Variety("pi533", "oval", 0.20, 0.9, 3.1, (140, 60, 35), 0.55, (70, 50, 35), 21.0),
    Variety("tx430", "conical", 0.36, 0.8, 3.5, (225, 200, 150), 0.20, (200, 180, 130), 29.0),
    Variety("pi655", "oval", 0.24, 1.3, 3.0, (185, 110, 60), 0.40, (140, 110, 80), 20.0),
    Variety("rio", "cylindrical", 0.22, 1.0, 3.6, (160, 95, 55), 0.30, (110, 80, 55), 31.0),
    Variety("sc35", "conical", 0.18, 1.2, 3.2, (205, 160, 80), 0.60, (150, 120, 70), 25.0),
    Variety("kafir", "oval", 0.38, 0.85, 3.4, (230, 215, 170), 0.15, (180, 170, 140), 28.0),
    Variety("hegari", "cylindrical", 0.28, 1.15, 3.3, (120, 55, 40), 0.50, (60, 45, 35), 23.0),
)
"""The ten varieties: on the paper tier panicle i is variety ``i % 10``; other tiers draw one per panicle."""

LIGHTINGS = ("flash", "ambient")
"""Valid values of :attr:`SynthConfig.lighting`."""


@dataclass(frozen=True)
class SynthConfig:
    """Everything that decides a synthetic dataset."""

    tier: Tier
    """Scale and camera geometry."""
    n_panicles: int
    """Number of panicles to synthesise (``p000``, ``p001``, ...)."""
    seed: int = 0
    """Master seed: panicle i uses ``SeedSequence([seed, i])``."""
    hand_eye_trans_m: float = 0.003
    """Norm of the fixed hand-eye translation error (camera frame), metres."""
    hand_eye_rot_rad: float = float(np.deg2rad(0.3))
    """Angle of the fixed hand-eye rotation error, radians."""
    jitter_trans_m: float = 0.0003
    """Per-pose translation jitter, standard deviation per axis, metres."""
    jitter_rot_rad: float = float(np.deg2rad(0.03))
    """Per-pose rotation jitter, standard deviation per axis, radians."""
    image_noise: float = 2.0
    """Standard deviation of additive sensor noise, 8-bit grey levels."""
    light_intensity: float = 1.6
    """Flash intensity relative to the working distance squared (pyrender candela / m²)."""
    lighting: str = "flash"
    """``"flash"``: a point light on the rig, as on the paper's flash stereo camera, so shading moves
    with the camera (a seed's bright side faces whichever camera took the photo).  ``"ambient"``:
    uniform light only, so a surface point looks the same from every view and a reconstruction with
    the true poses and depths reprojects one photo onto another exactly; for separating geometric
    error from view-dependent appearance (``bench/perf/metric_bias.py``)."""
    ambient_level: float = 0.5
    """Ambient light of ``lighting="ambient"`` (pyrender units; 0.5 gives seed pixels about the
    flash's brightness)."""
    seed_subdivisions: int = 2
    """Icosphere subdivisions of a seed mesh (2 = 162 vertices)."""

    def __post_init__(self) -> None:
        if self.lighting not in LIGHTINGS:
            raise InputError(f"unknown lighting {self.lighting!r}; choose one of {', '.join(LIGHTINGS)}")


def make_config(tier: str = "tiny", n_panicles: int | None = None, seed: int = 0, **overrides) -> SynthConfig:
    """A :class:`SynthConfig` for a named tier.

    Parameters
    ----------
    tier : a key of :data:`TIERS`.
    n_panicles : number of panicles; ``None`` takes the tier's default.
    seed : master random seed.
    **overrides : other :class:`SynthConfig` fields (``lighting="ambient"``, ...).

    Raises
    ------
    InputError
        For an unknown tier, fewer than one panicle or an unknown lighting.
    """
    if tier not in TIERS:
        raise InputError(f"unknown tier {tier!r}; choose one of {', '.join(TIERS)}")
    t = TIERS[tier]
    n = t.n_panicles if n_panicles is None else int(n_panicles)
    if n < 1:
        raise InputError(f"--panicles must be >= 1; got {n}")
    return SynthConfig(tier=t, n_panicles=n, seed=int(seed), **overrides)
