"""Fingerprint every output of a fixed set of ``panicle`` runs, to prove that a change moved no byte.

    python -m bench.perf.fingerprint --work DIR --against REV     # REV's outputs against this tree's
    python -m bench.perf.fingerprint --work DIR --record FILE     # or in two steps: before the change,
    python -m bench.perf.fingerprint --work DIR --compare FILE    # and after it (exit 1 on any difference)

The runs go through the ``panicle`` command beside this interpreter, so they work on any version
of the code that keeps the CLI (:func:`steps`): ``synth --tier tiny --seed 3``, ``ablate`` (all five
variants), ``noise --scales 0,2,8 --trials 1``, ``validate``, ``report`` and ``check --update`` (the
gate's figures, measured with two sampler seeds); then ``score --dataset`` (every cloud of the run
scored again), ``count`` (every reconstruction counted again), ``check --pose-noise 4`` against that
baseline (a failing gate, with its JUnit report), ``report --dataset`` naming a missing folder (the
report's paths without photos and ground truth), and the score gate on two ``score.json`` of the
run (``python -m bench.gate.score_gate``, or ``bench.score_gate`` where a revision has it there).

Every file they write is hashed (SHA-256), and so are each step's exit code and, where it holds no
wall time, its standard output.  A file that a later step rewrites with other content is kept in its
earlier version too (``<path> <before STEP>``).  JSON files are hashed without the keys that record
when and from which commit they were made (:data:`VOLATILE_KEYS`); files of wall-clock times
(:data:`VOLATILE_FILES`), the parts of the HTML report that say when, how fast and from which commit
(:data:`HTML_VOLATILE`) and the JUnit report's times (:data:`XML_VOLATILE`) are left out.

``DIR`` is emptied before each run, so that the absolute paths recorded inside the outputs are the
same: give both runs the same ``DIR``.  ``--against REV`` checks REV out into a temporary git
worktree and runs it with this interpreter (``PYTHONPATH`` pointing at the worktree), so REV must
run with the installed dependencies.  A recorded fingerprint compares only with one made by the same
version of this script (the same steps).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

from bench.perf import REPOSITORY

VOLATILE_KEYS = frozenset({"git_commit", "date", "seconds"})
"""JSON keys whose values depend on when or from which commit a file was written, not on the inputs."""
VOLATILE_FILES = frozenset({"timing.json", "timing.csv"})
"""Files that hold wall-clock stage times only.  Units' completion records (names ending in
:data:`RECORD_SUFFIX`: input times, the commit) are left out too."""
RECORD_SUFFIX = ".record.json"
"""As :data:`reconstruct.units.RECORD_SUFFIX` (spelled out: a revision without it must run this script)."""
HTML_VOLATILE = re.compile(
    rb'<dt>(git commit|run date|report written)</dt><dd>.*?</dd>|<section id="timing">.*?</section>', re.S
)
"""The parts of the report page that say when, how fast and from which commit it was made."""
XML_VOLATILE = re.compile(rb' time="[^"]*"')
"""The wall time of ``panicle check``'s JUnit report."""
RUN_STAMP = re.compile(r"run-[0-9]+")
"""``panicle check`` names its work folder after the clock."""


class Step(NamedTuple):
    """One command of the fingerprint."""

    name: str
    """The step's name in the fingerprint (its exit code, its output, files it rewrote)."""
    argv: list[str]
    """The arguments after ``panicle`` (or after ``python -m MODULE`` where ``modules`` is given)."""
    codes: tuple[int, ...] = (0,)
    """The exit codes it may end with (the fingerprint records which); any other stops the run."""
    stdout: bool = True
    """Whether its standard output is fingerprinted (not where it prints a wall time)."""
    modules: tuple[str, ...] = ()
    """Run ``python -m`` of the first of these modules that the code has (the newest path first)
    instead of ``panicle``: a module that moved between revisions."""


