"""The exit codes of every command, in a module of their own so that :func:`bench.cli.main` and each
command's module share them.  It imports nothing; ``panicle --help`` still loads numpy, through the
error vocabulary (:mod:`reconstruct.check`) that :mod:`bench.cli` imports at its top."""

EXIT_OK = 0
"""The command did what it was asked."""
EXIT_CHECK_FAILED = 1
"""A check ran and failed (``panicle check``: a figure got worse).  Python exits with 1 too on an
uncaught exception, which is a bug: its traceback is printed."""
EXIT_ENVIRONMENT = 1
"""The machine failed the command (disk full, read-only folder, unreachable scheduler): one line on
stderr, no traceback, nothing half-written kept."""
EXIT_BAD_INPUT = 2
"""Bad input: one line on stderr names the file or option and the problem, nothing is written."""
EXIT_INTERRUPTED = 130
"""Ctrl-C: the shell's code for a process ended by SIGINT (128 + 2)."""
