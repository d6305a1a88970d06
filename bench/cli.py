"""The ``panicle`` command.

Exit codes: 0 success, 1 a failed check, 2 bad input (one line naming the
file and the problem on stderr, nothing written).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

log = logging.getLogger("panicle")

EXIT_OK, EXIT_CHECK_FAILED, EXIT_BAD_INPUT = 0, 1, 2


class BadInput(Exception):
    """Raised by a sub-command for input problems: one line, exit code 2."""


def _progress(total: int, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="view", file=sys.stderr, disable=None, dynamic_ncols=True)


# ------------------------------------------------------------------ synth


def cmd_synth(args: argparse.Namespace) -> int:
    from bench import synth

    try:
        config = synth.make_config(args.tier, args.panicles, seed=args.seed)
    except ValueError as exc:
        raise BadInput(str(exc)) from None
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise BadInput(f"{out}: exists and is not a folder")
    t0 = time.perf_counter()
    rows = synth.synth_dataset(out, config, progress_factory=lambda n: _progress(n, f"synth {args.tier}"))
    dt = time.perf_counter() - t0
    n_seeds = sum(int(r["gt_seed_count"]) for r in rows)
    print(f"wrote {len(rows)} panicles ({n_seeds} seeds) to {out} in {dt:.1f} s")
    return EXIT_OK


# ------------------------------------------------------------------ parser


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="panicle",
        description="Reconstruct sorghum panicles in 3D, count their seeds, and score reconstructions without ground truth.",
    )
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    s = sub.add_parser("synth", help="generate a synthetic dataset with full ground truth",
                       description="Write a synthetic dataset (format v1 plus gt/) of procedurally grown panicles.")
    s.add_argument("out", metavar="OUT", help="dataset folder to write (resumes when partly written)")
    s.add_argument("--tier", choices=("tiny", "small", "paper"), default="tiny", help="benchmark tier (default tiny)")
    s.add_argument("--panicles", type=int, default=None, metavar="N", help="number of panicles (default: the tier's)")
    s.add_argument("--seed", type=int, default=0, metavar="S", help="master random seed (default 0)")
    s.set_defaults(func=cmd_synth)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    from reconstruct.dataset import DatasetError

    try:
        return int(args.func(args) or 0)
    except (BadInput, DatasetError) as exc:
        print(f"panicle {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
