"""Self-sensing: estimate temperature, martensite fraction and position from voltage and current.

The wire's resistance R = v / i is the only measurement. An extended Kalman
filter (EKF) runs on the symbolic model: its prediction is the model's own RK4
step and its Jacobians are CasADi's exact derivatives of that step and of the
resistance output, built once as CasADi functions.

Observability, stated plainly (see ``docs/selfsensing.md``): R = ρ_e(ξ) l(ξ)² / V
depends on ξ only, not on T. The resistance therefore measures ξ (and the
position, x = stroke·(1 − ξ)) directly, while T is seen only through the way ξ
moves with T inside the transformation bands. Where ξ is saturated (cold and
fully martensitic, hot and fully austenitic) or flat (a reversal inside the
hysteresis loop), T is unobservable from R; the filter then runs the thermal
balance open loop with the known input power v·i, and its temperature variance
grows to the level the process noise and the stable thermal dynamics set — the
covariance says so rather than pretending. One piece of information the
linearisation misses is kept by a projection: the hysteresis band
ξ_C(T) ≤ ξ ≤ ξ_H(T) bounds T given ξ, so an estimate outside the band (widened
by the ξ uncertainty) is moved back onto it along T.

Zero voltage gives no current and no reading. In closed loop the
:class:`SelfSensingController` never applies less than a small sensing voltage
(:class:`SensingSettings`, default 0.5 V, ≈ 0.9 °C of self-heating at ambient);
the plant sees that voltage and the filter's prediction includes its heating.
Offline, rows with (near) zero voltage or a missing current are prediction-only.

Modules, one job each: :mod:`.ekf` (the filter and its settings), :mod:`.offline`
(the filter over a log, and the result), :mod:`.selfsensing` (the filter in closed
loop, wrapping a controller).
"""

from .ekf import EstimatorSettings, ExtendedKalmanFilter, filter_model
from .offline import (
    ESTIMATE_COLUMNS,
    EstimateRecorder,
    EstimationResult,
    estimate_log,
    estimate_signals,
)
from .selfsensing import SelfSensingController, SensingSettings, bench_factory

__all__ = ["EstimatorSettings", "ExtendedKalmanFilter", "EstimationResult", "estimate_signals",
           "estimate_log", "SensingSettings", "SelfSensingController", "bench_factory",
           "ESTIMATE_COLUMNS", "filter_model", "EstimateRecorder"]
