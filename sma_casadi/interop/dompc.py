"""The wire as a do-mpc model (continuous, with the smoothed hysteresis switch)."""

from __future__ import annotations

import warnings

from ..frames import optional_import
from ..model import OUTPUT_NAMES, SMAModel
from ..parameters import Parameters

__all__ = ["to_dompc_model", "EXPRESSIONS"]

#: Auxiliary expressions of the model (``model.aux[name]``), CSV names.
EXPRESSIONS = ("position_mm", "resistance_ohm", "current_A")


def _import_do_mpc():
    # do-mpc warns at import about its optional features (ONNX, OPC UA, torch).
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return optional_import("do_mpc", "to_dompc_model()")


def to_dompc_model(params: Parameters, model: SMAModel | None = None, setup: bool = True):
    """A set-up continuous ``do_mpc.model.Model`` of the wire.

    The right-hand side is :meth:`SMAModel.rate` (thermal balance and the Duhem
    model with the smoothed switch), so do-mpc's simulator, MPC and estimators
    integrate the same ODE as :func:`sma_casadi.simulate` (which adds RK4 and the
    band projection).

    Parameters
    ----------
    params : Parameters
        The wire (numeric; fixed in the model).
    model : SMAModel, optional
        Model settings (switch smoothing); default :class:`SMAModel`.
    setup : bool
        Call ``setup()``. False: the model before it, to add time-varying
        parameters (a reference), expressions or variables, then ``setup()`` it.

    Returns
    -------
    do_mpc.model.Model
        States ``temperature_C`` [°C], ``martensite_fraction``; input
        ``voltage_V`` [V]; expressions ``position_mm``, ``resistance_ohm``,
        ``current_A``.

    Raises
    ------
    ImportError
        Without do-mpc (``pip install sma-casadi[interop]``).
    """
    do_mpc = _import_do_mpc()
    import casadi as ca

    model = model or SMAModel()
    theta = params.to_vector()
    dm = do_mpc.model.Model("continuous", "SX")
    temperature = dm.set_variable("_x", "temperature_C")
    xi = dm.set_variable("_x", "martensite_fraction")
    voltage = dm.set_variable("_u", "voltage_V")
    x = ca.vertcat(temperature, xi)
    rate = model.rate(x, voltage, theta)
    dm.set_rhs("temperature_C", rate[0])
    dm.set_rhs("martensite_fraction", rate[1])
    outputs = model.output_expr(x, voltage, theta)
    for name in EXPRESSIONS:
        dm.set_expression(name, outputs[OUTPUT_NAMES.index(name)])
    if setup:
        dm.setup()
    return dm
