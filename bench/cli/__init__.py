"""The ``panicle`` command.

Exit codes: 0 success, 1 a failed check or a failure of the machine (disk full,
read-only, unreachable scheduler: one line), 2 bad input (one line naming the
file and the problem on stderr, nothing written), 130 Ctrl-C.  Bad input is a
:class:`reconstruct.check.InputError` (its subclasses ``DatasetError``,
``CloudError`` and ``ReportError`` included), or a path option that names a file
where a folder belongs; any other exception is a bug and surfaces as a
traceback (exit 1).
"""

from __future__ import annotations

import errno
import importlib
import logging
import os
import sys

from bench.cli.common import EXIT_BAD_INPUT, EXIT_ENVIRONMENT, EXIT_INTERRUPTED
from bench.cli.parser import COMMANDS, build_parser
from reconstruct.check import EnvironmentProblem, InputError

ENVIRONMENT_ERRNOS = frozenset(
    {errno.ENOSPC, errno.EROFS, errno.EACCES, errno.EPERM, errno.EDQUOT, errno.EIO, errno.EMFILE}
)
"""Errors of the machine rather than of the input or the code (disk full, read-only, permission,
quota, I/O): one line and exit 1 (:data:`bench.cli.common.EXIT_ENVIRONMENT`), no traceback."""

__all__ = ["main", "build_parser", "COMMANDS"]

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")


def main(argv: list[str] | None = None) -> int:
    """Run one ``panicle`` command line (``sys.argv[1:]`` when ``argv`` is None); returns the exit code."""
    name = "panicle"
    try:
        try:
            args = build_parser().parse_args(argv)
        except SystemExit as exc:  # a usage error (its one line is printed) is a return code, as the rest
            if exc.code in (0, None):  # --help
                raise
            return int(exc.code) if isinstance(exc.code, int) else EXIT_BAD_INPUT
        name = f"panicle {args.command}"
        level = logging.DEBUG if args.verbose else logging.INFO
        logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
        # The command's module is imported by name only now that it runs (pip's command registry does
        # the same), so `panicle --help` and a usage error answer in a fraction of a second, and the light
        # commands start without torch, Open3D or scikit-learn, which the heavy commands' modules import.
        command = importlib.import_module(COMMANDS[args.command])
        return int(command.run(args) or 0)
    except InputError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (NotADirectoryError, FileExistsError, IsADirectoryError) as exc:
        # a path option names a file where a folder belongs (or the reverse): the user's input
        print(f"{name}: error: {exc.filename}: {exc.strerror}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except UnicodeDecodeError as exc:  # a text file in another encoding, read without a file name at hand
        print(f"{name}: error: a text file is not UTF-8 ({exc.reason} at byte {exc.start})", file=sys.stderr)
        return EXIT_BAD_INPUT
    except EnvironmentProblem as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return EXIT_ENVIRONMENT
    except OSError as exc:
        if exc.errno not in ENVIRONMENT_ERRNOS:
            raise
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"{name}: error: {where}{exc.strerror} (nothing half-written was kept)", file=sys.stderr)
        return EXIT_ENVIRONMENT
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
