"""An edge's pairwise measurement (:class:`PairResult`) from seed landmarks, and the correction gate.

:func:`landmark_pair` measures an edge's relative pose from the two frames' seed landmarks
(``pair_method="landmarks"``; ICP, the other pairwise step, is :mod:`reconstruct.register.icp`);
:func:`correction` says how far a measurement moves the source from its initial guess, which the
driver compares with the prior's expected error to reject implausible measurements.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from reconstruct import camera as cam
from reconstruct.register.config import RegisterConfig
from reconstruct.register.landmarks import Landmarks
from reconstruct.register.matching import register_landmarks


class PairResult(NamedTuple):
    """Pairwise measurement of an edge (ICP or seed landmarks).

    T : (4, 4) float64, maps the source camera frame into the target camera frame.
    information : (6, 6) float64, information of ``T`` in metres^-2 / rad^-2, Open3D pose-graph
        convention (a perturbation in the source frame, rotation first); zero when the step failed.
    fitness : float, ICP: fraction of source points with a correspondence within the final distance;
        landmarks: fraction of the smaller landmark set that matched.
    rmse : float, RMS distance of those correspondences, metres.
    """

    T: np.ndarray
    information: np.ndarray
    fitness: float
    rmse: float


def correction(T_init: np.ndarray, T: np.ndarray, src_points: np.ndarray) -> tuple[float, float]:
    """How far ``T`` moves a source cloud from where ``T_init`` puts it.

    Returns ``(translation m, rotation rad)`` of ``T @ inv(T_init)``, the
    translation measured at the centroid of ``T_init @ src_points`` (so a pure
    rotation about the cloud does not count as a translation).
    """
    D = np.asarray(T, dtype=np.float64) @ cam.invert(T_init)
    _, angle = cam.pose_difference(D, np.eye(4))
    if len(src_points) == 0:
        return float(np.linalg.norm(D[:3, 3])), angle
    c = cam.transform(T_init, np.asarray(src_points)).mean(axis=0)
    return float(np.linalg.norm(cam.transform(D, c[None])[0] - c)), angle


def landmark_pair(
    src: Landmarks, dst: Landmarks, T_init: np.ndarray, config: RegisterConfig | None = None
) -> PairResult:
    """An edge's :class:`PairResult` from seed landmarks (:func:`.matching.register_landmarks`).

    ``fitness`` is the fraction of the smaller landmark set that matched, ``rmse`` the inliers' RMS
    distance; a failed match (fewer than ``min_matches``) returns ``T_init`` with zero information.
    """
    config = RegisterConfig() if config is None else config
    fit = register_landmarks(
        src,
        dst,
        T_init,
        vote_radius=config.vote_radius_m,
        gates=config.match_gates_m,
        vote_depth=config.vote_depth_m,
        huber=config.landmarks.huber,
        min_matches=config.min_matches,
    )
    if fit is None:
        return PairResult(np.asarray(T_init, dtype=np.float64).copy(), np.zeros((6, 6)), 0.0, float("inf"))
    return PairResult(fit.T, fit.information, len(fit.pairs) / max(min(len(src), len(dst)), 1), fit.rmse)
