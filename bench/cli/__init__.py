"""The ``panicle`` command.

Exit codes: 0 success, 1 a failed check, 2 bad input (one line naming the
file and the problem on stderr, nothing written).  Bad input is exactly a
:class:`reconstruct.check.InputError` (its subclasses ``DatasetError``,
``CloudError`` and ``ReportError`` included); any other exception is a bug and
surfaces as a traceback (exit 1).
"""

from __future__ import annotations

import importlib
import logging
import os
import sys

from bench.cli.common import EXIT_BAD_INPUT, EXIT_INTERRUPTED
from bench.cli.parser import COMMANDS, build_parser
from reconstruct.check import InputError

__all__ = ["main", "build_parser", "COMMANDS"]

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")


def main(argv: list[str] | None = None) -> int:
    """Run one ``panicle`` command line (``sys.argv[1:]`` when ``argv`` is None); returns the exit code."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s"
    )
    # The command's module is imported by name only now that it runs (pip's command registry does the
    # same), so `panicle --help` and a usage error answer in a fraction of a second, and the light
    # commands start without torch, Open3D or scikit-learn, which the heavy commands' modules import.
    try:
        command = importlib.import_module(COMMANDS[args.command])
        return int(command.run(args) or 0)
    except InputError as exc:
        print(f"panicle {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