def steps(work: Path) -> list[Step]:
    """The commands, writing into ``work``: the first six as they always were, then the later ones."""
    data, run, report, check = work / "data", work / "run", work / "report", work / "check"
    baseline, p000 = check / "baseline.json", run / "p000"
    return [
        Step("synth", ["synth", str(data), "--tier", "tiny", "--seed", "3"], stdout=False),
        Step("ablate", ["ablate", str(data), "--out", str(run), "--jobs", "2"]),
        Step(
            "noise",
            ["noise", str(data), "--out", str(run), "--scales", "0,2,8", "--trials", "1", "--jobs", "2"],
        ),
        Step("validate", ["validate", str(run)]),
        Step("report", ["report", str(run), "--out", str(report)]),
        Step(
            "check-update",
            [
                "check",
                "--update",
                "--baseline",
                str(baseline),
                "--run-seeds",
                "2",
                "--work",
                str(check / "work"),
            ],
            stdout=False,
        ),
        Step("score", ["score", "--dataset", str(run)]),
        Step("count", ["count", str(run)]),
        Step(
            "check-pose-noise",
            ["check", "--baseline", str(baseline), "--pose-noise", "4"]
            + ["--junit", str(check / "junit.xml"), "--work", str(check / "work2")],
            codes=(0, 1),
        ),
        Step(
            "report-without-dataset",
            [
                "report",
                str(run),
                "--out",
                str(work / "report-no-dataset"),
                "--dataset",
                str(work / "no-dataset"),
            ],
        ),
        Step(
            "score-gate",
            [str(p000 / "arm-kinematics" / "score.json"), str(p000 / "ours" / "score.json")],
            codes=(0, 1),
            modules=("bench.gate.score_gate", "bench.score_gate"),
        ),
    ]


def _strip(obj):
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if k not in VOLATILE_KEYS}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


def digest(path: Path) -> str:
    """SHA-256 of a file: JSON without :data:`VOLATILE_KEYS`, HTML without :data:`HTML_VOLATILE`, XML
    without :data:`XML_VOLATILE`."""
    data = path.read_bytes()
    if path.suffix == ".json":
        data = json.dumps(_strip(json.loads(data)), sort_keys=True).encode()
    elif path.suffix == ".html":
        data = HTML_VOLATILE.sub(b"", data)
    elif path.suffix == ".xml":
        data = XML_VOLATILE.sub(b"", data)
    return hashlib.sha256(data).hexdigest()


def hash_tree(work: Path, known: dict[Path, tuple] | None = None) -> dict[str, str]:
    """``{relative path: digest}`` of every file under ``work`` but :data:`VOLATILE_FILES`.

    known : ``{path: (inode, mtime_ns, size, digest)}`` of files hashed before, updated here: a file
        with the same inode, time and size is not read again (the tree is hashed after every step).
    """
    known = {} if known is None else known
    out = {}
    for p in sorted(work.rglob("*")):
        if not p.is_file() or p.name in VOLATILE_FILES or p.name.endswith(RECORD_SUFFIX):
            continue
        st = p.stat()
        stamp = (st.st_ino, st.st_mtime_ns, st.st_size)
        if known.get(p, ())[:3] != stamp:
            known[p] = (*stamp, digest(p))
        out[RUN_STAMP.sub("run-*", str(p.relative_to(work)))] = known[p][3]
    return out


def command(step: Step, env: dict[str, str]) -> list[str]:
    """The command line of a step: ``panicle`` beside this interpreter, or ``python -P -m MODULE``.

    ``-P`` keeps the current folder off the module path, so that the code on ``env``'s ``PYTHONPATH``
    is the code that runs, wherever the fingerprint is started from.
    """
    if not step.modules:
        return [str(Path(sys.executable).with_name("panicle")), *step.argv]
    probe = "import importlib.util, sys; sys.exit(importlib.util.find_spec(sys.argv[1]) is None)"
    for module in step.modules:
        # find_spec raises (exit 1) where a parent of the module is not a package in this revision.
        found = subprocess.run([sys.executable, "-P", "-c", probe, module], env=env, capture_output=True)
        if found.returncode == 0:
            return [sys.executable, "-P", "-m", module, *step.argv]
    raise SystemExit(f"{step.name}: none of {', '.join(step.modules)} can be imported")


