"""``python -m sensiplan``: the same command line as the ``sensiplan`` script."""

import sys

from sensiplan.cli import main

if __name__ == "__main__":
    sys.exit(main())
