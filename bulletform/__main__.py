"""``python -m bulletform COMMAND [ARGS]``: the ``bulletform`` command (:mod:`bulletform.cli`)."""

import sys

from bulletform.cli import main

if __name__ == "__main__":
    sys.exit(main())
