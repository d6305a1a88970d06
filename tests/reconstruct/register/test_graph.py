"""Tests of reconstruct.register.graph: odometry and loop edges of camera rings, always connected."""

from __future__ import annotations

import numpy as np

from reconstruct import register as reg


def test_frame_graph_double_ring_has_ring_inter_ring_and_closure_edges(ring_poses):
    lower = ring_poses(12, radius=0.1, z=-0.02)
    upper = ring_poses(12, radius=0.1, z=0.02, phase=np.pi / 12)
    poses = np.concatenate([lower, upper])
    edges = reg.frame_graph(poses, k_nearest=4)
    kinds = {(e.i, e.j): e.kind for e in edges}
    for k in range(11):  # ring neighbours, both rings, are odometry
        assert kinds[(k, k + 1)] == "odometry"
        assert kinds[(12 + k, 13 + k)] == "odometry"
    assert kinds[(0, 11)] == "loop"  # ring closure
    assert kinds[(12, 23)] == "loop"
    assert kinds[(0, 12)] == "loop"  # the other ring
    assert kinds[(1, 12)] == "loop"
    assert all(e.i < e.j for e in edges)
    # Frames 11 and 12 are far apart (other side of the gap); the rings are joined by one odometry edge.
    odo = [(e.i, e.j) for e in edges if e.kind == "odometry"]
    assert len(odo) == 23
    assert (
        len(
            reg.chain_poses(
                24, [reg.Constraint(i, j, np.eye(4), np.eye(6), False) for i, j in odo], np.eye(4)
            )
        )
        == 24
    )


def test_frame_graph_is_connected_for_any_frame_order(ring_poses):
    rng = np.random.default_rng(3)
    poses = np.concatenate([ring_poses(10, z=-0.02), ring_poses(10, z=0.02, phase=0.3)])[rng.permutation(20)]
    edges = reg.frame_graph(poses)
    odo = [reg.Constraint(e.i, e.j, np.eye(4), np.eye(6), False) for e in edges if e.kind == "odometry"]
    reg.chain_poses(20, odo, np.eye(4))  # raises when not connected
