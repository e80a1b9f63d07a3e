"""Moved to :mod:`mpc.nmpc.rti`; this name is the same module (kept for old imports).

``import mpc.rti`` returns :mod:`mpc.nmpc.rti` itself, so that setting
``mpc.rti.QP_RESIDUAL_TOLERANCE`` still reaches the solver.
"""

import sys

from mpc.nmpc import rti as _rti

sys.modules[__name__] = _rti
