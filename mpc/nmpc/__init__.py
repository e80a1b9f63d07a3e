"""Nonlinear MPC of an SMA wire on the symbolic model (real-time iteration by default).

The optimal control problem over a horizon of ``N`` intervals, solved every sample:

    min  Σ_j ℓ_j [w_p (p_j − r_j)² + w_g (heat_j·max(T_H(r_j) − T_j, 0)²
                                          + cool_j·max(T_j − T_C(r_j), 0)²)]
         + w_Δ Σ_j (u_j − u_{j−1})² + Σ_j (ρ s_j + w_s s_j²)
    s.t. x_{j+1} = Φ(x_j, u_j)               (the pluggable transcription, RK4 multiple shooting)
         0 ≤ u_j ≤ 1,  T_j − s_j ≤ tmax − margin,  s_j ≥ 0,  x_0 = measured state

Formulation choices (their measurements are in docs/nmpc.md):

- **Input u = (v / vmax)²**, the normalised electrical power. The heat input is v²/R,
  so with v itself as the decision variable every gradient vanishes at v = 0; in
  u the thermal dynamics are affine, and 0 ≤ u ≤ 1 is exactly 0 ≤ v ≤ vmax.
- **Temperature guides** ``T_H(r)``, ``T_C(r)``: the temperatures at which the major
  heating and cooling curves give the reference. Far from the transformation the
  hysteresis is flat, so the position cost alone has zero gradient and a
  gradient-based NMPC stays where it is. Where the reference rises T is pulled up to
  T_H(r_j), where it falls down to T_C(r_j) (:func:`guide_switches`); one-sided, and
  consistent with the position cost, so the weight can stay small.
- **Soft temperature limit with an exact (L1) penalty** ρ s: ρ exceeds any
  multiplier the hard constraint would have, so the soft problem has the same
  solution whenever the hard one is feasible, and stays solvable when it is not.
- **Real-time iteration** (the default ``rti``, :mod:`mpc.nmpc.rti`): one Gauss–Newton
  step per sample, linearised at a simulation of the shifted plan, condensed onto
  the inputs and solved by ``daqp``, then a line search on the nonlinear cost.
- **Shifted warm start** of primal and dual variables (:mod:`mpc.nmpc.warmstart`).

The model state is (T, ξ) with T measured and ξ = 1 − position / stroke (clipped
to [0, 1]) from the position sensor: the position is a direct measurement of ξ,
so no observer is needed on the nominal benchmark. ``NMPCSettings(offset_free=True)``
instead estimates integrating disturbances on the heat balance and on the position
output (:mod:`~mpc.nmpc.disturbance`) and predicts with them.

Modules, in the order the data flows:

- :mod:`~mpc.nmpc.settings`: :class:`NMPCSettings`, :data:`SOLVERS`;
- :mod:`~mpc.nmpc.grid`: the interval lengths and node references;
- :mod:`~mpc.nmpc.guides`: power ↔ voltage, guide temperatures and switches, feedforward;
- :mod:`~mpc.nmpc.transcription`: multiple shooting, collocation;
- :mod:`~mpc.nmpc.formulation`: the NLP as frozen :class:`NMPCLayout` and
  :class:`NMPCSymbols` (the contract every solver consumes);
- :mod:`~mpc.nmpc.warmstart`: first guess, shift, the fallback Function;
- :mod:`~mpc.nmpc.rti`, :mod:`~mpc.nmpc.nlpsol`: the solvers;
- :mod:`~mpc.nmpc.problem`: :class:`NMPC` (one solve), :class:`NMPCPlan`;
- :mod:`~mpc.nmpc.disturbance`: the offset-free NMPC's disturbance model and filter;
- :mod:`~mpc.nmpc.controller`: :class:`NMPCController` (the stepped controller).
"""

from .controller import NMPCController, bench_factory, bench_factory_offset_free
from .disturbance import DisturbanceEstimator, detectability
from .errors import NMPCError
from .formulation import Formulation, NMPCLayout, NMPCSymbols, build_formulation
from .grid import NodeGrid, graded_multiples
from .guides import (
    cooling_time_constant,
    curve_temperatures,
    feedforward_function,
    guide_switches,
    voltage_of_power,
)
from .nlpsol import ACCEPTED_STATUS, gauss_newton_hessian
from .problem import NMPC, NMPCPlan
from .rti import RTISolver
from .settings import SOLVERS, DisturbanceSettings, NMPCSettings

__all__ = ["NMPCSettings", "NMPC", "NMPCPlan", "NMPCController", "bench_factory",
           "bench_factory_offset_free", "DisturbanceSettings", "DisturbanceEstimator",
           "detectability",
           "SOLVERS", "ACCEPTED_STATUS", "NMPCError", "NMPCLayout", "NMPCSymbols",
           "Formulation", "build_formulation", "NodeGrid", "RTISolver",
           "cooling_time_constant", "curve_temperatures", "feedforward_function",
           "gauss_newton_hessian", "graded_multiples", "guide_switches", "voltage_of_power"]
