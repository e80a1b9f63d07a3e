"""Discrete PID and the paper's cascade PID, as CasADi functions.

Each controller is one CasADi ``Function``
``(memory, measurement, reference, gains) -> (voltage, memory_next, inner_reference)``
so that simulation, the autotuner (which differentiates through it) and C code
generation use the very same arithmetic. ``measurement`` is always
``[position_mm, temperature_C]``; the plain PID ignores the temperature.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import casadi as ca
import numpy as np

from .protocols import ControllerBase

__all__ = ["PIDGains", "CascadeGains", "ControllerLimits", "pid_update", "SymbolicController",
           "PIDController", "CascadePIDController", "MEASUREMENT_NAMES", "PID_KINDS",
           "make_pid_controller", "check_gains", "gains_from_dict", "load_gains", "save_gains"]

MEASUREMENT_NAMES = ("position_mm", "temperature_C")


@dataclass(frozen=True)
class PIDGains:
    """Gains of one PID loop, ``u = kp e + ki ∫e dt − kd dy/dt``.

    Parameters
    ----------
    kp : float
        Proportional gain [output unit / input unit].
    ki : float
        Integral gain [output unit / (input unit · s)].
    kd : float
        Derivative gain [output unit · s / input unit], acting on the measurement.
    """

    kp: float
    ki: float = 0.0
    kd: float = 0.0

    def to_dict(self) -> dict[str, float]:
        """``{"kp": .., "ki": .., "kd": ..}`` as in GAINS.json.

        Returns
        -------
        dict of str to float
        """
        return {k: float(v) for k, v in asdict(self).items()}

    def to_vector(self) -> list[float]:
        """``[kp, ki, kd]``.

        Returns
        -------
        list of float
        """
        return [self.kp, self.ki, self.kd]


@dataclass(frozen=True)
class CascadeGains:
    """Gains of the cascade PID.

    Parameters
    ----------
    outer : PIDGains
        Position loop: position error [mm] → temperature reference [°C].
    inner : PIDGains
        Temperature loop: temperature error [°C] → voltage [V].
    """

    outer: PIDGains
    inner: PIDGains

    def to_dict(self) -> dict:
        """``{"outer": {...}, "inner": {...}}`` as in GAINS.json.

        Returns
        -------
        dict of str to dict
        """
        return {"outer": self.outer.to_dict(), "inner": self.inner.to_dict()}

    def to_vector(self) -> list[float]:
        """``[outer kp, ki, kd, inner kp, ki, kd]``.

        Returns
        -------
        list of float
        """
        return self.outer.to_vector() + self.inner.to_vector()


@dataclass(frozen=True)
class ControllerLimits:
    """What the controllers may command.

    Parameters
    ----------
    sample_time : float
        Controller period Ts [s] (default 10 ms).
    vmax : float
        Supply voltage: the output is saturated to [0, vmax] [V].
    tmax : float
        Temperature limit [°C]: the cascade's temperature reference stays ≤ tmax.
    ambient_temperature : float
        Lower limit of the cascade's temperature reference [°C].
    derivative_filter : float
        Time constant Tf of the first-order filter on the derivative term [s].
    smoothing : float
        0 for the exact controller; > 0 replaces saturations and min/max by
        softplus blends of this width (output units), for gradient-based tuning only.
    """

    sample_time: float = 0.01
    vmax: float = 10.0
    tmax: float = 90.0
    ambient_temperature: float = 26.0
    derivative_filter: float = 0.05
    smoothing: float = 0.0

    @classmethod
    def for_parameters(cls, params, **overrides) -> ControllerLimits:
        """Default limits for a wire: the cascade's lower limit at its ambient temperature.

        Parameters
        ----------
        params : Parameters
            The wire (its ``ambient_temperature`` is used).
        **overrides
            Any other field (``sample_time``, ``vmax``, ``tmax``, …); an explicit
            ``ambient_temperature`` wins over the wire's.

        Returns
        -------
        ControllerLimits
        """
        return cls(**{"ambient_temperature": params.ambient_temperature, **overrides})


def _as_vector(measurement):
    if isinstance(measurement, dict):
        return [float(measurement[name]) for name in MEASUREMENT_NAMES]
    return measurement


def _max(a, b, width):
    if width <= 0:
        return ca.fmax(a, b)
    d = a - b
    return b + ca.fmax(d, 0) + width * ca.log1p(ca.exp(-ca.fabs(d) / width))


def _min(a, b, width):
    return -_max(-a, -b, width)


def pid_update(memory, measurement, reference, gains, lower, upper, sample_time,
               derivative_filter, smoothing=0.0):
    """One step of a discrete PID with filtered derivative on the measurement.

    ``memory = [integral, derivative, previous_measurement]``. Anti-windup: the
    integrator may move back towards the unsaturated range but never further into
    saturation (it is clamped to the range that keeps ``p + i + d`` within limits,
    widened to include its current value).

    Parameters
    ----------
    memory : casadi.SX
        ``[integral, derivative, previous_measurement]``.
    measurement, reference : casadi.SX
        Controlled variable and its set-point.
    gains : casadi.SX
        ``[kp, ki, kd]``.
    lower, upper : float
        Output limits.
    sample_time : float
        Ts [s].
    derivative_filter : float
        Time constant of the derivative filter [s].
    smoothing : float
        0: exact min/max; > 0: softplus blends of this width.

    Returns
    -------
    (output, memory_next)
    """
    integral, derivative, previous = memory[0], memory[1], memory[2]
    kp, ki, kd = gains[0], gains[1], gains[2]
    error = reference - measurement
    proportional = kp * error
    a = derivative_filter / (derivative_filter + sample_time)
    derivative = a * derivative - kd / (derivative_filter + sample_time) * (measurement - previous)
    unsaturated = proportional + integral + derivative
    output = _min(_max(unsaturated, lower, smoothing), upper, smoothing)
    room_low = lower - proportional - derivative
    room_high = upper - proportional - derivative
    candidate = integral + ki * sample_time * error
    integral = _min(_max(candidate, _min(integral, room_low, smoothing), smoothing),
                    _max(integral, room_high, smoothing), smoothing)
    return output, ca.vertcat(integral, derivative, measurement)


class SymbolicController(ControllerBase):
    """A controller defined by a CasADi step function (see module docstring).

    It is a :class:`~sma_casadi.protocols.SteppedController` (one sample at a time
    from Python), and the closed loop also runs its ``step_function`` as one graph.

    Parameters
    ----------
    gains : PIDGains or CascadeGains
        The gains :meth:`step` runs with (``step_function`` takes them as an input).
    limits : ControllerLimits, optional
        Default :class:`ControllerLimits`.

    Attributes
    ----------
    name : str
    limits : ControllerLimits
    gains : PIDGains or CascadeGains
    step_function : casadi.Function
        ``(memory, measurement, reference, gains) -> (voltage, memory_next, inner_reference)``.
    """

    name = "symbolic"
    n_memory = 0
    n_gains = 0

    def __init__(self, gains, limits: ControllerLimits | None = None):
        self.gains = gains
        self.limits = limits or ControllerLimits()
        memory = ca.SX.sym("memory", self.n_memory)
        measurement = ca.SX.sym("measurement", 2)
        reference = ca.SX.sym("reference")
        gain_vector = ca.SX.sym("gains", self.n_gains)
        voltage, memory_next, inner = self._step(memory, measurement, reference, gain_vector)
        self.step_function = ca.Function(
            f"{self.name}_step", [memory, measurement, reference, gain_vector],
            [voltage, memory_next, inner], ["memory", "measurement", "reference", "gains"],
            ["voltage", "memory_next", "inner_reference"])
        self._memory = None

    def _step(self, memory, measurement, reference, gains):
        raise NotImplementedError

    def initial_memory(self, measurement) -> np.ndarray:
        """Controller memory at start-up from the first measurement (no derivative kick).

        Parameters
        ----------
        measurement : array_like
            ``[position_mm, temperature_C]``.

        Returns
        -------
        ndarray
            ``(n_memory,)`` memory vector (each kind of controller defines it).
        """
        raise NotImplementedError

    @property
    def gain_vector(self) -> list[float]:
        """The gains as the step function's ``gains`` input."""
        return self.gains.to_vector()

    def reset(self, measurement, time: float = 0.0) -> None:
        """Initialise the memory from the first measurement.

        Parameters
        ----------
        measurement : array_like or dict
            ``[position_mm, temperature_C]`` or a dict with those keys.
        time : float
            Start time [s] (unused; part of the controller protocol).
        """
        self._memory = self.initial_memory(_as_vector(measurement))

    def step(self, time: float, measurement, reference_preview) -> float:
        """Voltage for this sample.

        Parameters
        ----------
        time : float
            Sample time [s] (unused; part of the controller protocol).
        measurement : array_like or dict
            ``[position_mm, temperature_C]`` or a dict with those keys.
        reference_preview : array_like
            Reference [mm]; element 0 is the current one.

        Returns
        -------
        float
            Voltage held until the next sample [V].
        """
        measurement = _as_vector(measurement)
        voltage, memory, _ = self.step_function(self._memory, measurement,
                                                float(reference_preview[0]), self.gain_vector)
        self._memory = np.asarray(memory).ravel()
        return float(voltage)


