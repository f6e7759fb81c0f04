"""``python -m studies.cli``: the ``crane`` command line."""

import sys

from . import main

sys.exit(main())
