"""``python -m bulletform.bench`` (the benchmarks): kept so older commands work; the
program is :mod:`bulletform.cli.bench`."""

import sys

from bulletform.cli.bench import *  # noqa: F403
from bulletform.cli.bench import main

if __name__ == "__main__":
    sys.exit(main())
