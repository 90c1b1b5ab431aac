"""``python -m bulletform.learning.dataset_memory`` (the data set's memory benchmark): kept so older commands work; the
program is :mod:`bulletform.cli.dataset_memory`."""

import sys

from bulletform.cli.dataset_memory import *  # noqa: F403
from bulletform.cli.dataset_memory import main

if __name__ == "__main__":
    sys.exit(main())
