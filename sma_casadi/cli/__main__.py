"""``python -m sma_casadi.cli``: the console script."""

import sys

from . import console_main

sys.exit(console_main())
