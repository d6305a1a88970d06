"""Processes and clusters (issue 20): pool workers die with their parent; a Dask worker killed mid-run
is replaced and its units run again, to the same table."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bench import experiments
from metrics.panicle_score import ScoreConfig
from reconstruct.config import PipelineConfig


def _children(pid: int) -> list[int]:
    """Processes whose parent is ``pid`` (from /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.fixture
def p000_run(tiny_dataset, tmp_path):
    run = tmp_path / "run"
    experiments.prepare_frames(str(tiny_dataset), str(run), "p000", PipelineConfig())
    return run


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc (Linux)")
def test_pool_workers_die_with_their_parent(tiny_dataset, p000_run):
    """Issue 20: killing the parent of --jobs 2 left its workers running for over a minute."""
    env = {**os.environ, "PYOPENGL_PLATFORM": "osmesa"}
    argv = ["noise", str(tiny_dataset), "--out", str(p000_run), "--panicle", "p000", "--scales", "0,1,2,4,8"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "bench.cli", *argv, "--trials", "4", "--jobs", "2"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    deadline = time.time() + 120
    workers: list[int] = []
    while time.time() < deadline and len(workers) < 2 and proc.poll() is None:
        workers = [
            c for c in _children(proc.pid) if "multiprocessing" in Path(f"/proc/{c}/cmdline").read_text()
        ]
        time.sleep(0.1)
    assert len(workers) >= 2, "the pool should have started its two workers"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    deadline = time.time() + 30
    while time.time() < deadline and any(_alive(w) for w in workers):
        time.sleep(0.1)
    left = [w for w in workers if _alive(w)]
    for w in left:  # do not leave them behind for the rest of the suite
        os.kill(w, signal.SIGKILL)
    assert not left, f"workers {left} outlived their parent"


def test_a_killed_dask_worker_is_replaced_and_the_table_is_the_same(tiny_dataset, p000_run, tmp_path):
    """A real multi-process cluster (2 worker processes under nannies): one worker is SIGKILLed while
    units run; Dask runs its units again elsewhere and the table is byte-identical to a local run."""
    distributed = pytest.importorskip("dask.distributed")
    ref = tmp_path / "ref"
    shutil.copytree(p000_run / "p000" / "_frames", ref / "p000" / "_frames")
    args = (["p000"], [0.0, 2.0, 4.0], 2, 5, PipelineConfig(), ScoreConfig())
    experiments.noise_run(tiny_dataset, ref, *args)
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        pids = list(client.run(os.getpid).values())
        killer_done = []

        def kill_one():
            os.kill(pids[0], signal.SIGKILL)
            killer_done.append(True)

        import threading

        def watch():  # kill a worker once the first unit of the cluster run is written
            deadline = time.time() + 120
            while time.time() < deadline and not list((p000_run / "noise").rglob("*.record.json")):
                time.sleep(0.05)
            kill_one()

        t = threading.Thread(target=watch)
        t.start()
        experiments.noise_run(tiny_dataset, p000_run, *args, scheduler=cluster.scheduler_address)
        t.join()
    assert killer_done
    assert (p000_run / "noise.csv").read_bytes() == (ref / "noise.csv").read_bytes()
