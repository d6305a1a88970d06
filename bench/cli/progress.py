"""The progress bar of the commands that count views (``synth``, ``import``)."""

from __future__ import annotations

import sys

from tqdm import tqdm


def progress(total: int, desc: str) -> tqdm:
    """A progress bar on stderr counting ``total`` views; silent when stderr is not a terminal."""
    return tqdm(total=total, desc=desc, unit="view", file=sys.stderr, disable=None, dynamic_ncols=True)
