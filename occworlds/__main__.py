"""``python -m occworlds``: the ``occworlds`` command line."""

import sys

from .cli import main

sys.exit(main())
