"""The frame graph: which pairs of frames registration measures, from the prior camera centres alone.

Odometry edges (certain) join consecutive close frames, loop closures (uncertain) join each frame to
its nearest other frames (the other ring, the ring closure); see :func:`frame_graph`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from reconstruct.check import InputError, shape_text


class GraphEdge(NamedTuple):
    """One edge of the frame graph: source ``i``, target ``j`` (frame indices, ``i < j``), ``kind``
    'odometry' (certain) or 'loop' (uncertain)."""

    i: int
    j: int
    kind: str


def frame_graph(
    poses: np.ndarray, *, k_nearest: int = 4, odometry_factor: float = 1.75, loop_factor: float = 2.5
) -> list[GraphEdge]:
    """Edges between frames, derived from the prior camera centres only.

    * Odometry (certain): consecutive frames ``(i, i + 1)`` whose centres are
      closer than ``odometry_factor`` x the median nearest-neighbour spacing
      (neighbours along a ring).
    * Loop closures (uncertain): each frame to its ``k_nearest`` nearest other
      frames within ``loop_factor`` x that spacing (the other ring, the ring
      closure), unless already an edge.
    * Connectivity: while the odometry edges leave several components, the
      closest pair of frames between two components becomes an odometry edge,
      so that the odometry edges always form a connected spanning graph
      (needed to chain poses from frame 0).

    poses : (n, 4, 4) camera-to-world.  Returns edges with ``i < j``, sorted.
    """
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise InputError(f"poses must be (n, 4, 4); got shape {shape_text(poses.shape)}")
    n = len(poses)
    if n < 2:
        return []
    c = poses[:, :3, 3]
    D = np.linalg.norm(c[:, None, :] - c[None, :, :], axis=2)
    np.fill_diagonal(D, np.inf)
    spacing = float(np.median(D.min(axis=1)))
    kinds: dict[tuple[int, int], str] = {}
    for i in range(n - 1):
        if D[i, i + 1] <= odometry_factor * spacing:
            kinds[(i, i + 1)] = "odometry"
    for key in _connecting_edges(D, list(kinds)):
        kinds[key] = "odometry"
    for key in _loop_edges(D, k_nearest, loop_factor * spacing):
        kinds.setdefault(key, "loop")
    return [GraphEdge(i, j, k) for (i, j), k in sorted(kinds.items())]


def _connecting_edges(D: np.ndarray, edges: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """Edges ``(i, j)``, ``i < j``, that join the components of the graph ``edges`` over ``len(D)`` nodes.

    D : (n, n) distances between the nodes.  While there are several components, the closest pair of
    nodes in different components is joined (union-find with path halving).
    """
    n = len(D)
    parent = list(range(n))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for i, j in edges:
        parent[find(i)] = find(j)
    joins = []
    while True:
        roots = np.array([find(a) for a in range(n)])
        if len(np.unique(roots)) == 1:
            return joins
        cross = roots[:, None] != roots[None, :]
        Dm = np.where(cross, D, np.inf)
        i, j = np.unravel_index(int(np.argmin(Dm)), Dm.shape)
        i, j = int(min(i, j)), int(max(i, j))
        joins.append((i, j))
        parent[find(i)] = find(j)


def _loop_edges(D: np.ndarray, k_nearest: int, max_length: float) -> list[tuple[int, int]]:
    """Edges ``(i, j)``, ``i < j``, from each node to its ``k_nearest`` nearest others within ``max_length``.

    D : (n, n) distances, inf on the diagonal.  In order of node, then distance (ties: lower index);
    an edge reached from both ends appears twice.
    """
    if k_nearest <= 0:
        return []
    order = np.argsort(D, axis=1, kind="stable")[:, :k_nearest]
    out = []
    for i in range(len(D)):
        for j in order[i]:
            j = int(j)
            if D[i, j] > max_length:
                continue
            out.append((min(i, j), max(i, j)))
    return out
