"""PID and cascade-PID autotuning by trajectory optimisation (single shooting).

The closed loop — the controller's CasADi step function and the plant's RK4
step, the very functions :func:`sma_casadi.closedloop.run_closed_loop` simulates
with — is unrolled with ``mapaccum`` over each tuning scenario, with the gains
as the only decision variables and θ fixed numerically. The objective, tracking
error plus a small effort term, is a sum of squares ‖r(q)‖² of residuals over
the run, minimised under ``T ≤ tmax`` along the whole trajectory by

- bounded Levenberg–Marquardt on r with the Gauss–Newton Hessian JᵀJ
  (:mod:`mpc.tuning.lm`, the default), or
- Ipopt with exact gradients and a Gauss–Newton (``hess_lag``), limited-memory
  or exact Hessian (:mod:`mpc.tuning.ipopt`; ``TuningSettings.solver`` / ``hessian``).

Only the optimiser sees a smoothed controller (softplus saturations and
anti-windup, ``ControllerLimits.smoothing``) and a coarser plant integration
(``TuningSettings.substeps``). The result is then re-simulated with the exact
controller on the default simulation, and accepted only if it respects tmax
there and beats the start there; otherwise :class:`TuningFailed` is raised.

Modules, by job:

- :mod:`~mpc.tuning.settings`: :class:`TuningSettings` and the solver/Hessian choices;
- :mod:`~mpc.tuning.kinds`: the controller kinds, controller and gains from a kind;
- :mod:`~mpc.tuning.scenarios`: references × robust plant variants;
- :mod:`~mpc.tuning.scaling`: decision variables ↔ gains, bounds;
- :mod:`~mpc.tuning.problem`: the unrolled closed-loop problem (:class:`TuningProblem`);
- :mod:`~mpc.tuning.lm`, :mod:`~mpc.tuning.ipopt`: the two solvers;
- :mod:`~mpc.tuning.evaluate`: exact re-simulation of gains;
- :mod:`~mpc.tuning.solve`: the restart loop, :func:`tune_gains`;
- :mod:`~mpc.tuning.result`, :mod:`~mpc.tuning.plots`: :class:`TuningResult`, its figure.
"""

from .evaluate import evaluate_gains, exact_objective
from .kinds import CONTROLLER_KINDS, gains_from_vector, make_controller
from .problem import TuningProblem, block_maximum, error_residual
from .result import TuningFailed, TuningResult
from .scaling import GainScaling
from .scenarios import TuningScenario, robust_variants, tuning_scenarios
from .settings import HESSIANS, SOLVERS, TuningSettings
from .solve import tune_gains

__all__ = ["TuningSettings", "TuningScenario", "TuningResult", "TuningFailed", "tune_gains",
           "tuning_scenarios", "robust_variants", "evaluate_gains", "exact_objective",
           "make_controller", "GainScaling", "TuningProblem", "CONTROLLER_KINDS", "HESSIANS",
           "SOLVERS", "gains_from_vector", "error_residual", "block_maximum"]
