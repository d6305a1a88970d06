"""The registration driver: :func:`register` chains the stages of :mod:`reconstruct.register`.

Stages, each a function of this module:

1. :func:`_prepare`: per-frame seed landmarks (:func:`frame_landmarks`) or ICP clouds
   (:func:`prepare_icp_cloud`), and the points each edge's correction gate is measured at.
2. :func:`_measure_edge`: per edge, the shift search (:func:`shift_search`) refines the prior
   relative pose into the initial guess, then the pairwise step (:func:`landmark_pair` or
   :func:`icp_clouds`) measures it.
3. :func:`_decide_edge`: per edge, accepted / fallback / rejected, and the edge's pose-graph
   constraint.
4. :func:`_solve`: pose-graph optimisation over the constraints, or the odometry constraints
   chained from frame 0; then :func:`anchor_to_priors` puts the poses into the priors' world frame.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import numpy as np

from reconstruct import camera as cam
from reconstruct.check import InputError
from reconstruct.register.config import RegisterConfig
from reconstruct.register.frames import RegFrame
from reconstruct.register.graph import GraphEdge, frame_graph
from reconstruct.register.icp import icp_clouds, prepare_icp_cloud
from reconstruct.register.landmarks import Landmarks, frame_landmarks
from reconstruct.register.pair import PairResult, correction, landmark_pair
from reconstruct.register.posegraph import (
    Constraint,
    anchor_to_priors,
    chain_poses,
    fuse_relative,
    line_process_distance,
    optimize_pose_graph,
    prior_information,
)
from reconstruct.register.shift import ShiftResult, shift_search

log = logging.getLogger(__name__)


class EdgeResult(NamedTuple):
    """Per-edge outcome of :func:`register`.

    edge : the :class:`GraphEdge`.
    shift : the :class:`ShiftResult`, None when the shift search is disabled.
    T_init : (4, 4) initial guess of the pairwise step (the refined prior relative pose).
    pair : the :class:`PairResult` of the pairwise measurement (landmarks or ICP).
    status : ``accepted`` (measurement used), ``fallback`` (measurement rejected on an odometry edge;
        ``T_init`` chained, the prior edge used in the graph) or ``rejected`` (rejected on a loop closure;
        edge unused).
    kept : the edge's measured constraint survived the pose graph's pruning (for ``no-final-opt``: it
        was chained).
    """

    edge: GraphEdge
    shift: ShiftResult | None
    T_init: np.ndarray
    pair: PairResult
    status: str
    kept: bool


class Registration(NamedTuple):
    """Result of :func:`register`.

    poses : (n, 4, 4) refined camera-to-world poses, in the priors' world frame.
    edges : the frame graph (:func:`frame_graph`).
    results : per-edge results, in the order of ``edges`` (empty when registration is disabled).
    timings : seconds per stage: ``prepare`` (landmarks or ICP clouds), ``shift``, ``pair`` (landmark fits
        or ICP), ``graph``, ``total``.
    """

    poses: np.ndarray
    edges: tuple[GraphEdge, ...]
    results: tuple[EdgeResult, ...]
    timings: dict[str, float]


class _Prepared(NamedTuple):
    """What the edges need of the frames (stage 1).

    measure : ``measure(edge, T_init) -> PairResult``, the pairwise step on the prepared frames.
    anchors : per frame, (m, 3) camera-frame points at which an edge's correction is measured
        (landmark centres or ICP source points).
    depth : per frame, median z of its anchors, metres (NaN without anchors).
    """

    measure: Callable[[GraphEdge, np.ndarray], PairResult]
    anchors: list[np.ndarray]
    depth: list[float]


class _Measured(NamedTuple):
    """One edge's measurement (stage 2): ``edge``, ``shift``, ``T_init`` and ``pair`` as in
    :class:`EdgeResult`, and the seconds of its shift search and pairwise step."""

    edge: GraphEdge
    shift: ShiftResult | None
    T_init: np.ndarray
    pair: PairResult
    shift_s: float
    pair_s: float


class _Decision(NamedTuple):
    """The decision on one measured edge (stage 3).

    status : ``accepted``, ``fallback`` or ``rejected`` (see :class:`EdgeResult`).
    constraint : its pose-graph constraint, None when the edge adds none.
    """

    status: str
    constraint: Constraint | None


def _map(fn, items, workers: int) -> list:
    """``[fn(x) for x in items]``, on ``workers`` threads when > 1 (the same: each call is independent)."""
    items = list(items)
    if workers <= 1 or len(items) < 2:
        return [fn(x) for x in items]
    with ThreadPoolExecutor(max_workers=int(workers)) as ex:
        return list(ex.map(fn, items))


def register(
    frames: list[RegFrame], config: RegisterConfig | None = None, *, workers: int = 1
) -> Registration:
    """Register all frames of one panicle (the steps: :mod:`reconstruct.register`; stages: this module).

    frames : :class:`RegFrame` per frame, in capture order.  workers : threads for the per-frame landmarks
    and the per-edge measurements (independent NumPy / SciPy work that mostly releases the GIL).  The
    result does not depend on it; the ``shift`` and ``pair`` timings are then summed over threads.  ICP
    (``pair_method="icp"``) stays on one thread: Open3D's reductions, run from two threads at once,
    differ in the last bit.  With ``enabled`` False or a single frame the priors are returned.
    """
    config = RegisterConfig() if config is None else config
    t_start = time.perf_counter()
    if not frames:
        raise InputError("register needs at least one frame; got none")
    priors = np.stack([f.T_prior for f in frames])
    edges = tuple(_frame_graph(priors, config))
    timings = dict.fromkeys(("prepare", "shift", "pair", "graph"), 0.0)
    if not config.enabled or len(frames) < 2:
        timings["total"] = time.perf_counter() - t_start
        return Registration(priors.copy(), edges, (), timings)
    if config.pair_method == "icp":
        workers = 1  # Open3D's ICP on one thread only (see reconstruct.register.icp)
    t0 = time.perf_counter()
    prep = _prepare(frames, config, workers)
    timings["prepare"] = time.perf_counter() - t0
    measured = _map(lambda e: _measure_edge(e, frames, prep, config), edges, workers)
    decided = [_decide_edge(m, frames, prep, config) for m in measured]
    for m in measured:
        timings["shift"] += m.shift_s
        timings["pair"] += m.pair_s
    t0 = time.perf_counter()
    poses, kept = _solve(edges, decided, priors, config)
    poses = anchor_to_priors(poses, priors)
    timings["graph"] = time.perf_counter() - t0
    results = tuple(
        EdgeResult(m.edge, m.shift, m.T_init, m.pair, d.status, k) for m, d, k in zip(measured, decided, kept)
    )
    timings["total"] = time.perf_counter() - t_start
    _log_summary(len(frames), config, decided, timings["total"])
    return Registration(poses, edges, results, timings)


def _frame_graph(priors: np.ndarray, config: RegisterConfig) -> list[GraphEdge]:
    """:func:`frame_graph` of the prior poses (n, 4, 4) with the config's graph settings."""
    return frame_graph(
        priors,
        k_nearest=config.k_nearest,
        odometry_factor=config.odometry_factor,
        loop_factor=config.loop_factor,
    )


