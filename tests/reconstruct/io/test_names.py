"""Ids read from files are names, never paths: the two escapes issue 20 found, and the pattern itself."""

from __future__ import annotations

import json
import shutil

import pytest

from bench.cli import main
from reconstruct.check import DatasetError, check_inside, name_problem
from reconstruct.io import load_dataset, load_panicle


@pytest.mark.parametrize(
    "name",
    ["../x", "..", "a/b", "a\\b", ".hidden", "-rf", "a..b", "x\x00y", "tab\there", " lead", "x" * 129, ""],
)
def test_unsafe_names_are_refused(name):
    assert name_problem(name) is not None


@pytest.mark.parametrize("name", ["p000", "DSC05138", "img_001.tif", "frame 01", "plot-3+rep=2", "a(1)"])
def test_ordinary_names_pass(name):
    assert name_problem(name) is None


def test_check_inside_is_lexical(tmp_path):
    assert check_inside(tmp_path / "a" / "b.png", tmp_path, what="image") == tmp_path / "a" / "b.png"
    with pytest.raises(DatasetError, match="lies outside"):
        check_inside(tmp_path / "a" / ".." / ".." / "b.png", tmp_path, what="image")


def _copy_panicle(tiny_dataset, tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    shutil.copytree(tiny_dataset / "p000", data / "p000")
    return data


def test_a_frame_id_with_parent_segments_is_refused_at_load(tiny_dataset, tmp_path, capsys):
    """The poses.json escape: frame id ``../../../x`` made stereo read and write outside the run."""
    data = _copy_panicle(tiny_dataset, tmp_path)
    poses = json.loads((data / "p000" / "poses.json").read_text())
    poses["frames"][0]["id"] = "../../../x"
    (data / "p000" / "poses.json").write_text(json.dumps(poses))
    with pytest.raises(DatasetError, match=r"poses.json: frame id '\.\./\.\./\.\./x' is not a safe name"):
        load_panicle(data / "p000")
    out = tmp_path / "run"
    assert main(["reconstruct", str(data), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "poses.json: frame id '../../../x' is not a safe name" in err[0]
    assert not (tmp_path / "x").exists() and not (tmp_path / "x.npz").exists()
    assert not out.exists() or not any(out.rglob("*.ply"))


def test_a_panicle_id_with_parent_segments_is_refused_at_load(tiny_dataset, tmp_path, capsys):
    """The panicles.csv escape: id ``../x`` reconstructed a panicle outside the dataset into RUN/../x."""
    data = _copy_panicle(tiny_dataset, tmp_path)
    shutil.copytree(tiny_dataset / "p001", tmp_path / "x")  # a panicle folder beside the dataset
    (data / "panicles.csv").write_text("panicle_id,variety\np000,a\n../x,b\n")
    with pytest.raises(
        DatasetError, match=r"panicles.csv: panicle id \(line 3\) '\.\./x' is not a safe name"
    ):
        load_dataset(data)
    out = tmp_path / "run"
    assert main(["reconstruct", str(data), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'../x' is not a safe name" in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data", "x"]
    assert sorted(p.name for p in (tmp_path / "x").iterdir()) == sorted(
        p.name for p in (tiny_dataset / "p001").iterdir()
    )


def test_duplicate_panicle_ids_are_refused(tiny_dataset, tmp_path):
    data = _copy_panicle(tiny_dataset, tmp_path)
    (data / "panicles.csv").write_text("panicle_id\np000\np000\n")
    with pytest.raises(DatasetError, match="appears twice"):
        load_dataset(data)
