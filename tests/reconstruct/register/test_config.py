"""Tests of reconstruct.register.config: the five variants are configs; bad settings are refused."""

from __future__ import annotations

import dataclasses

import pytest

from reconstruct import register as reg

SEED_R = 0.00165


def test_variants_are_configs_of_the_five_names():
    assert set(reg.VARIANTS) == {"ours", "no-shift", "no-final-opt", "full-cloud-icp", "arm-kinematics"}
    assert not reg.VARIANTS["no-shift"].use_shift_search and reg.VARIANTS["ours"].use_shift_search
    assert not reg.VARIANTS["no-final-opt"].use_pose_graph
    assert (
        reg.VARIANTS["full-cloud-icp"].icp_points == "full"
        and reg.VARIANTS["full-cloud-icp"].pair_method == "icp"
    )
    assert all(reg.VARIANTS[v].pair_method == "landmarks" for v in ("ours", "no-shift", "no-final-opt"))
    assert not reg.VARIANTS["arm-kinematics"].enabled
    # Thresholds follow the one scale.
    big = dataclasses.replace(reg.RegisterConfig(), seed_radius_m=2 * SEED_R)
    assert big.voxel_m == pytest.approx(2 * reg.RegisterConfig().voxel_m)
    assert big.icp_distances_m[-1] == pytest.approx(2 * reg.RegisterConfig().icp_distances_m[-1])
    with pytest.raises(ValueError, match="unknown registration variant 'bogus'"):
        reg.variant("bogus")


def test_config_validation_messages():
    with pytest.raises(ValueError, match="icp_points must be 'seeds' or 'full'; got 'all'"):
        reg.RegisterConfig(icp_points="all")
    with pytest.raises(ValueError, match="same non-zero length"):
        reg.RegisterConfig(icp_distance_factors=(1.0, 0.5), icp_max_iterations=(10,))
    with pytest.raises(ValueError, match="pair_method must be 'landmarks' or 'icp'; got 'sift'"):
        reg.RegisterConfig(pair_method="sift")
    with pytest.raises(ValueError, match="match_gate_factors must be positive"):
        reg.RegisterConfig(match_gate_factors=())
