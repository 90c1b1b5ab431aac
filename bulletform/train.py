"""``python -m bulletform.train`` (DAgger training): kept so older commands work; the
program is :mod:`bulletform.cli.train`."""

import sys

from bulletform.cli.train import *  # noqa: F403
from bulletform.cli.train import main

if __name__ == "__main__":
    sys.exit(main())
