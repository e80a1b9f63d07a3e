"""The errors of code generation."""

from __future__ import annotations

from sma_casadi.errors import InputError

__all__ = ["CodegenError", "CompilerError"]


class CodegenError(InputError):
    """A controller or spec that cannot be generated as C (e.g. smoothed limits, compiled
    NMPC stages, a start-up rule that is not affine); ``str(err)`` is one line."""


class CompilerError(RuntimeError):
    """The C compiler or the compiled harness failed; the message holds its output."""
