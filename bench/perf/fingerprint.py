"""Fingerprint every output of a fixed set of ``panicle`` runs, to prove that a change moved no byte.

    python -m bench.perf.fingerprint --work DIR --against REV     # REV's outputs against this tree's
    python -m bench.perf.fingerprint --work DIR --record FILE     # or in two steps: before the change,
    python -m bench.perf.fingerprint --work DIR --compare FILE    # and after it (exit 1 on any difference)

The runs go through the ``panicle`` command beside this interpreter, so they work on any version
of the code that keeps the CLI: ``synth --tier tiny --seed 3``, ``ablate`` (all five variants),
``noise --scales 0,2,8 --trials 1``, ``validate``, ``report`` and ``check --update`` (the gate's
figures, measured with two sampler seeds).  Every file they write is hashed (SHA-256).  JSON files
are hashed without the keys that record when and from which commit they were made
(:data:`VOLATILE_KEYS`); files of wall-clock times (:data:`VOLATILE_FILES`) and the parts of the
HTML report that say when, how fast and from which commit (:data:`HTML_VOLATILE`) are left out.

``DIR`` is emptied before each run, so that the absolute paths recorded inside the outputs are the
same: give both runs the same ``DIR``.  ``--against REV`` checks REV out into a temporary git
worktree and runs it with this interpreter (``PYTHONPATH`` pointing at the worktree), so REV must
run with the installed dependencies.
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

VOLATILE_KEYS = frozenset({"git_commit", "date", "seconds"})
"""JSON keys whose values depend on when or from which commit a file was written, not on the inputs."""
VOLATILE_FILES = frozenset({"timing.json", "timing.csv"})
"""Files that hold wall-clock stage times only."""
HTML_VOLATILE = re.compile(
    rb'<dt>(git commit|run date|report written)</dt><dd>.*?</dd>|<section id="timing">.*?</section>', re.S
)
"""The parts of the report page that say when, how fast and from which commit it was made."""
RUN_STAMP = re.compile(r"run-[0-9]+")
"""``panicle check`` names its work folder after the clock."""


def steps(work: Path) -> list[list[str]]:
    """The ``panicle`` command lines, writing into ``work``."""
    data, run, report = work / "data", work / "run", work / "report"
    check = work / "check"
    return [
        ["synth", str(data), "--tier", "tiny", "--seed", "3"],
        ["ablate", str(data), "--out", str(run), "--jobs", "2"],
        ["noise", str(data), "--out", str(run), "--scales", "0,2,8", "--trials", "1", "--jobs", "2"],
        ["validate", str(run)],
        ["report", str(run), "--out", str(report)],
        [
            "check",
            "--update",
            "--baseline",
            str(check / "baseline.json"),
            "--run-seeds",
            "2",
            "--work",
            str(check / "work"),
        ],
    ]


def _strip(obj):
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if k not in VOLATILE_KEYS}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


def digest(path: Path) -> str:
    """SHA-256 of a file: JSON without :data:`VOLATILE_KEYS`, HTML without :data:`HTML_VOLATILE`."""
    data = path.read_bytes()
    if path.suffix == ".json":
        data = json.dumps(_strip(json.loads(data)), sort_keys=True).encode()
    elif path.suffix == ".html":
        data = HTML_VOLATILE.sub(b"", data)
    return hashlib.sha256(data).hexdigest()


def hash_tree(work: Path) -> dict[str, str]:
    """``{relative path: digest}`` of every file under ``work`` but :data:`VOLATILE_FILES`."""
    return {
        RUN_STAMP.sub("run-*", str(p.relative_to(work))): digest(p)
        for p in sorted(work.rglob("*"))
        if p.is_file() and p.name not in VOLATILE_FILES
    }


def fingerprint(work: Path, source: Path | None = None) -> dict[str, str]:
    """Run :func:`steps` into ``work`` (emptied first) and hash what they wrote.

    source : a checkout to run instead of the installed code (put first on ``PYTHONPATH``).
    """
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    env = dict(os.environ)
    if source is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(source), *filter(None, [env.get("PYTHONPATH")])])
    panicle = Path(sys.executable).with_name("panicle")
    for step in steps(work):
        t0 = time.perf_counter()
        subprocess.run([str(panicle), *step], check=True, stdout=subprocess.DEVNULL, env=env)
        print(f"panicle {step[0]}: {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return hash_tree(work)


@contextlib.contextmanager
def worktree(rev: str):
    """A temporary detached git worktree of ``rev`` of this repository."""
    root = Path(__file__).resolve().parents[2]
    tmp = Path(tempfile.mkdtemp(prefix="fingerprint-"))
    subprocess.run(
        ["git", "-C", str(root), "worktree", "add", "--detach", "-q", str(tmp / "src"), rev], check=True
    )
    try:
        yield tmp / "src"
    finally:
        subprocess.run(
            ["git", "-C", str(root), "worktree", "remove", "--force", str(tmp / "src")], check=False
        )
        shutil.rmtree(tmp, ignore_errors=True)


def differences(before: dict[str, str], now: dict[str, str]) -> list[str]:
    """One line per file that changed, disappeared or appeared."""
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
        print(f"{len(now)} files fingerprinted -> {args.record}")
        return 0
    lines = differences(before, now)
    print("\n".join(lines + [f"{len(before)} files: {'DIFFERENT' if lines else 'identical'}"]))
    return 1 if lines else 0


if __name__ == "__main__":
    sys.exit(main())
