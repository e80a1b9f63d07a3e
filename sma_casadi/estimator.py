"""Self-sensing (old import path): see :mod:`sma_casadi.estimation`.

``from sma_casadi.estimator import ...`` keeps working; the code lives in
:mod:`sma_casadi.estimation.ekf`, :mod:`~sma_casadi.estimation.offline` and
:mod:`~sma_casadi.estimation.selfsensing`.
"""

from .estimation import (
    ESTIMATE_COLUMNS,
    EstimationResult,
    EstimatorSettings,
    ExtendedKalmanFilter,
    SelfSensingController,
    SensingSettings,
    bench_factory,
    estimate_log,
    estimate_signals,
    filter_model,
)

__all__ = ["EstimatorSettings", "ExtendedKalmanFilter", "EstimationResult", "estimate_signals",
           "estimate_log", "SensingSettings", "SelfSensingController", "bench_factory",
           "ESTIMATE_COLUMNS", "filter_model"]