class PIDController(SymbolicController):
    """Plain PID: position error [mm] → voltage [V] in [0, vmax].

    Parameters
    ----------
    gains : PIDGains
    limits : ControllerLimits, optional
    """

    name = "pid"
    n_memory = 3
    n_gains = 3

    def _step(self, memory, measurement, reference, gains):
        lim = self.limits
        voltage, memory_next = pid_update(memory, measurement[0], reference, gains, 0.0, lim.vmax,
                                          lim.sample_time, lim.derivative_filter, lim.smoothing)
        return voltage, memory_next, reference

    def initial_memory(self, measurement) -> np.ndarray:
        """Integral and derivative at zero, previous measurement = first position.

        Parameters
        ----------
        measurement : array_like
            ``[position_mm, temperature_C]``.

        Returns
        -------
        ndarray
            ``[integral, filtered derivative, previous position]``.
        """
        return np.array([0.0, 0.0, float(measurement[0])])


class CascadePIDController(SymbolicController):
    """Cascade PID of the paper: position → temperature reference → voltage.

    The outer loop's output is limited to [ambient, tmax], which is what keeps
    the wire from overheating; its integrator starts at ambient (no heating).

    Parameters
    ----------
    gains : CascadeGains
    limits : ControllerLimits, optional
    """

    name = "cascade"
    n_memory = 6
    n_gains = 6

    def _step(self, memory, measurement, reference, gains):
        lim = self.limits
        temperature_ref, outer = pid_update(memory[:3], measurement[0], reference, gains[:3],
                                            lim.ambient_temperature, lim.tmax, lim.sample_time,
                                            lim.derivative_filter, lim.smoothing)
        voltage, inner = pid_update(memory[3:], measurement[1], temperature_ref, gains[3:], 0.0,
                                    lim.vmax, lim.sample_time, lim.derivative_filter,
                                    lim.smoothing)
        return voltage, ca.vertcat(outer, inner), temperature_ref

    def initial_memory(self, measurement) -> np.ndarray:
        """Outer integrator at ambient, inner at zero, previous measurements = first ones.

        Parameters
        ----------
        measurement : array_like
            ``[position_mm, temperature_C]``.

        Returns
        -------
        ndarray
            The outer loop's ``[integral, filtered derivative, previous position]`` then the
            inner loop's ``[integral, filtered derivative, previous temperature]``.
        """
        return np.array([self.limits.ambient_temperature, 0.0, float(measurement[0]),
                         0.0, 0.0, float(measurement[1])])


