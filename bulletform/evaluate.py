"""``python -m bulletform.evaluate`` (evaluation protocols and one-off runs): kept so older commands work; the
program is :mod:`bulletform.cli.evaluate`."""

import sys

from bulletform.cli.evaluate import *  # noqa: F403
from bulletform.cli.evaluate import main

if __name__ == "__main__":
    sys.exit(main())
