"""``nmpc_selfsensing``: the NMPC fed by the resistance-based EKF instead of sensors.

The wrapper is :class:`sma_casadi.estimator.SelfSensingController`: each sample it
reads only the voltage and the current, updates the extended Kalman filter and
hands the NMPC a sample whose ``temperature_C`` and ``position_mm`` are the
estimates. The output is raised to the sensing voltage (0.5 V by default) so
that a current always flows; the plant sees it and the filter accounts for its
heating. The NMPC's own temperature constraint acts on the estimated temperature.
"""

from __future__ import annotations

from sma_casadi.controllers import ControllerLimits
from sma_casadi.errors import InputError
from sma_casadi.estimator import EstimatorSettings, SelfSensingController, SensingSettings
from sma_casadi.parameters import Parameters

__all__ = ["bench_factory"]


def bench_factory(name: str, model_params: Parameters, limits: ControllerLimits, gains=None,
                  estimator: EstimatorSettings | None = None,
                  sensing: SensingSettings | None = None,
                  nmpc_settings=None) -> SelfSensingController:
    """Bench registry entry (``nmpc_selfsensing``).

    Parameters
    ----------
    name : str
        Reported controller name.
    model_params : Parameters
        Model of the NMPC and of the filter.
    limits : ControllerLimits
    gains : None
        Unused (the NMPC has no gains); accepted for the registry's signature.
    estimator : EstimatorSettings, optional
    sensing : SensingSettings, optional
    nmpc_settings : mpc.nmpc.NMPCSettings, optional
        Default: the NMPC's defaults.

    Returns
    -------
    SelfSensingController
        An :class:`~mpc.nmpc.NMPCController` (named ``nmpc``) behind the filter.

    Raises
    ------
    InputError
        If the NMPC (``mpc.nmpc``) is not available in this installation.
    """
    try:
        from .nmpc import NMPCController, NMPCSettings
    except ImportError as err:
        raise InputError(f"controller {name!r} needs the NMPC (mpc.nmpc), which is not "
                         f"available: {err}") from None
    inner = NMPCController(model_params, limits, nmpc_settings or NMPCSettings(), name="nmpc")
    return SelfSensingController(inner, model_params, limits, estimator, sensing, name=name)