#: Controller kinds :func:`make_pid_controller` builds, with their classes.
PID_KINDS = {"pid": PIDController, "cascade": CascadePIDController}


def make_pid_controller(kind: str, gains, limits: ControllerLimits | None = None):
    """The one factory of PID and cascade controllers from a kind string.

    Parameters
    ----------
    kind : {"pid", "cascade"}
        Which controller (see :data:`PID_KINDS`).
    gains : PIDGains or CascadeGains
        Its gains (``PIDGains`` for ``pid``, ``CascadeGains`` for ``cascade``).
    limits : ControllerLimits, optional
        Default ``ControllerLimits()``.

    Returns
    -------
    PIDController or CascadePIDController

    Raises
    ------
    InputError
        For another kind.
    """
    from .errors import InputError

    if kind not in PID_KINDS:
        raise InputError(f"unknown controller {kind!r}: expected pid or cascade")
    return PID_KINDS[kind](gains, limits)


def check_gains(gains, source: str, hint: str = "", prefix: str = ""):
    """Refuse gains a loop must not run with: kp > 0, ki ≥ 0, kd ≥ 0, all finite.

    The one check between a source of gains (a GAINS.json, the SIMC rule) and a run,
    a tuning or generated C: a negative gain is positive feedback, a zero kp a loop
    without proportional action (ki = 0, a P or PD loop, is allowed: GAINS.json's
    ki and kd are optional).

    Parameters
    ----------
    gains : PIDGains or CascadeGains
    source : str
        Where they came from, named first in the error (e.g. the file).
    hint : str
        Appended to the error (e.g. why the rule failed).
    prefix : str
        Put before each gain's name (``"gains."`` names GAINS.json's keys).

    Returns
    -------
    PIDGains or CascadeGains
        ``gains``, unchanged.

    Raises
    ------
    InputError
        One line naming the source, the first offending gain and its value.
    """
    from .errors import InputError

    loops = (((f"{prefix}outer.", gains.outer), (f"{prefix}inner.", gains.inner))
             if isinstance(gains, CascadeGains) else ((prefix, gains),))
    for where, loop in loops:
        for name, value in loop.to_dict().items():
            allowed = value > 0.0 if name == "kp" else value >= 0.0
            if not (np.isfinite(value) and allowed):
                bound = "> 0" if name == "kp" else "≥ 0"
                raise InputError(f"{source}: {where}{name} = {value:.6g}, must be finite and "
                                 f"{bound} (a negative gain is positive feedback){hint}")
    return gains


