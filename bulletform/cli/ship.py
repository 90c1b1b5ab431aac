"""``bulletform ship``: :mod:`bulletform.learning.ship`'s command line (copy a run's policy into
the package)."""

import sys

from bulletform.learning.ship import main

if __name__ == "__main__":
    sys.exit(main())
