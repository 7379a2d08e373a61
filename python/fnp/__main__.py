"""``python -m fnp``: the ``fnp`` command line (`fnp.cli.main`)."""

import sys

from fnp.cli import main

if __name__ == "__main__":
    sys.exit(main())
