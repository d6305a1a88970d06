"""Atomic writers of files and folders (`reconstruct.io.files`), and the PNG header reader."""

from __future__ import annotations

import os

import numpy as np
import pytest

from reconstruct.check import DatasetError
from reconstruct.io import (
    atomic_path,
    progress_bar,
    read_png_header,
    staged_folder,
    staged_subfolders,
    write_png,
    write_text,
)


def test_atomic_path_mode(tmp_path):
    write_text(tmp_path / "a.txt", "x")
    assert oct((tmp_path / "a.txt").stat().st_mode & 0o777) == "0o600"  # mkstemp's, kept as it was
    with atomic_path(tmp_path / "b.txt", mode=0o644) as tmp:
        tmp.write_text("y")
    assert oct((tmp_path / "b.txt").stat().st_mode & 0o777) == "0o644"
    assert sorted(os.listdir(tmp_path)) == ["a.txt", "b.txt"]


def test_atomic_path_leaves_nothing_on_error(tmp_path):
    (tmp_path / "a.txt").write_text("old")
    with pytest.raises(RuntimeError), atomic_path(tmp_path / "a.txt") as tmp:
        tmp.write_text("new")
        raise RuntimeError("interrupted")
    assert (tmp_path / "a.txt").read_text() == "old"
    assert os.listdir(tmp_path) == ["a.txt"]


def test_staged_folder_appears_whole_or_not_at_all(tmp_path):
    target = tmp_path / "new" / "deeper" / "p"
    with pytest.raises(RuntimeError), staged_folder(target) as tmp:
        (tmp / "f.txt").write_text("x")
        raise RuntimeError("failed half way")
    assert os.listdir(tmp_path) == []  # the parents made for it are gone too
    with staged_folder(target) as tmp:
        (tmp / "f.txt").write_text("x")
        assert not target.exists()
    assert os.listdir(target) == ["f.txt"]
    with pytest.raises(DatasetError, match="already exists"), staged_folder(target):
        pass
    with (
        pytest.raises(
            DatasetError, match=r"p: already exists; import into a new folder \(or delete it first\)"
        ),
        staged_folder(target, action="import"),
    ):
        pass


def test_progress_bar_is_closed_however_the_block_ends():
    log = []

    class Bar:
        def __init__(self, total):
            log.append(("open", total))

        def update(self, n):
            log.append(("update", n))

        def close(self):
            log.append(("close",))

    with progress_bar(Bar, 2) as bar:
        bar.update(1)
    with pytest.raises(RuntimeError), progress_bar(Bar, 3) as bar:
        raise RuntimeError("failed half way")
    assert log == [("open", 2), ("update", 1), ("close",), ("open", 3), ("close",)]
    with progress_bar(None, 5) as bar:  # no factory: a bar that shows nothing
        bar.update(1)


def test_staged_subfolders_replace_all_or_nothing(tmp_path):
    for name in ("masks", "scores"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "old").write_text(name)
    with pytest.raises(RuntimeError), staged_subfolders(tmp_path, ("masks", "scores")) as stage:
        (stage / "masks").mkdir()
        raise RuntimeError("failed before scores/")
    assert sorted(os.listdir(tmp_path)) == ["masks", "scores"]
    assert os.listdir(tmp_path / "masks") == ["old"]
    with staged_subfolders(tmp_path, ("masks", "scores")) as stage:
        for name in ("masks", "scores"):
            (stage / name).mkdir()
            (stage / name / "new").write_text(name)
    assert sorted(os.listdir(tmp_path)) == ["masks", "scores"]
    assert os.listdir(tmp_path / "masks") == ["new"] and os.listdir(tmp_path / "scores") == ["new"]


def test_png_header(tmp_path):
    write_png(tmp_path / "g.png", np.zeros((5, 7), np.uint16))
    write_png(tmp_path / "c.png", np.zeros((3, 4, 3), np.uint8))
    assert read_png_header(tmp_path / "g.png") == (5, 7, 16, 0)
    assert read_png_header(tmp_path / "c.png") == (3, 4, 8, 2)
    (tmp_path / "t.png").write_bytes((tmp_path / "c.png").read_bytes()[:24])  # ends inside IHDR
    assert read_png_header(tmp_path / "t.png") == (3, 4, None, None)
    (tmp_path / "x.png").write_text("not a png")
    assert read_png_header(tmp_path / "x.png") is None
    with pytest.raises(DatasetError, match="cannot read"):
        read_png_header(tmp_path / "missing.png")
