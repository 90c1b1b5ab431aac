"""``python -m bulletform.compare`` (paired comparison of evaluation folders): kept so older commands work; the
program is :mod:`bulletform.cli.compare`."""

import sys

from bulletform.cli.compare import *  # noqa: F403
from bulletform.cli.compare import main

if __name__ == "__main__":
    sys.exit(main())
