"""Moved to :mod:`mpc.nmpc.transcription`; this name is the same module (kept for old imports)."""

import sys

from mpc.nmpc import transcription as _transcription

sys.modules[__name__] = _transcription
