"""TODO: module docstring."""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import logging
import os
import sys
from collections.abc import Callable, Sequence
from typing import Any

log = logging.getLogger(__name__)

_THREAD_VARS = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "LP_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
)


# ------------------------------------------------------------------ executors


@contextlib.contextmanager
def executor(jobs: int = 1, scheduler: str | None = None):
    """A concurrent.futures Executor: in-process (jobs=1), a process pool, or a Dask cluster.

    Pool workers are started with one thread per library (OpenMP, BLAS,
    llvmpipe) so ``jobs`` processes use ``jobs`` cores without oversubscription.
    """
    if scheduler:
        try:
            from dask.distributed import Client
        except ImportError:
            raise RuntimeError(
                "--scheduler needs dask.distributed: pip install 'dask[distributed]'"
            ) from None
        client = Client(scheduler)
        try:
            yield client.get_executor()
        finally:
            client.close()
        return
    if jobs <= 1:
        yield _InlineExecutor()
        return
    import multiprocessing as mp

    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    for k in _THREAD_VARS:
        os.environ[k] = "1"
    try:
        with cf.ProcessPoolExecutor(
            max_workers=jobs, mp_context=mp.get_context("spawn"), initializer=_worker_init
        ) as ex:
            yield ex
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _worker_init() -> None:
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass
    try:
        import cv2

        cv2.setNumThreads(1)  # OpenCV's own thread pool ignores OMP_NUM_THREADS
    except ImportError:  # pragma: no cover
        pass


class _InlineExecutor(cf.Executor):
    """Runs each call at submit time, in this process (``--jobs 1``: easy to debug, no pickling)."""

    def submit(self, fn, /, *args, **kwargs):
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
    import time

    from tqdm import tqdm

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
