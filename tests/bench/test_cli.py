"""The ``panicle`` command itself: lazy command modules, and which errors become exit code 2."""

from __future__ import annotations

import argparse
import errno
import importlib.util
import subprocess
import sys
import types

import pytest

from bench.cli import COMMANDS, build_parser, main
from reconstruct.check import DatasetError, InputError


def test_help_imports_no_heavy_library():
    """`panicle --help` imports no command module, hence none of torch, Open3D or scikit-learn."""
    code = (
        "import sys\n"
        "from bench.cli import main\n"
        "try:\n"
        "    main(['--help'])\n"
        "except SystemExit:\n"
        "    pass\n"
        "heavy = ('torch', 'open3d', 'sklearn', 'cv2', 'tqdm', 'bench.experiments', 'reconstruct.pipeline')\n"
        "print(sorted(m for m in heavy if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.splitlines()[-1] == "[]"


def test_the_parser_and_the_module_table_name_the_same_commands():
    """COMMANDS (name -> module) and build_parser's sub-parsers are two lists kept in step by hand: the
    same names, in the same order (argparse has no public accessor for a parser's sub-parsers)."""
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert list(sub.choices) == list(COMMANDS)


def test_every_command_has_a_module():
    assert all(importlib.util.find_spec(m) is not None for m in COMMANDS.values())


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    assert main(["validate", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err
    assert err == f"panicle validate: error: {tmp_path / 'none'}: no noise.csv or ablation.csv " + (
        "(run `panicle noise` or `panicle ablate` first)\n"
    )


def _command(monkeypatch, exc: BaseException) -> None:
    """Make `panicle validate` run a stand-in command that raises ``exc``."""

    def run(args):
        raise exc

    module = types.ModuleType("fake_command")
    module.run = run
    monkeypatch.setitem(sys.modules, "fake_command", module)
    monkeypatch.setitem(COMMANDS, "validate", "fake_command")


@pytest.mark.parametrize("exc", [InputError("bad --thing"), DatasetError("data.csv: bad --thing")])
def test_input_errors_exit_2(monkeypatch, capsys, exc):
    _command(monkeypatch, exc)
    assert main(["validate", "RUN"]) == 2
    assert capsys.readouterr().err == f"panicle validate: error: {exc}\n"


def test_other_errors_are_bugs_with_a_traceback(monkeypatch):
    """A ValueError that is not an InputError is not bad input: it propagates (traceback, exit 1)."""
    _command(monkeypatch, ValueError("a bug"))
    with pytest.raises(ValueError, match="a bug"):
        main(["validate", "RUN"])


def test_interrupt_exits_130(monkeypatch, capsys):
    _command(monkeypatch, KeyboardInterrupt())
    assert main(["validate", "RUN"]) == 130
    assert capsys.readouterr().err == "interrupted\n"


@pytest.mark.parametrize(
    "exc",
    [
        OSError(errno.ENOSPC, "No space left on device", "/full/run/cloud.ply"),
        OSError(errno.EROFS, "Read-only file system", "/ro/run"),
        PermissionError(errno.EACCES, "Permission denied", "/locked/run"),
    ],
)
def test_machine_failures_are_one_line_and_exit_1(monkeypatch, capsys, exc):
    """Disk full, read-only or forbidden folders are the machine's problem: one line, exit 1, no traceback
    (as root the suite cannot make a folder unwritable, so the command raises them itself)."""
    _command(monkeypatch, exc)
    assert main(["validate", "RUN"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and exc.filename in err[0] and exc.strerror in err[0]


def test_an_environment_problem_is_exit_1(monkeypatch, capsys):
    from reconstruct.check import EnvironmentProblem

    _command(monkeypatch, EnvironmentProblem("--scheduler tcp://x:1: no Dask scheduler answered"))
    assert main(["validate", "RUN"]) == 1
    assert (
        capsys.readouterr().err
        == "panicle validate: error: --scheduler tcp://x:1: no Dask scheduler answered\n"
    )


def test_other_os_errors_are_still_bugs(monkeypatch):
    _command(monkeypatch, OSError(errno.EBADF, "Bad file descriptor"))
    with pytest.raises(OSError):
        main(["validate", "RUN"])
