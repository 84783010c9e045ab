"""``python -m occworlds``: the ``occworlds`` command line."""

import sys

from .cli import main

if __name__ == "__main__":  # imported by tools that walk the package, it runs nothing
    sys.exit(main())
