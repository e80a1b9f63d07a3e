"""The physical limit: offline optimal control of a whole run (the benchmark's ``oracle`` row).

One optimisation over the whole run with full knowledge of the reference and the
exact plant model (the plant's own RK4 step, same sample time, same limits
0 ≤ v ≤ vmax and T ≤ tmax as a hard constraint), minimising the squared position
error over the run; the benchmark reports it, like every row, over the last full
period. With ``OracleSettings.lead_weight = 0`` only that period counts, which no
controller with the same limits can beat (up to the solver finding a local
optimum), but which exploits the scoring window (see ``lead_weight``).

Tractability on long runs (0.005 Hz: 40 000 samples): the input is piecewise
constant on blocks of samples, at most ``window_intervals`` blocks over the
metrics window and ``lead_intervals`` blocks over the lead-in before it. Where
a block is one sample (the window of every run at ≥ 0.05 Hz with the defaults)
the input is free at every sample, as a controller's; coarser blocks restrict
it, which at those slow references is a negligible restriction. Each block's
position error is summed over every sample inside it, and T ≤ tmax is imposed at
block boundaries (under a constant input the temperature is monotone within a block).

The initial guess is a feasible closed-loop run on the same plant and reference
(the NMPC's when given — the benchmark passes its run —, else the cascade PID's;
the dead zone of the hysteresis makes u = 0 a stationary point). The optimised
input is played back on the exact plant, and the guess's own input is kept if
Ipopt did not improve on it (both are feasible open-loop inputs of the same
deterministic plant), so the oracle is never worse than the run it started from;
``OracleSolution.improved`` and ``status`` say what happened. The input is
u = (v / vmax)², as in :mod:`mpc.nmpc`.
"""

from .controller import OracleController, bench_factory, sine_from_preview
from .settings import OracleSettings, settings_for_period
from .solve import OracleSolution, solve_oracle

__all__ = ["OracleSettings", "OracleSolution", "solve_oracle", "OracleController",
           "bench_factory", "settings_for_period", "sine_from_preview"]
