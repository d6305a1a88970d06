"""Atomic, deterministic file writers shared by every stage.

Every file the suite writes goes through :func:`atomic_path`: the content is
written to a temporary file in the destination folder and renamed over the
target only when complete, so an interrupted run never leaves a partial file
(and a resumed run can trust that any file present is whole).  Folders that
must appear whole (an imported panicle, a panicle's ``masks/`` and
``scores/``) are built in a staging folder and moved into place with
:func:`staged_folder` and :func:`staged_subfolders`; :func:`progress_bar` is
the optional progress bar of the writers that take a ``progress_factory``
(the importers).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from reconstruct.check import DatasetError, InputError


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, *, mode: int | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` on success.

    On an exception (``BaseException``, so an interrupt too) the temporary file
    is removed and ``path`` is untouched.  The folder of ``path`` is created
    when missing.

    Parameters
    ----------
    path : str or PathLike
        The file to write.
    mode : int, optional
        Permission bits given to the file before it is renamed into place.
        None keeps those of :func:`tempfile.mkstemp`, 0o600 (owner only).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + path.suffix, dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        if mode is not None:
            os.chmod(tmp_path, mode)
        os.replace(tmp_path, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


@contextlib.contextmanager
def staged_folder(target: str | os.PathLike, *, action: str = "write") -> Iterator[Path]:
    """Yield a temporary folder beside ``target``; rename it onto ``target`` on success.

    On any error the temporary folder is removed, and so are the parent
    folders created for it when they are left empty: a failed write leaves
    the file system as it was.

    Parameters
    ----------
    target : str or PathLike
        The folder to create; it must not exist.
    action : str
        What the caller does, for the message when ``target`` exists
        (``"<target>: already exists; <action> into a new folder (or delete it first)"``).

    Raises
    ------
    DatasetError
        When ``target`` exists or its folder cannot be created.
    """
    target = Path(target)
    if target.exists():
        raise DatasetError(f"{target}: already exists; {action} into a new folder (or delete it first)")
    created: list[Path] = []
    parent = target.parent
    while not parent.exists():
        created.append(parent)
        parent = parent.parent
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.staging-", dir=target.parent))
    except OSError as exc:
        raise DatasetError(f"{target}: cannot create the folder ({exc.strerror})") from None
    try:
        yield tmp
        os.rename(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        for d in created:  # innermost first
            with contextlib.suppress(OSError):
                d.rmdir()
        raise


@contextlib.contextmanager
def staged_subfolders(folder: str | os.PathLike, names: tuple[str, ...]) -> Iterator[Path]:
    """Replace the sub-folders ``folder/<name>`` all or nothing.

    Yields an empty staging folder inside ``folder`` (``.staging-`` and a
    random part); the caller builds ``stage/<name>`` for each of ``names``.
    When the block ends without an error, each ``folder/<name>`` is replaced by
    ``stage/<name>`` (old ones moved aside first; all or nothing); the staging folder, with the old
    sub-folders, is removed whatever happens.

    Parameters
    ----------
    folder : str or PathLike
        An existing folder.
    names : tuple of str
        The sub-folders to replace (or create, where missing).
    """
    folder = Path(folder)
    stage = Path(tempfile.mkdtemp(prefix=".staging-", dir=folder))
    try:
        yield stage
        _swap_in(stage, folder, names)
    finally:
        shutil.rmtree(stage, ignore_errors=True)


class _NoProgress:
    """The progress bar of a caller that gave none: shows nothing."""

    def update(self, n: int) -> None:
        """Count ``n`` more steps (nothing to show)."""

    def close(self) -> None:
        """End the bar (nothing to close)."""


@contextlib.contextmanager
def progress_bar(factory: Callable[[int], Any] | None, total: int) -> Iterator[Any]:
    """Yield ``factory(total)`` and close it when the block ends, however it ends.

    Parameters
    ----------
    factory : callable, optional
        ``factory(total)`` returns a bar with ``update(n)`` and ``close()`` (a tqdm bar, say);
        None yields a bar that shows nothing, so that callers update it unconditionally.
    total : int
        The number of steps the block will count.
    """
    bar = factory(total) if factory else _NoProgress()
    try:
        yield bar
    finally:
        bar.close()


def _swap_in(stage: Path, folder: Path, names: tuple[str, ...]) -> None:
    """Move ``stage/<name>`` to ``folder/<name>`` for each name, all or nothing.

    The existing ``folder/<name>`` are first moved aside to ``stage/<name>.old``
    (renames in one file system, so each step is atomic); on an error every
    move made is undone.
    """
    moved_old: list[tuple[Path, Path]] = []
    moved_new: list[Path] = []
    try:
        for name in names:
            if (folder / name).exists():
                old = stage / f"{name}.old"
                os.rename(folder / name, old)
                moved_old.append((old, folder / name))
        for name in names:
            os.rename(stage / name, folder / name)
            moved_new.append(folder / name)
    except BaseException:
        for p in moved_new:
            shutil.rmtree(p, ignore_errors=True)
        for old, orig in moved_old:
            os.rename(old, orig)
        raise


def _json_default(obj: Any) -> Any:
    """JSON form of the numpy scalars and arrays and the paths that results hold."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot serialise {type(obj).__name__} to JSON")


def dumps_json(obj: Any) -> str:
    """Deterministic JSON text (sorted keys are *not* forced: insertion order is kept)."""
    return json.dumps(obj, indent=1, default=_json_default, allow_nan=True) + "\n"


def write_json(path: str | os.PathLike, obj: Any) -> None:
    """Write ``obj`` as JSON, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(dumps_json(obj))


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write text atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_png(path: str | os.PathLike, image: np.ndarray) -> None:
    """Write a uint8 (h, w) / (h, w, 3) RGB or uint16 (h, w) PNG atomically.

    RGB arrays are in RGB order (converted for OpenCV).  Output bytes depend
    only on the pixels (fixed compression level), so files are reproducible.
    """
    image = np.asarray(image)
    if image.dtype not in (np.uint8, np.uint16):
        raise InputError(f"PNG must be uint8 or uint16; got {image.dtype} for {path}")
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    with atomic_path(path) as tmp:
        ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 3])
        if not ok:
            raise OSError(f"{path}: PNG encoding failed")
        tmp.write_bytes(buf.tobytes())


def write_npy(path: str | os.PathLike, array: np.ndarray) -> None:
    """Write a .npy file atomically."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.save(fh, np.asarray(array), allow_pickle=False)