def run_step(step: Step, env: dict[str, str]) -> dict[str, str]:
    """Run one step; its fingerprint entries: its exit code and (where asked) its output's digest."""
    t0 = time.perf_counter()
    proc = subprocess.run(command(step, env), env=env, stdout=subprocess.PIPE)
    print(f"{step.name}: exit {proc.returncode}, {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    if proc.returncode not in step.codes:
        raise SystemExit(f"{step.name} exited with {proc.returncode} (expected {step.codes})")
    out = {f"<{step.name}> exit code": str(proc.returncode)}
    if step.stdout:
        out[f"<{step.name}> stdout"] = hashlib.sha256(proc.stdout).hexdigest()
    return out


def fingerprint(work: Path, source: Path | None = None) -> dict[str, str]:
    """Run :func:`steps` into ``work`` (emptied first) and hash what they wrote and printed.

    source : a checkout to run instead of the installed code (put first on ``PYTHONPATH``).
    Returns ``{key: value}``: each file's digest by relative path, a rewritten file's earlier digest as
    ``<path> <before STEP>``, each step's ``<STEP> exit code`` and ``<STEP> stdout`` digest.
    """
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    env = dict(os.environ)
    if source is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(source), *filter(None, [env.get("PYTHONPATH")])])
    out: dict[str, str] = {}
    files: dict[str, str] = {}
    known: dict[Path, tuple] = {}
    for step in steps(work):
        out.update(run_step(step, env))
        now = hash_tree(work, known)
        out.update({f"{k} <before {step.name}>": d for k, d in files.items() if now.get(k, d) != d})
        files = now
    return {**out, **files}


@contextlib.contextmanager
def worktree(rev: str):
    """A temporary detached git worktree of ``rev`` of this repository."""
    tmp = Path(tempfile.mkdtemp(prefix="fingerprint-"))
    subprocess.run(
        ["git", "-C", str(REPOSITORY), "worktree", "add", "--detach", "-q", str(tmp / "src"), rev], check=True
    )
    try:
        yield tmp / "src"
    finally:
        subprocess.run(
            ["git", "-C", str(REPOSITORY), "worktree", "remove", "--force", str(tmp / "src")], check=False
        )
        shutil.rmtree(tmp, ignore_errors=True)


def differences(before: dict[str, str], now: dict[str, str]) -> list[str]:
    """One line per entry (file, exit code, output) that changed, disappeared or appeared."""
    out = [f"changed: {k}" for k in sorted(before.keys() & now.keys()) if before[k] != now[k]]
    out += [f"missing: {k}" for k in sorted(before.keys() - now.keys())]
    out += [f"new: {k}" for k in sorted(now.keys() - before.keys())]
    return out


def main(argv: list[str] | None = None) -> int:
    """Fingerprint this tree (and REV or a recorded file); exit 1 when any output differs."""
    ap = argparse.ArgumentParser(prog="python -m bench.perf.fingerprint", description=__doc__.splitlines()[0])
    ap.add_argument("--work", required=True, type=Path, help="scratch folder (emptied before each run)")
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument(
        "--against", metavar="REV", help="compare this tree's outputs with those of git revision REV"
    )
    g.add_argument("--record", type=Path, metavar="FILE", help="write this tree's fingerprint to FILE")
    g.add_argument(
        "--compare", type=Path, metavar="FILE", help="compare this tree's outputs with a recorded fingerprint"
    )
    args = ap.parse_args(argv)
    if args.against:
        with worktree(args.against) as src:
            before = fingerprint(args.work, source=src)
    elif args.compare:
        before = json.loads(args.compare.read_text())
    now = fingerprint(args.work)
    if args.record:
        args.record.write_text(json.dumps(now, indent=1, sort_keys=True) + "\n")
        print(f"{len(now)} entries fingerprinted -> {args.record}")
        return 0
    lines = differences(before, now)
    print("\n".join(lines + [f"{len(before)} entries: {'DIFFERENT' if lines else 'identical'}"]))
    return 1 if lines else 0


if __name__ == "__main__":
    sys.exit(main())
