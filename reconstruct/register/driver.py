"""TODO: module docstring."""

from __future__ import annotations

import logging
import time
from typing import NamedTuple

import numpy as np

from reconstruct import camera as cam
from reconstruct.check import InputError
from reconstruct.register.config import RegisterConfig
from reconstruct.register.frames import RegFrame
from reconstruct.register.graph import GraphEdge, frame_graph
from reconstruct.register.icp import icp_clouds, prepare_cloud
from reconstruct.register.landmarks import frame_landmarks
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
    status : ``accepted`` (measurement used), ``fallback`` (measurement rejected on an odometry edge; ``T_init``
        chained, the prior edge used in the graph) or ``rejected`` (rejected on a loop closure; edge unused).
    kept : the edge's measured constraint survived the pose graph's pruning (for ``no-final-opt``: it was chained).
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


def _map(fn, items, workers: int) -> list:
    """``[fn(x) for x in items]``, on ``workers`` threads when > 1 (same results: each call is independent)."""
    items = list(items)
    if workers <= 1 or len(items) < 2:
        return [fn(x) for x in items]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=int(workers)) as ex:
        return list(ex.map(fn, items))


def register(
    frames: list[RegFrame], config: RegisterConfig = RegisterConfig(), *, workers: int = 1
) -> Registration:
    """Register all frames of one panicle (see the module docstring for the steps).

    frames : :class:`RegFrame` per frame, in capture order.
    workers : threads for the per-frame landmarks and the per-edge measurements (independent NumPy /
    SciPy work that mostly releases the GIL: registration of a paper-tier panicle 13.2 -> 8.0 s on 2
    cores).  The result does not depend on it; the ``shift`` and ``pair`` timings are then summed over
    threads.  ICP (``pair_method="icp"``) stays on one thread: Open3D's reductions, run from two threads
    at once, differ in the last bit.

    For every edge of :func:`frame_graph` (over the prior poses): the prior
    relative pose ``inv(T_j) @ T_i`` is refined by :func:`shift_search`
    (``use_shift_search``), then measured (``pair_method``): seed landmarks
    matched and fitted (:func:`landmark_pair`) or ICP on the prepared clouds
    (seed points or all points, ``icp_points``).  A measurement with too few
    matches or too low a fitness, or an implausibly large correction of the
    initial guess (``min_fitness``, ``correction_factor``), is rejected: a loop
    closure is then dropped, an odometry edge falls back to its initial guess
    (for chaining; in the graph the prior edge stands in for it, or without
    prior edges the initial guess with :func:`prior_information`).  With
    ``use_pose_graph`` the graph is optimised over the measured edges
    (odometry certain, loop closures uncertain) and, with ``use_prior_edges``,
    one prior edge per frame pair; otherwise the odometry constraints are
    chained from frame 0.  Either way the poses are finally anchored to the
    priors (:func:`anchor_to_priors`), so they are in the dataset's world frame.
    """
    t_start = time.perf_counter()
    if not frames:
        raise InputError("register needs at least one frame; got none")
    priors = np.stack([f.T_prior for f in frames])
    edges = tuple(
        frame_graph(
            priors,
            k_nearest=config.k_nearest,
            odometry_factor=config.odometry_factor,
            loop_factor=config.loop_factor,
        )
    )
    timings = {"prepare": 0.0, "shift": 0.0, "pair": 0.0, "graph": 0.0}
    if not config.enabled or len(frames) < 2:
        timings["total"] = time.perf_counter() - t_start
        return Registration(priors.copy(), edges, (), timings)

    t0 = time.perf_counter()
    if config.pair_method == "landmarks":
        marks = _map(
            lambda f: frame_landmarks(
                f.points,
                f.instance,
                f.pixels,
                f.K,
                f.width,
                f.height,
                seed_radius=config.seed_radius_m,
                config=config.landmarks,
                keep=f.score >= config.min_confidence,
            ),
            frames,
            workers,
        )
        anchors = [m.centres for m in marks]
        measure = lambda e, T: landmark_pair(marks[e.i], marks[e.j], T, config)  # noqa: E731
    else:
        workers = 1  # Open3D ICP: one thread (see _open3d_one_thread)
        pts = [
            f.seed_points(config.min_confidence) if config.icp_points == "seeds" else f.points for f in frames
        ]
        clouds = _map(lambda p: prepare_cloud(p, config), pts, workers)
        anchors = [np.asarray(c.source.points) for c in clouds]
        measure = lambda e, T: icp_clouds(clouds[e.i], clouds[e.j], T, config)  # noqa: E731
    depth = [float(np.median(a[:, 2])) if len(a) else float("nan") for a in anchors]
    timings["prepare"] = time.perf_counter() - t0

    def measure_edge(e: GraphEdge):
        """The edge's shift search, initial guess and measurement (independent of every other edge)."""
        fi, fj = frames[e.i], frames[e.j]
        t0 = time.perf_counter()
        T_j = fj.T_prior
        sr = None
        if config.use_shift_search:
            sr = shift_search(fi, fj, config)
            T_j = sr.T_correction @ T_j
        T_init = cam.invert(T_j) @ fi.T_prior
        t1 = time.perf_counter()
        pr = measure(e, T_init)
        return sr, T_init, pr, t1 - t0, time.perf_counter() - t1

    measured = _map(measure_edge, edges, workers)

    shifts: list[ShiftResult | None] = []
    inits: list[np.ndarray] = []
    pairs: list[PairResult] = []
    status: list[str] = []
    constraints: list[Constraint] = []  # one per edge: measured (fused with its prior), or a fallback
    owner: list[int] = []  # edge index of each constraint
    chain: list[Constraint] = []  # the odometry constraints, for chaining
    for k, (e, (sr, T_init, pr, dt_shift, dt_pair)) in enumerate(zip(edges, measured)):
        fi, fj = frames[e.i], frames[e.j]
        timings["shift"] += dt_shift
        timings["pair"] += dt_pair
        dt, dr = correction(T_init, pr.T, anchors[e.i])
        max_rot = (
            config.correction_factor * config.prior_error_m / depth[e.j] if np.isfinite(depth[e.j]) else 0.0
        )
        ok = (
            pr.fitness >= config.min_fitness
            and np.all(np.isfinite(pr.information))
            and pr.information.any()
            and dt <= config.correction_factor * config.prior_error_m
            and dr <= max_rot
        )
        T_prior = cam.invert(fj.T_prior) @ fi.T_prior
        info_prior = prior_information(fi.T_prior, fj.T_prior, config)
        c = None
        if ok:
            T, info = pr.T, pr.information
            if config.use_prior_edges:
                T, info = fuse_relative(T, info, T_prior, info_prior)
            c = Constraint(e.i, e.j, T, info, e.kind != "odometry")
            status.append("accepted")
        elif e.kind == "odometry":
            c = Constraint(e.i, e.j, T_prior if config.use_prior_edges else T_init, info_prior, False)
            status.append("fallback")
        else:
            if config.use_prior_edges:
                c = Constraint(e.i, e.j, T_prior, info_prior, False)
            status.append("rejected")
        if c is not None:
            constraints.append(c)
            owner.append(k)
            if e.kind == "odometry":
                chain.append(c)
        shifts.append(sr)
        inits.append(T_init)
        pairs.append(pr)

    t0 = time.perf_counter()
    chained = chain_poses(len(frames), chain, priors[0])
    kept = [False] * len(edges)
    if config.use_pose_graph:
        init = chained if config.node_init == "odometry" else priors
        gr = optimize_pose_graph(
            init,
            constraints,
            max_correspondence_distance=line_process_distance(
                constraints, config.loop_prune_chi2, config.preference_loop_closure
            ),
            edge_prune_threshold=config.edge_prune_threshold,
            preference_loop_closure=config.preference_loop_closure,
            max_iterations=config.graph_max_iterations,
        )
        poses = gr.poses
        for k, flag in zip(owner, gr.kept):
            kept[k] = bool(flag) and status[k] == "accepted"
    else:
        poses = chained
        chained_edges = {(c.i, c.j) for c in chain}
        kept = [(e.i, e.j) in chained_edges for e in edges]
    poses = anchor_to_priors(poses, priors)
    timings["graph"] = time.perf_counter() - t0

    results = tuple(
        EdgeResult(e, s, T, p, st, kp)
        for e, s, T, p, st, kp in zip(edges, shifts, inits, pairs, status, kept)
    )
    timings["total"] = time.perf_counter() - t_start
    log.info(
        "registered %d frames (%s): %d edges, %d accepted, %d fallback, %d rejected, in %.2f s",
        len(frames),
        config.pair_method,
        len(edges),
        status.count("accepted"),
        status.count("fallback"),
        status.count("rejected"),
        timings["total"],
    )
    return Registration(poses, edges, results, timings)
