"""``python -m sma_casadi.cli``: the console script."""

import sys

from . import main

sys.exit(main())
