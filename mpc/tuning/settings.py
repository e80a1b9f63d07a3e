"""What the autotuner optimises and how: :class:`TuningSettings` and its choices."""

from __future__ import annotations

from dataclasses import dataclass

from sma_casadi.controllers import ControllerLimits
from sma_casadi.errors import InputError
from sma_casadi.parameters import Parameters
from sma_casadi.reference import Sine, check_reference

__all__ = ["HESSIANS", "SOLVERS", "TuningSettings"]

#: Ipopt Hessians of :attr:`TuningSettings.hessian`
HESSIANS = ("gauss-newton", "limited-memory", "exact")
#: optimisers of :attr:`TuningSettings.solver`
SOLVERS = ("levenberg-marquardt", "ipopt")


@dataclass(frozen=True)
class TuningSettings:
    """What the tuner optimises and how.

    Parameters
    ----------
    references : tuple
        Tuning references (:class:`~sma_casadi.reference.Sine`, ``Step``); the
        objective sums them. Default: the design's sinusoid at 0.2 Hz.
    duration : float or None
        Length of each scenario [s]; None: each reference's default (two periods, ≥ 20 s).
    sample_time : float
        Controller period Ts [s].
    vmax, tmax : float
        Supply [V] and temperature limit [°C] (a path constraint of the optimisation).
    objective : {"ise", "iae"}
        Mean squared error [mm²] or mean absolute error [mm] over each whole run
        (the IAE is smoothed as √(e² + δ²) − δ for the optimiser only).
    effort_weight : float
        Weight of the effort term, mean (v / vmax)², added to each scenario's error.
    robust : float
        Relative perturbation p (e.g. 0.1 for ±10 %): 0 tunes on the model only;
        > 0 also on the four corners h0·(1 ± p), μ±·(1 ± p) (see :func:`robust_variants`).
    substeps : int
        Plant RK4 steps per sample inside the optimisation (the verification uses
        the simulator's default, 1 ms steps).
    smoothing : float
        Softplus width of the saturations and anti-windup for the optimiser [V, °C].
    iae_smoothing : float
        δ of the smoothed absolute value [mm].
    temperature_margin : float
        The optimiser keeps T ≤ tmax − margin [°C], so that the exact controller,
        which the smoothing and the coarse integration only approximate, stays below tmax.
    max_constraints : int
        Temperature constraints per scenario: longer runs are split into blocks
        whose log-sum-exp (a smooth upper bound of the block's maximum) is constrained.
    gain_range : float
        Gains stay within [g/R, g·R] of the SIMC rule's g (kd within [0, R·kp·Td]).
    max_iter : int
        Iterations per round (Ipopt iterations, or Levenberg–Marquardt trial points).
    solver : {"levenberg-marquardt", "ipopt"}
        ``"levenberg-marquardt"`` (default, :mod:`mpc.tuning.lm`): bounded LM on the
        residuals with the Gauss–Newton Hessian JᵀJ, tmax by a quadratic penalty
        while infeasible and by rejecting infeasible trial points after.
        ``"ipopt"``: interior point with the Hessian below and tmax as block
        constraints. Measured (``benchmarks/tune_speed.py``): LM needs the fewest
        simulations by far; see ``docs/tuning.md``.
    hessian : {"gauss-newton", "limited-memory", "exact"}
        Ipopt's Hessian (LM always uses Gauss–Newton): JᵀJ of the windowed residual
        Jacobian passed as ``hess_lag`` (constraint curvature dropped); L-BFGS; or the
        exact Hessian of the Lagrangian by forward-over-reverse AD.
    sensitivity_window : float or None
        Length [s] of the segments across which the Jacobian of the Gauss–Newton
        Hessian does not carry sensitivities (the residuals are the true run's).
        On this chaotic landscape the exact sensitivities of a whole run explode
        (|J| ≈ 10²⁸); windows keep them bounded. None: the whole run (exact J).
    mu_init, mu_strategy : float, str
        Ipopt's initial barrier parameter and its update. The start is feasible and
        far from tmax, and a large barrier on the many inactive temperature
        constraints would outweigh the (normalised, ≈ 1) objective: Ipopt would trade
        tracking for distance to tmax. Hence a small initial barrier.
    stall_iterations : int
        Stop a round after this many iterations without a better feasible iterate.
    restarts : int
        Restarts of the solver from the best verified gains (fresh quasi-Newton memory
        or damping),
        while they still lower the exact objective. If the exact controller
        overshoots tmax, the problem is re-solved with the margin widened by the overshoot.
    verbose : bool
        Print the solver's iterations.
    """

    references: tuple = (Sine(0.2),)
    duration: float | None = None
    sample_time: float = 0.01
    vmax: float = 10.0
    tmax: float = 90.0
    objective: str = "ise"
    effort_weight: float = 0.01
    robust: float = 0.0
    substeps: int = 1
    smoothing: float = 0.05
    iae_smoothing: float = 0.01
    temperature_margin: float = 0.3
    max_constraints: int = 1000
    gain_range: float = 20.0
    max_iter: int = 60
    restarts: int = 3
    solver: str = "levenberg-marquardt"
    hessian: str = "gauss-newton"
    sensitivity_window: float | None = 1.0
    mu_init: float = 1e-3
    mu_strategy: str = "adaptive"
    stall_iterations: int = 10
    verbose: bool = True

    def limits(self, params: Parameters, smoothing: float = 0.0) -> ControllerLimits:
        """The controller limits on this model.

        Parameters
        ----------
        params : Parameters
            Gives the ambient temperature (the cascade's lower temperature reference).
        smoothing : float
            0 for the exact controller, > 0 for the optimiser's smoothed one.

        Returns
        -------
        ControllerLimits
        """
        return ControllerLimits(sample_time=self.sample_time, vmax=self.vmax, tmax=self.tmax,
                                ambient_temperature=params.ambient_temperature,
                                smoothing=smoothing)

    def validate(self, params: Parameters) -> TuningSettings:
        """Raise :class:`InputError` for settings that cannot be tuned; return self.

        Parameters
        ----------
        params : Parameters
            The model (tmax must exceed its ambient temperature).

        Returns
        -------
        TuningSettings
            ``self``, unchanged.

        Raises
        ------
        InputError
            One line naming the first setting that cannot be tuned (no reference, tmax not
            above the ambient plus the margin, unknown solver, Hessian or objective, a
            non-positive vmax, window, sample time or duration, a sine at or above the
            Nyquist frequency, a reference outside the model's stroke, ...).
        """
        if not self.references:
            raise InputError("tuning needs at least one reference")
        if not self.tmax > params.ambient_temperature + self.temperature_margin:
            raise InputError(f"tmax {self.tmax:g} °C is infeasible: it must exceed the ambient "
                             f"temperature ({params.ambient_temperature:g} °C) by more than the "
                             f"margin ({self.temperature_margin:g} °C)")
        if not self.vmax > 0:
            raise InputError(f"vmax {self.vmax:g}: must be positive")
        if self.solver not in SOLVERS:
            raise InputError(f"solver {self.solver!r}: expected one of {', '.join(SOLVERS)}")
        if self.sensitivity_window is not None and not self.sensitivity_window > 0:
            raise InputError(f"sensitivity window {self.sensitivity_window:g}: must be > 0")
        if self.hessian not in HESSIANS:
            raise InputError(f"hessian {self.hessian!r}: expected one of {', '.join(HESSIANS)}")
        if self.objective not in ("ise", "iae"):
            raise InputError(f"objective {self.objective!r}: expected ise or iae")
        if not 0 <= self.robust < 1:
            raise InputError(f"robust {self.robust:g}: expected a fraction in [0, 1)")
        if not (self.sample_time > 0 and (self.duration is None or self.duration > 0)):
            raise InputError("sample time and duration must be positive")
        if self.substeps < 1 or self.max_iter < 1 or self.gain_range <= 1:
            raise InputError("substeps and max_iter must be ≥ 1, gain_range > 1")
        for reference in self.references:
            check_reference(reference, self.sample_time, 1e3 * params.stroke)
        return self


