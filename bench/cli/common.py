"""What every command shares: the exit codes and the progress bar."""

from __future__ import annotations

import sys

from tqdm import tqdm

EXIT_OK = 0
"""The command did what it was asked."""
EXIT_CHECK_FAILED = 1
"""A check ran and failed (``panicle check``: a figure got worse).  Python exits with 1 too on an
uncaught exception, which is a bug: its traceback is printed."""
EXIT_BAD_INPUT = 2
"""Bad input: one line on stderr names the file or option and the problem, nothing is written."""


def progress(total: int, desc: str) -> tqdm:
    """A progress bar on stderr counting ``total`` views; silent when stderr is not a terminal."""
    return tqdm(total=total, desc=desc, unit="view", file=sys.stderr, disable=None, dynamic_ncols=True)
