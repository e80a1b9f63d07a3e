"""The wire as a python-control system: discrete nonlinear, and linearised on a branch.

The system is discrete on purpose: the model holds the voltage over a sample
(zero-order hold), while a continuous ``control.nlsys`` simulated by
``input_output_response`` interpolates the input linearly between samples and
so differs from :func:`sma_casadi.simulate` on a step (measured in docs/interop.md,
"python-control").
"""

from __future__ import annotations

import numpy as np

from ..frames import optional_import
from ..hysteresis import curve_temperature
from ..limits import check_sample_time
from ..model import OUTPUT_NAMES, STATE_NAMES, ModelSettings, SMAModel
from ..parameters import Parameters

__all__ = ["to_control", "linearize", "operating_point", "BranchModel", "INPUTS",
           "SYSTEM_OUTPUTS", "BRANCHES"]

#: Input of the systems.
INPUTS = ("voltage_V",)
#: Outputs of the systems (rows of the model's output map, CSV names).
SYSTEM_OUTPUTS = ("position_mm", "temperature_C", "resistance_ohm")
#: Hysteresis branch → fixed switch weight of :meth:`SMAModel.rate`.
BRANCHES = {"heating": 1.0, "cooling": 0.0}

_ROWS = [OUTPUT_NAMES.index(name) for name in SYSTEM_OUTPUTS]


def _control(feature: str):
    return optional_import("control", feature)


def to_control(params: Parameters, sample_time: float, model: SMAModel | None = None,
               name: str = "sma_wire"):
    """A discrete python-control ``NonlinearIOSystem`` of the wire.

    The update is the model's step over one sample with the voltage held
    (:meth:`SMAModel.discrete_step`, RK4 with ξ kept in the hysteresis band), the
    very integration :func:`sma_casadi.simulate` runs on a uniform grid.

    Parameters
    ----------
    params : Parameters
        The wire.
    sample_time : float
        Sample time [s], the system's ``dt``.
    model : SMAModel, optional
        Model settings (switch smoothing, RK4 step); default :class:`SMAModel`.
    name : str
        The system's name.

    Returns
    -------
    control.NonlinearIOSystem
        Input ``voltage_V``; states ``temperature_C``, ``martensite_fraction``;
        outputs ``position_mm``, ``temperature_C``, ``resistance_ohm``; ``dt = sample_time``.
        Start it from ``model.initial_state(params)`` (ambient, fully martensitic).

    Raises
    ------
    ValueError
        If ``sample_time`` is not a positive finite number (python-control reads
        ``dt=0`` as a continuous system).
    ImportError
        Without python-control (``pip install sma-casadi[interop]``).
    """
    sample_time = check_sample_time(sample_time, "to_control")
    ct = _control("to_control()")
    model = model or SMAModel()
    step = model.discrete_step(sample_time)
    theta = params.to_vector()

    def update(t, x, u, p):
        return np.asarray(step(x, u[0], theta), dtype=float).ravel()

    def output(t, x, u, p):
        return np.asarray(model.outputs(x, u[0], theta), dtype=float).ravel()[_ROWS]

    return ct.nlsys(update, output, inputs=list(INPUTS), states=list(STATE_NAMES),
                    outputs=list(SYSTEM_OUTPUTS), dt=sample_time, name=name)


class BranchModel(SMAModel):
    """The model with the hysteresis switch fixed on one branch (one-sided dynamics).

    Parameters
    ----------
    heating_weight : float
        1 for the heating branch, 0 for the cooling one (see :meth:`SMAModel.rate`).
    settings : ModelSettings, optional
    """

    def __init__(self, heating_weight: float, settings: ModelSettings | None = None):
        self.heating_weight = float(heating_weight)
        super().__init__(settings)

    def rate(self, x, v, theta, heating_weight=None):
        """:meth:`SMAModel.rate` with the switch fixed at :attr:`heating_weight`.

        Parameters
        ----------
        x, v, theta
            As :meth:`SMAModel.rate`.
        heating_weight : float, optional
            Overrides the model's weight.

        Returns
        -------
        casadi.SX or casadi.DM
        """
        weight = self.heating_weight if heating_weight is None else heating_weight
        return super().rate(x, v, theta, weight)


def _branch_weight(branch: str) -> float:
    if branch not in BRANCHES:
        raise ValueError(f"branch must be one of {', '.join(BRANCHES)}, got {branch!r}")
    return BRANCHES[branch]


