"""The NMPC's own error type: a setting or a problem its formulation or solvers cannot take."""

from __future__ import annotations

from sma_casadi.errors import InputError

__all__ = ["NMPCError"]


class NMPCError(InputError):
    """Bad NMPC input (a setting, a transcription a solver cannot use, a guide rule).

    An :class:`~sma_casadi.errors.InputError` (so a ``ValueError``): the CLI prints it
    as one line, and code generation passes it on unchanged.
    """
