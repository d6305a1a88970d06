"""Finished units that know what made them: a key of settings, inputs and code, and a record written last.

A long run (``panicle ablate``, ``noise``, ``reconstruct``) is cut into units, each writing a few
files.  A unit may be reused by a resumed run only when it was *finished* and *made the same way*:

* :func:`unit_key` digests what made it: its settings (any JSON-able value, dataclass configs
  included), the code (package version and git commit) and the stamps of its input files (relative
  name, size and modification time of every file under each input folder: a changed, added or
  removed image changes the key without hashing gigabytes of photos);
* :func:`write_record` writes, *after* the unit's files, a record holding that key and the size and
  SHA-256 of each file (atomically: a record exists only for a finished unit);
* :func:`record_problem` says why a unit cannot be reused (no record, another key, a file missing,
  truncated or altered), or None when it can.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from reconstruct.io.files import dumps_json, write_json
from reconstruct.provenance import git_commit, package_version

RECORD_VERSION = 1
"""Version of the record's layout (a record of another version is not reused)."""
RECORD_SUFFIX = ".record.json"
"""How a completion record's file name ends (``unit.record.json``, ``s2_t0.record.json``): records
hold input times and the commit, so byte-for-byte comparisons of runs leave them out."""


def input_stamps(paths: Iterable[str | os.PathLike]) -> list[list]:
    """``[name, size, mtime_ns]`` of every file under each of ``paths`` (a file or a folder, walked in
    sorted order; a missing path gives ``[name, -1, 0]``).  Names are relative to their input."""
    out: list[list] = []
    for root in paths:
        root = Path(root)
        if root.is_file():
            st = root.stat()
            out.append([root.name, st.st_size, st.st_mtime_ns])
        elif root.is_dir():
            for dirpath, dirnames, filenames in os.walk(root):
                dirnames.sort()
                for f in sorted(filenames):
                    p = Path(dirpath) / f
                    st = p.stat()
                    out.append([p.relative_to(root.parent).as_posix(), st.st_size, st.st_mtime_ns])
        else:
            out.append([root.name, -1, 0])
    return out


def unit_key(settings: Any, inputs: Sequence[str | os.PathLike] = ()) -> str:
    """SHA-256 (hex) of ``settings`` (JSON-able; dataclasses as their fields), the code version and
    the :func:`input_stamps` of ``inputs``."""
    payload = {
        "record": RECORD_VERSION,
        "settings": _plain(settings),
        "code": [package_version(), git_commit()],
        "inputs": input_stamps(inputs),
    }
    return hashlib.sha256(dumps_json(payload).encode()).hexdigest()


def _plain(obj: Any) -> Any:
    """``obj`` with every dataclass instance replaced by a dict of its fields (recursively)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {
            "__class__": type(obj).__name__,
            **{f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)},
        }
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    return obj


def file_digest(path: Path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_record(record: Path, key: str, files: Iterable[Path]) -> None:
    """Write the completion record of a unit whose ``files`` are written: ``key`` and each file's
    size and SHA-256, by name relative to the record's folder.  Call it last."""
    record = Path(record)
    entries = {
        Path(os.path.relpath(f, record.parent)).as_posix(): {
            "size": Path(f).stat().st_size,
            "sha256": file_digest(Path(f)),
        }
        for f in sorted(map(Path, files))
    }
    write_json(record, {"record": RECORD_VERSION, "key": key, "files": entries})


def record_problem(record: Path, key: str) -> str | None:
    """Why the unit of ``record`` cannot be reused, or None when it can (same key, every file intact)."""
    record = Path(record)
    if not record.is_file():
        return "not finished (no completion record)"
    try:
        data = json.loads(record.read_text())
        files = dict(data["files"])
        same = data.get("record") == RECORD_VERSION and data["key"] == key
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return f"its completion record {record.name} is damaged"
    if not same:
        return "made with other settings, inputs or code"
    for name, want in files.items():
        p = record.parent / name
        if not p.is_file():
            return f"{name} is missing"
        if p.stat().st_size != want.get("size") or file_digest(p) != want.get("sha256"):
            return f"{name} is damaged (its size or content differs from the completion record)"
    return None
