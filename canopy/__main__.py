"""``python -m canopy``: the same as the ``canopy`` command."""

import sys

from canopy.cli import main

sys.exit(main())
