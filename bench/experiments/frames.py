"""The stereo stage that every harness shares: a panicle's per-frame clouds, cached in the run folder.

The clouds do not depend on the pipeline variant, the noise or the score, so every harness makes them
first, cut into units of frames (:func:`stereo_units`) so that all workers have work, and each later
unit reads them from ``<run>/<panicle>/_frames/`` (:func:`reconstruct.frames.frame_clouds`).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from bench.experiments.executor import executor, run_units
from reconstruct.count.count2d import count2d
from reconstruct.frames import FrameCloud, FrameSettings, frame_clouds
from reconstruct.io import Panicle, load_panicle, read_calib, read_poses, write_json

log = logging.getLogger(__name__)


def panicle_frames(
    dataset: str | Path, run: str | Path, pid: str, base: FrameSettings, only: Sequence[int] | None = None
) -> tuple[Panicle, list[FrameCloud]]:
    """A panicle and its per-frame clouds (all, or the frames ``only``), cached in ``run/pid/_frames``.

    Right images are needed only where SGBM stereo makes the depth of a stereo rig (not with
    precomputed disparities or depth maps, nor for a monocular capture, whose frames pair up).
    """
    sgbm = base.stereo.backend == "sgbm" and base.depth_dir is None
    mono = read_calib(Path(dataset) / pid / "calib.json").monocular
    p = load_panicle(Path(dataset) / pid, require_right=sgbm and not mono)
    frames = frame_clouds(
        p, base, cache_dir=Path(run) / pid / "_frames", only=None if only is None else set(only)
    )
    return p, frames


def prepare_frames(
    dataset: str, run: str, pid: str, base: FrameSettings, only: Sequence[int] | None = None
) -> int:
    """Per-frame clouds (cached) of one panicle, or of the frames ``only``, and the 2D count baseline
    (``count2d.json``, with the first chunk); returns the number of frames made."""
    p, frames = panicle_frames(dataset, run, pid, base, only)
    c2 = Path(run) / pid / "count2d.json"
    seeds = p.has_masks or not p.calib.monocular  # a monocular capture without masks has no seeds to count
    if seeds and (only is None or 0 in only) and not c2.is_file():
        write_json(c2, count2d(p, base.segment))
    return len(frames)


def prepare_unit(args: tuple) -> int:
    """:func:`prepare_frames` of one :func:`stereo_units` tuple (a picklable unit function)."""
    return prepare_frames(*args)


def stereo_units(
    dataset: Path, run: Path, pids: Sequence[str], base: FrameSettings, jobs: int
) -> list[tuple]:
    """Stereo work of ``pids`` cut into frame chunks: with fewer panicles than twice the workers, each
    panicle's frames are split (contiguously) so that every worker has work; else one unit per panicle.

    Each unit is ``(dataset, run, pid, base, frame indices or None)``: the arguments of
    :func:`prepare_frames`.
    """
    per = max(1, -(-2 * max(1, jobs) // max(1, len(pids))))
    out = []
    for pid in pids:
        n = len(read_poses(Path(dataset) / pid / "poses.json"))
        k = min(per, n)
        for c in range(k):
            idx = list(range(c * n // k, (c + 1) * n // k))
            out.append((str(dataset), str(run), pid, base, None if k == 1 else idx))
    return out


def redo_units(units: Sequence, problem: Callable[[Any], str | None], what: str) -> list:
    """The ``units`` that must be (re)made: those whose ``problem(unit)`` is not None.

    Each unit has a ``label`` (for the message).  Units never finished are made silently; finished
    ones that cannot be reused (made with other settings, inputs or code, or damaged since) are
    recomputed, and one warning says how many and why (the first unit's reason).
    """
    todo, stale = [], []
    for u in units:
        why = problem(u)
        if why is not None:
            todo.append(u)
            if not why.startswith("not finished"):
                stale.append((u, why))
    if stale:
        u, why = stale[0]
        log.warning(
            "%d finished %s unit(s) cannot be reused and are recomputed (first: %s: %s)",
            len(stale),
            what,
            u.label,
            why,
        )
    return todo


def run_after_stereo(
    dataset: Path,
    run: Path,
    panicle_ids: Sequence[str],
    base: FrameSettings,
    units: Sequence,
    fn: Callable,
    *,
    desc: str,
    jobs: int = 1,
    scheduler: str | None = None,
) -> list:
    """The frame clouds of the panicles that ``units`` need, then ``fn(unit)`` for every unit.

    Both stages run on one executor (:func:`bench.experiments.executor.executor`), so that a pool's
    workers start once; the stereo units (:func:`stereo_units`) cover the panicles of ``units`` (each
    unit names its ``panicle``) in the order of ``panicle_ids``.  Returns ``fn``'s results in unit
    order.
    """
    pids = sorted({u.panicle for u in units}, key=list(panicle_ids).index)
    with executor(jobs, scheduler) as ex:
        run_units(stereo_units(dataset, run, pids, base, jobs), prepare_unit, desc="stereo", ex=ex)
        return run_units(units, fn, desc=desc, ex=ex)
