"""Where a result came from: package version, git commit, config, seed, date.

Every run folder records this beside its results (STYLE 11) so a report can
say what produced each number without recomputing anything.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import functools
import platform
import subprocess
from importlib.metadata import version
from pathlib import Path
from typing import Any

_ROOT = Path(__file__).resolve().parents[1]
"""The source tree (its git commit is recorded)."""


def package_version() -> str:
    """Installed version of panicle-bench (``0+unknown`` when not installed)."""
    try:
        return version("panicle-bench")
    except Exception:  # noqa: BLE001 - metadata missing when run from a bare checkout
        return "0+unknown"


@functools.lru_cache(maxsize=1)
def git_commit() -> str:
    """Commit of the source tree (with ``-dirty`` when it has local changes), or ``unknown``."""
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=_ROOT, capture_output=True, text=True, timeout=5, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=_ROOT,
            capture_output=True,
            text=True,
            timeout=5,
        ).stdout.strip()
        return sha + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def versions() -> dict[str, str]:
    """Versions of the libraries that decide the numbers (``missing`` for one not installed).

    Each library is imported (by name, hence ``__import__``) to read its ``__version__``.
    """
    out = {"python": platform.python_version(), "panicle-bench": package_version()}
    for mod in ("numpy", "scipy", "open3d", "cv2", "skimage", "torch", "pyrender", "sklearn"):
        try:
            m = __import__(mod)
            out[mod] = str(getattr(m, "__version__", "?"))
        except ImportError:
            out[mod] = "missing"
    return out


def config_dict(config: Any) -> Any:
    """A JSON-friendly view of a (possibly nested) frozen dataclass config."""
    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        return {f.name: config_dict(getattr(config, f.name)) for f in dataclasses.fields(config)}
    if isinstance(config, (list, tuple)):
        return [config_dict(c) for c in config]
    if isinstance(config, dict):
        return {str(k): config_dict(v) for k, v in config.items()}
    if isinstance(config, Path):
        return str(config)
    return config


def provenance(
    config: Any = None, seed: int | None = None, *, with_date: bool = True, **extra: Any
) -> dict[str, Any]:
    """The provenance block written beside results.

    ``with_date=False`` leaves out the wall-clock date, for files whose bytes
    must depend only on their inputs (the same seed gives the same bytes).
    """
    out: dict[str, Any] = {"version": package_version(), "git_commit": git_commit()}
    if with_date:
        out["date"] = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    return {
        **out,
        "seed": seed,
        "config": config_dict(config),
        "versions": versions(),
        **extra,
    }