def _prepare(frames: list[RegFrame], config: RegisterConfig, workers: int) -> _Prepared:
    """Stage 1: the per-frame landmarks (``pair_method="landmarks"``, on ``workers`` threads) or ICP
    clouds (``"icp"``)."""
    if config.pair_method == "landmarks":
        marks = _map(lambda f: _landmarks(f, config), frames, workers)
        anchors = [m.centres for m in marks]

        def measure(e: GraphEdge, T_init: np.ndarray) -> PairResult:
            return landmark_pair(marks[e.i], marks[e.j], T_init, config)

    else:
        pts = [
            f.seed_points(config.min_confidence) if config.icp_points == "seeds" else f.points for f in frames
        ]
        clouds = [prepare_icp_cloud(p, config) for p in pts]
        anchors = [np.asarray(c.source.points) for c in clouds]

        def measure(e: GraphEdge, T_init: np.ndarray) -> PairResult:
            return icp_clouds(clouds[e.i], clouds[e.j], T_init, config)

    depth = [float(np.median(a[:, 2])) if len(a) else float("nan") for a in anchors]
    return _Prepared(measure, anchors, depth)


def _landmarks(f: RegFrame, config: RegisterConfig) -> Landmarks:
    """One frame's seed landmarks from its confident seeds (:func:`frame_landmarks`)."""
    return frame_landmarks(
        f.points,
        f.instance,
        f.pixels,
        f.K,
        f.width,
        f.height,
        seed_radius=config.seed_radius_m,
        config=config.landmarks,
        keep=f.score >= config.min_confidence,
    )


def _measure_edge(e: GraphEdge, frames: list[RegFrame], prep: _Prepared, config: RegisterConfig) -> _Measured:
    """Stage 2: the edge's shift search, initial guess and measurement (independent of every other edge)."""
    fi, fj = frames[e.i], frames[e.j]
    t0 = time.perf_counter()
    T_j = fj.T_prior
    sr = None
    if config.use_shift_search:
        sr = shift_search(fi, fj, config)
        T_j = sr.T_correction @ T_j
    T_init = cam.invert(T_j) @ fi.T_prior
    t1 = time.perf_counter()
    pr = prep.measure(e, T_init)
    return _Measured(e, sr, T_init, pr, t1 - t0, time.perf_counter() - t1)


