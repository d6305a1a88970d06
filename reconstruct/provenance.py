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
from importlib.metadata import PackageNotFoundError, version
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


_DISTRIBUTIONS = {
    "numpy": "numpy",
    "scipy": "scipy",
    "open3d": "open3d",
    "cv2": None,
    "skimage": "scikit-image",
    "torch": "torch",
    "pyrender": "pyrender",
    "sklearn": "scikit-learn",
}
"""The libraries that decide the numbers, by module name, each with the distribution whose installed
version equals the module's ``__version__`` (None: the module is imported to read it)."""


def versions() -> dict[str, str]:
    """Versions of the libraries that decide the numbers (``missing`` for one not installed).

    Keys: ``python``, ``panicle-bench`` and the module names of :data:`_DISTRIBUTIONS`, in this order.
    """
    return dict(_versions())


@functools.lru_cache(maxsize=1)
def _versions() -> dict[str, str]:
    """:func:`versions`, computed once per process.

    The installed distribution's metadata gives each version without importing the library (torch,
    open3d and pyrender take seconds to import, and pyrender is an optional back end).  OpenCV's
    distribution (``opencv-python-headless 5.1.0.95``) carries a build number that ``cv2.__version__``
    (``5.1.0``) does not, so cv2 alone is imported and asked.
    """
    out = {"python": platform.python_version(), "panicle-bench": package_version()}
    for mod, dist in _DISTRIBUTIONS.items():
        out[mod] = _module_version(mod) if dist is None else _dist_version(dist)
    return out


def _dist_version(dist: str) -> str:
    """Installed version of distribution ``dist``, or ``missing``."""
    try:
        return version(dist)
    except PackageNotFoundError:
        return "missing"


def _module_version(mod: str) -> str:
    """``__version__`` of module ``mod`` (imported by name, hence ``__import__``), or ``missing``."""
    try:
        return str(getattr(__import__(mod), "__version__", "?"))
    except ImportError:
        return "missing"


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