def operating_point(params: Parameters, position_mm: float, branch: str = "heating",
                    model: SMAModel | None = None):
    """The equilibrium holding a position on one major curve of the hysteresis.

    Parameters
    ----------
    params : Parameters
    position_mm : float
        Contraction [mm], strictly inside (0, 1e3·stroke).
    branch : {"heating", "cooling"}
        Reached by heating (on ξ_H) or by cooling (on ξ_C).
    model : SMAModel, optional
        For the resistance; default :class:`SMAModel`.

    Returns
    -------
    (state, voltage) : (list of float, float)
        ``[T [°C], ξ]`` with T on the branch's curve (shifted by the bias load's
        Clausius–Clapeyron term when the parameters have one) and ξ the fraction the
        position means at T (:meth:`SMAModel.martensite_from_position`: 1 −
        position/stroke without thermal expansion), and the voltage [V] whose heating
        balances the convective loss there.

    Raises
    ------
    ValueError
        If ``position_mm`` is not strictly inside the stroke.
    """
    _branch_weight(branch)
    model = model or SMAModel()
    mu, sigma = ((params.mu_plus, params.sigma_plus) if branch == "heating"
                 else (params.mu_minus, params.sigma_minus))
    p = SMAModel.unpack(params.to_vector())
    temperature = mu
    for _ in range(100):  # a fixed point only with thermal expansion (ξ then depends on T)
        xi = float(SMAModel.martensite_from_position(position_mm, temperature, p))
        if not 0.0 < xi < 1.0:
            raise ValueError(f"position {position_mm} mm outside (0, {1e3 * params.stroke:g}) mm"
                             f" at {temperature:.4g} °C")
        shift = float(SMAModel.stress_shift([temperature, xi], p)[0])
        previous, temperature = temperature, float(curve_temperature(xi, mu + shift, sigma))
        if abs(temperature - previous) <= 1e-12 * max(1.0, abs(temperature)):
            break
    resistance = float(model.outputs([temperature, xi], 0.0, params.to_vector())[
        OUTPUT_NAMES.index("resistance_ohm")])
    loss = float(params.heat_loss(temperature))
    return [temperature, xi], float(np.sqrt(max(loss, 0.0) * resistance))


def linearize(params: Parameters, sample_time: float, state, voltage: float,
              branch: str = "heating", settings: ModelSettings | None = None):
    """Discrete linear model of the wire at ``(state, voltage)`` on one branch.

    The Jacobians of the one-sided sample step (the switch fixed by
    :class:`BranchModel`, so the linear model is that of heating or of cooling,
    not of the smoothed switch's average) and of the outputs. The band
    projection is left out: it does nothing inside the band and is not
    differentiable at its edge, where an equilibrium on a major curve lies.

    Parameters
    ----------
    params : Parameters
    sample_time : float
        [s], the system's ``dt``.
    state : (float, float)
        ``(T [°C], ξ)``, e.g. from :func:`operating_point`.
    voltage : float
        [V].
    branch : {"heating", "cooling"}
    settings : ModelSettings, optional
        RK4 step and switch smoothing (``project_to_band`` is ignored).

    Returns
    -------
    control.StateSpace
        ``x⁺ − x* ≈ A (x − x*) + B (v − v*)``, ``y − y* ≈ C (x − x*) + D (v − v*)``,
        discrete with ``dt = sample_time``, names as :func:`to_control`.

    Raises
    ------
    ValueError
        If ``sample_time`` is not a positive finite number, or for an unknown ``branch``.
    ImportError
        Without python-control (``pip install sma-casadi[interop]``).
    """
    sample_time = check_sample_time(sample_time, "linearize")
    ct = _control("linearize()")
    import casadi as ca

    settings = settings or ModelSettings()
    model = BranchModel(_branch_weight(branch),
                        ModelSettings(switch_smoothing=settings.switch_smoothing,
                                      max_step=settings.max_step, project_to_band=False))
    x = ca.SX.sym("x", 2)
    v = ca.SX.sym("v")
    theta = params.to_vector()
    x_next = model.discrete_step(sample_time)(x, v, theta)
    y = model.outputs(x, v, theta)[_ROWS]
    jac = ca.Function("sma_linearisation", [x, v], [ca.jacobian(x_next, x),
                                                    ca.jacobian(x_next, v),
                                                    ca.jacobian(y, x), ca.jacobian(y, v)])
    a, b, c, d = (np.asarray(m, dtype=float) for m in jac([float(s) for s in state],
                                                           float(voltage)))
    return ct.ss(a, b, c, d, dt=sample_time, inputs=list(INPUTS), states=list(STATE_NAMES),
                 outputs=list(SYSTEM_OUTPUTS), name=f"sma_wire_{branch}")