def _plausible(m: _Measured, prep: _Prepared, config: RegisterConfig) -> bool:
    """Whether an edge's measurement is used: enough fitness, a usable information matrix, and a
    correction of the initial guess within ``correction_factor`` x the prior error."""
    e, pr = m.edge, m.pair
    dt, dr = correction(m.T_init, pr.T, prep.anchors[e.i])
    max_rot = (
        config.correction_factor * config.prior_error_m / prep.depth[e.j]
        if np.isfinite(prep.depth[e.j])
        else 0.0
    )
    return bool(
        pr.fitness >= config.min_fitness
        and np.all(np.isfinite(pr.information))
        and pr.information.any()
        and dt <= config.correction_factor * config.prior_error_m
        and dr <= max_rot
    )


def _decide_edge(m: _Measured, frames: list[RegFrame], prep: _Prepared, config: RegisterConfig) -> _Decision:
    """Stage 3: the edge's status and constraint.

    Accepted: the measurement (fused with the prior relative pose when ``use_prior_edges``), uncertain on
    a loop closure.  Fallback (a rejected odometry edge): the prior relative pose, or without prior edges
    the initial guess, with :func:`prior_information`.  Rejected (a loop closure): the prior relative pose
    when ``use_prior_edges``, else no constraint.
    """
    e = m.edge
    ok = _plausible(m, prep, config)
    fi, fj = frames[e.i], frames[e.j]
    T_prior = cam.invert(fj.T_prior) @ fi.T_prior
    info_prior = prior_information(fi.T_prior, fj.T_prior, config)
    if ok:
        T, info = m.pair.T, m.pair.information
        if config.use_prior_edges:
            T, info = fuse_relative(T, info, T_prior, info_prior)
        return _Decision("accepted", Constraint(e.i, e.j, T, info, e.kind != "odometry"))
    if e.kind == "odometry":
        T = T_prior if config.use_prior_edges else m.T_init
        return _Decision("fallback", Constraint(e.i, e.j, T, info_prior, False))
    c = Constraint(e.i, e.j, T_prior, info_prior, False) if config.use_prior_edges else None
    return _Decision("rejected", c)


def _solve(
    edges: tuple[GraphEdge, ...], decided: list[_Decision], priors: np.ndarray, config: RegisterConfig
) -> tuple[np.ndarray, list[bool]]:
    """Stage 4: ``(poses (n, 4, 4), kept per edge)`` from the pose graph, or chained odometry.

    decided : the decision on each edge of ``edges``, in its order.

    The graph's nodes start at the priors (``node_init="priors"``) or at the chained odometry; an edge is
    kept when its constraint survived pruning and was a measurement.  Without the graph the odometry
    constraints are chained from the first prior and an edge is kept when it was chained.  The odometry
    edges span every frame (:func:`frame_graph`) and each has a constraint, so the chain reaches them all.
    """
    owner = [k for k, d in enumerate(decided) if d.constraint is not None]
    constraints = [decided[k].constraint for k in owner]
    chain = [c for k, c in zip(owner, constraints) if edges[k].kind == "odometry"]
    if not config.use_pose_graph:
        chained_edges = {(c.i, c.j) for c in chain}
        return chain_poses(len(priors), chain, priors[0]), [(e.i, e.j) in chained_edges for e in edges]
    start = chain_poses(len(priors), chain, priors[0]) if config.node_init == "odometry" else priors
    gr = optimize_pose_graph(
        start,
        constraints,
        max_correspondence_distance=line_process_distance(
            constraints, config.loop_prune_chi2, config.preference_loop_closure
        ),
        edge_prune_threshold=config.edge_prune_threshold,
        preference_loop_closure=config.preference_loop_closure,
        max_iterations=config.graph_max_iterations,
    )
    kept = [False] * len(decided)
    for k, flag in zip(owner, gr.kept):
        kept[k] = bool(flag) and decided[k].status == "accepted"
    return gr.poses, kept


def _log_summary(n_frames: int, config: RegisterConfig, decided: list[_Decision], seconds: float) -> None:
    """One INFO line: frames, pair method, edges and how many were accepted, fell back or were rejected."""
    status = [d.status for d in decided]
    log.info(
        "registered %d frames (%s): %d edges, %d accepted, %d fallback, %d rejected, in %.2f s",
        n_frames,
        config.pair_method,
        len(decided),
        status.count("accepted"),
        status.count("fallback"),
        status.count("rejected"),
        seconds,
    )
