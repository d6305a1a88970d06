"""``python -m bench.cli``: the ``panicle`` command."""

import sys

from bench.cli import main

if __name__ == "__main__":  # not when a spawned worker process imports this module
    sys.exit(main())
