"""Shared fixtures: one synthetic tiny-tier dataset per test session."""

from __future__ import annotations

import os

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

from pathlib import Path

import pytest

from bench import synthetic as synth
from reconstruct.io import load_panicle


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    """The tiny tier (3 panicles, seed 0), synthesised once per session (~10 s)."""
    out = tmp_path_factory.mktemp("tiny") / "data"
    synth.synth_dataset(out, synth.make_config("tiny", seed=0))
    return out


@pytest.fixture(scope="session")
def ring_capture(tmp_path_factory) -> Path:
    """One synthetic panicle seen from 48 posed views (two rings of 24, 15 degrees apart; 320x240),
    synthesised once per session (~10 s): close enough views for monocular stereo."""
    from bench.synthetic.config import SynthConfig, Tier

    out = tmp_path_factory.mktemp("ring") / "data"
    tier = Tier("ring", 1, (100, 150), 48, 320, 240, ring_dz_m=0.03)
    synth.synth_dataset(out, SynthConfig(tier=tier, n_panicles=1, seed=0))
    return out


@pytest.fixture(scope="session")
def tiny_panicle(tiny_dataset):
    """The first panicle of the tiny dataset, loaded."""
    return load_panicle(tiny_dataset / "p000")