def gains_from_dict(kind: str, gains: dict, source: str = "gains"):
    """Build :class:`PIDGains` or :class:`CascadeGains` from GAINS.json's ``gains`` entry.

    Parameters
    ----------
    kind : {"pid", "cascade"}
    gains : dict
    source : str
        Named in error messages (e.g. the file).

    Returns
    -------
    PIDGains or CascadeGains
        Missing ``ki``/``kd`` are 0; checked by :func:`check_gains`.

    Raises
    ------
    InputError
        One line naming ``source`` if a gain is missing, unknown, not a finite number,
        or refused by :func:`check_gains`, or ``kind`` is neither.
    """
    from .errors import InputError

    def one(d, where):
        if not isinstance(d, dict) or "kp" not in d:
            raise InputError(f"{source}: {where} must have kp (and optionally ki, kd)")
        unknown = set(d) - {"kp", "ki", "kd"}
        if unknown:
            raise InputError(f"{source}: {where} has unknown gain(s) {sorted(unknown)}")
        values = {k: d.get(k, 0.0) for k in ("kp", "ki", "kd")}
        for k, v in values.items():
            if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
                raise InputError(f"{source}: {where}.{k} must be a finite number, got {v!r}")
        return PIDGains(**{k: float(v) for k, v in values.items()})

    if kind == "pid":
        return check_gains(one(gains, "gains"), source, prefix="gains.")
    if kind == "cascade":
        if not isinstance(gains, dict) or "outer" not in gains or "inner" not in gains:
            raise InputError(f"{source}: cascade gains need 'outer' and 'inner'")
        return check_gains(CascadeGains(outer=one(gains["outer"], "gains.outer"),
                                        inner=one(gains["inner"], "gains.inner")),
                           source, prefix="gains.")
    raise InputError(f"{source}: unknown controller {kind!r}: expected pid or cascade")


def load_gains(path):
    """Read a GAINS.json file.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    (str, PIDGains or CascadeGains)
        The controller kind and its gains.

    Raises
    ------
    InputError
        One line naming ``path`` if the file is missing, not JSON, lacks ``controller``
        or ``gains``, or its gains are refused (:func:`gains_from_dict`).
    """
    import json
    from pathlib import Path

    from .errors import InputError

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: gains file not found")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise InputError(f"{path}: not valid JSON: {err}") from None
    if not isinstance(data, dict) or "controller" not in data or "gains" not in data:
        raise InputError(f"{path}: expected a GAINS.json with 'controller' and 'gains'")
    return data["controller"], gains_from_dict(data["controller"], data["gains"], str(path))


def save_gains(path, kind: str, gains, **extra):
    """Write a GAINS.json atomically.

    Parameters
    ----------
    path : str or Path
    kind : {"pid", "cascade"}
    gains : PIDGains or CascadeGains
    **extra
        Further fields (``objective``, ``initial_objective``, ``max_temperature_C``,
        ``wall_time_s``, …).

    Returns
    -------
    Path
        The file written.
    """

    from .data import write_json

    record = {"controller": kind, "gains": gains.to_dict(), **extra}
    return write_json(path, record)
