"""Compatibility module: the autotuner's Levenberg–Marquardt now lives in :mod:`mpc.tuning.lm`."""

from mpc.tuning.lm import LevenbergMarquardt, bounded_gauss_newton_step

__all__ = ["LevenbergMarquardt", "bounded_gauss_newton_step"]
