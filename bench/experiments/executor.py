"""Where the experiments' units run: in this process, in a pool of worker processes, or on a Dask cluster.

Work is split into units (panicle x variant, or panicle x noise scale x trial) that run on a
``concurrent.futures`` executor: a local process pool (``--jobs N``) or a Dask cluster
(``--scheduler ADDRESS``; dask.distributed's ``Client.get_executor()`` is a concurrent.futures
Executor).  Results come back in unit order, whatever order the units finish in.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import logging
import multiprocessing as mp
import os
import signal
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import cv2
from tqdm import tqdm

from reconstruct.check import EnvironmentProblem

log = logging.getLogger(__name__)

_THREAD_VARS = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "LP_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
)


SCHEDULER_TIMEOUT_S = 5
"""Seconds to wait for a ``--scheduler`` to answer before saying it is unreachable."""


@contextlib.contextmanager
def executor(jobs: int = 1, scheduler: str | None = None) -> Iterator[cf.Executor]:
    """A concurrent.futures Executor: in-process (jobs=1), a process pool, or a Dask cluster.

    Pool workers are started with one thread per library (OpenMP, BLAS,
    llvmpipe) so ``jobs`` processes use ``jobs`` cores without oversubscription.
    """
    if scheduler:
        try:
            # dask is an optional extra (pip install '.[dask]'): imported only when a cluster is asked for.
            from dask.distributed import Client
        except ImportError:
            raise EnvironmentProblem(
                "--scheduler needs dask.distributed: pip install 'dask[distributed]'"
            ) from None
        try:
            client = Client(scheduler, timeout=f"{SCHEDULER_TIMEOUT_S}s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise EnvironmentProblem(
                f"--scheduler {scheduler}: no Dask scheduler answered within {SCHEDULER_TIMEOUT_S} s "
                f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else 'no reply'}); "
                "is `dask scheduler` running there?"
            ) from None
        try:
            yield client.get_executor()
        finally:
            client.close()
        return
    if jobs <= 1:
        yield _InlineExecutor()
        return
    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    for k in _THREAD_VARS:
        os.environ[k] = "1"
    try:
        ex = cf.ProcessPoolExecutor(
            max_workers=jobs,
            mp_context=mp.get_context("spawn"),
            initializer=_worker_init,
            initargs=(os.getpid(),),
        )
        try:
            yield ex
        except BaseException:
            # Ctrl-C or a failed unit: drop the pending units and stop the running ones now instead of
            # waiting for them (a unit's files are atomic and its record comes last, so a stopped unit
            # leaves nothing that a re-run would take for finished).  The pool keeps its processes in a
            # private dict; there is no public way to stop a running call.
            for proc in list(getattr(ex, "_processes", {}).values()):
                proc.kill()
            ex.shutdown(wait=False, cancel_futures=True)
            raise
        ex.shutdown(wait=True)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _worker_init(parent: int) -> None:
    """Start-up of a pool worker: one thread for OpenCV (the pool is the parallelism).

    torch, OpenMP, BLAS and llvmpipe take their one thread from the environment the pool was started
    with (:data:`_THREAD_VARS`; torch reads ``OMP_NUM_THREADS`` when it is imported), so a worker that
    never scores does not import torch.
    """
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    cv2.setNumThreads(1)  # OpenCV's own thread pool ignores OMP_NUM_THREADS
    _die_with_parent(parent)


def _die_with_parent(parent: int) -> None:
    """Ask Linux to kill this worker when ``parent``, the process that started the pool, dies
    (``PR_SET_PDEATHSIG``), so that a killed ``panicle --jobs N`` leaves no worker computing units
    nobody will collect.  A worker whose parent died while it was still starting (its imports take
    seconds) exits at once.  Where prctl is missing (not Linux) the pool's own shutdown is all there is."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:
        os._exit(1)


class _InlineExecutor(cf.Executor):
    """Runs each call at submit time, in this process (``--jobs 1``: easy to debug, no pickling)."""

    def submit(self, fn, /, *args, **kwargs):
        """Run ``fn(*args, **kwargs)`` now; its result or exception is in the returned future."""
        fut: cf.Future = cf.Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - handed to the caller through the future
            fut.set_exception(exc)
        return fut


def run_units(
    units: Sequence,
    fn: Callable,
    *,
    jobs: int = 1,
    scheduler: str | None = None,
    desc: str = "units",
    ex: cf.Executor | None = None,
) -> list:
    """Run ``fn(unit)`` for every unit (done / total with ETA on a progress bar); results in unit order.

    ``ex``: an open executor to reuse (a pool's workers then start once for several stages); else one is made
    from ``jobs`` / ``scheduler`` for this call.
    """
    results: list[Any] = [None] * len(units)
    if not units:
        return results
    t0 = time.perf_counter()
    with (
        contextlib.nullcontext(ex) if ex is not None else executor(jobs, scheduler) as pool,
        tqdm(total=len(units), desc=desc, unit="unit", file=sys.stderr, disable=None) as bar,
    ):
        futures = {pool.submit(fn, u): k for k, u in enumerate(units)}
        for fut in cf.as_completed(futures):
            results[futures[fut]] = fut.result()
            bar.update(1)
    log.info("%s: %d unit(s) in %.1f s", desc, len(units), time.perf_counter() - t0)
    return results
