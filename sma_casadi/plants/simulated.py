"""The project's own wire model as a plant, with the smoothed or the exact Duhem switch."""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from ..limits import check_sample_time
from ..model import OUTPUT_NAMES, ModelSettings, SMAModel
from ..parameters import Parameters
from ..stepsize import step_count

__all__ = ["ModelPlant", "model_plant", "SWITCHES", "measurement", "plant_model"]

#: ``smooth``: the model's tanh switch (what the controllers predict with);
#: ``exact``: the branch chosen from the sign of Ṫ at every RK4 stage.
SWITCHES = ("smooth", "exact")
_ROW = {name: OUTPUT_NAMES.index(name) for name in ("position_mm", "temperature_C", "current_A")}


def measurement(outputs: ca.Function, state, voltage: float, theta) -> dict:
    """The measurement of a plant built on the model: ``position_mm``, ``temperature_C``,
    ``current_A`` from the model's output Function at (state, voltage).

    Parameters
    ----------
    outputs : casadi.Function
        :attr:`SMAModel.outputs`.
    state : array_like
        (T, ξ).
    voltage : float
        [V]
    theta : array_like
        Parameter vector.

    Returns
    -------
    dict of str to float
    """
    y = np.asarray(outputs(state, voltage, theta)).ravel()
    return {name: float(y[row]) for name, row in _ROW.items()}


@functools.lru_cache(maxsize=8)
def plant_model(settings: ModelSettings | None) -> SMAModel:
    """The model a model-based plant integrates, built once per settings and process.

    Parameters
    ----------
    settings : ModelSettings or None
        Numerical settings (None: the defaults).

    Returns
    -------
    SMAModel
    """
    return SMAModel(settings)


def _exact_step(model: SMAModel, sample_time: float, substeps: int) -> ca.Function:
    x = ca.SX.sym("x", model.n_states)
    v = ca.SX.sym("v")
    theta = ca.SX.sym("theta", model.n_parameters)

    def rate(state):
        # Ṫ does not depend on the switch; the branch is heating while Ṫ ≥ 0.
        temperature_rate = model.rate(state, v, theta, heating_weight=0.0)[0]
        weight = ca.if_else(temperature_rate >= 0, 1.0, 0.0)
        return model.rate(state, v, theta, heating_weight=weight)

    h = sample_time / substeps
    xk = x
    for _ in range(substeps):
        k1 = rate(xk)
        k2 = rate(xk + h / 2 * k1)
        k3 = rate(xk + h / 2 * k2)
        k4 = rate(xk + h * k3)
        xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if model.settings.project_to_band:
            xk = model.project_to_band(xk, theta)
    return ca.Function("sma_step_exact", [x, v, theta], [xk], ["x", "v", "theta"], ["x_next"])


@functools.lru_cache(maxsize=32)
def _step_function(settings: ModelSettings | None, sample_time: float, substeps: int | None,
                   switch: str) -> ca.Function:
    model = plant_model(settings)
    if switch == "smooth":
        return model.discrete_step(sample_time, substeps)
    n = substeps or step_count(sample_time, model.settings.max_step)
    return _exact_step(model, sample_time, n)


class ModelPlant:
    """The project's SMA model as a :class:`~sma_casadi.plants.Plant`.

    Reports ``position_mm``, ``temperature_C`` and ``current_A`` (the current
    flowing under the voltage just held), the true values without noise; wrap it
    (:mod:`sma_casadi.plants.wrappers`) to add a sensor's imperfections.

    Parameters
    ----------
    params : Parameters
        The plant's parameters (may differ from the controllers' model).
    sample_time : float
        [s]
    substeps : int, optional
        RK4 steps per sample; default ``ceil(sample_time / model_settings.max_step)``,
        the same as :func:`sma_casadi.closedloop.run_closed_loop`.
    model_settings : ModelSettings, optional
        Numerical settings of the model (switch smoothing, step, band projection).
    switch : {"smooth", "exact"}
        ``smooth``: the model's tanh switch; ``exact``: the unsmoothed Duhem switch,
        the heating or cooling branch chosen from the sign of Ṫ at every RK4 stage.
    initial_state : (float, float), optional
        (T [°C], ξ) at reset; default ambient and fully martensitic.

    Attributes
    ----------
    state : ndarray
        The true (T, ξ) now.

    Raises
    ------
    ValueError
        For an unknown ``switch``, or a ``sample_time`` that is not positive and finite.
    """

    def __init__(self, params: Parameters, sample_time: float, substeps: int | None = None,
                 model_settings: ModelSettings | None = None, switch: str = "smooth",
                 initial_state=None):
        if switch not in SWITCHES:
            raise ValueError(f"unknown switch {switch!r}: expected one of {', '.join(SWITCHES)}")
        self.params = params
        self.sample_time = check_sample_time(sample_time, "ModelPlant")
        self._theta = params.to_vector()
        model = plant_model(model_settings)
        self._outputs = model.outputs
        self._step = _step_function(model_settings, self.sample_time, substeps, switch)
        if initial_state is None:
            initial_state = model.initial_state(params)
        self._x0 = np.asarray(initial_state, dtype=float)
        self.state = self._x0.copy()

    def _measure(self, voltage: float) -> dict:
        return measurement(self._outputs, self.state, voltage, self._theta)

    def reset(self) -> dict:
        """Return to the initial state.

        Returns
        -------
        dict of str to float
            The first measurement (no current flows yet).
        """
        self.state = self._x0.copy()
        return self._measure(0.0)

    def step(self, voltage_V: float) -> dict:
        """Hold a voltage for one sample (zero-order hold).

        Parameters
        ----------
        voltage_V : float
            [V]

        Returns
        -------
        dict of str to float
            The measurement at the end of the sample.
        """
        v = float(voltage_V)
        self.state = np.asarray(self._step(self.state, v, self._theta)).ravel()
        return self._measure(v)


def model_plant(params: Parameters, **options):
    """A picklable factory ``make(sample_time) -> ModelPlant(params, sample_time, **options)``.

    Parameters
    ----------
    params : Parameters
    **options
        Keyword arguments of :class:`ModelPlant` (``substeps``, ``model_settings``,
        ``switch``, ``initial_state``).

    Returns
    -------
    callable
        The factory (a :func:`functools.partial`, so it can be sent to worker processes).
    """
    return functools.partial(ModelPlant, params, **options)


