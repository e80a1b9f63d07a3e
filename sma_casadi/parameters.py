"""Physical parameters of an SMA wire actuator, presets and parameter files.

The canonical names are the contract shared by parameter files, fit output
and the command line (see DESIGN.md). SI units, except temperatures in °C.
"""

from __future__ import annotations

import json
import math
import tomllib
import warnings
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

from .errors import InputError
from .hysteresis import austenite_curve
from .thermal import convection, heat_loss
from .wire import martensite_length

__all__ = [
    "Parameters",
    "ParameterError",
    "PRESETS",
    "preset",
    "wire_geometry",
    "load_parameters",
    "fit_initial_temperatures",
    "save_parameters",
    "apply_overrides",
    "parse_override",
    "resolve_parameters",
]


#: Optional real-wire terms: physical only when ≥ 0, and 0 switches them off.
NON_NEGATIVE = ("thermal_expansion", "clausius_clapeyron", "bias_force", "bias_spring_rate")
#: Largest wire stress [Pa] accepted from the bias load (NiTi breaks near 1 GPa).
MAX_BIAS_STRESS = 1.5e9

#: Band inversion (ξ_C − ξ_H) below which crossing major curves are not warned about.
INVERSION_TOLERANCE = 1e-6
#: No temperature parameter (ambient, μ+, μ−) lies at or below absolute zero [°C].
ABSOLUTE_ZERO = -273.15
#: Melting point of NiTi [°C]: the ambient must be below it.
MELTING_POINT = 1310.0


def _linspace(a: float, b: float, n: int) -> list[float]:
    return [a + (b - a) * k / (n - 1) for k in range(n)]


class ParameterError(InputError):
    """A parameter set or parameter file is invalid (message is one line)."""


@dataclass(frozen=True)
class Parameters:
    """Parameters of an SMA wire actuator (seed paper Table 1 names).

    Parameters
    ----------
    density : float
        Alloy density ρ [kg/m³].
    specific_heat : float
        Specific heat c [J/(kg·°C)].
    volume : float
        Wire volume V [m³]; constant while the wire contracts.
    surface_area : float
        Wire surface area A_s [m²] exchanging heat with the ambient.
    ambient_temperature : float
        Ambient temperature T_e [°C].
    h0, h1, h2 : float
        Convection coefficient h(T) = h0 + h1 T + h2 T² [W/(m²·°C)], T in °C.
    rho_martensite, rho_austenite : float
        Electrical resistivity of each phase [Ω·m].
    mu_plus, sigma_plus : float
        Mean and spread [°C] of the heating (martensite → austenite) curve.
    mu_minus, sigma_minus : float
        Mean and spread [°C] of the cooling (austenite → martensite) curve.
    stroke : float
        Contraction at full transformation [m].
    thermal_expansion : float
        Linear thermal expansion coefficient α of the wire [1/K] (default 0 = off):
        the position output loses α·l·(T − T_e), position_mm =
        1e3·(stroke·(1 − ξ) − α·l·(T − T_e)) with l the wire length.
    clausius_clapeyron : float
        Clausius–Clapeyron slope dT/dσ of the transformation temperatures [K/Pa]
        (default 0 = off; NiTi ≈ 1/6.5e6 K/Pa): both curves shift by
        dT/dσ·σ, μ±(σ) = μ± + dT/dσ·σ, with μ± the zero-stress values.
    bias_force : float
        Force pulling the wire [N]: a constant load, or a bias spring's preload at
        zero contraction (default 0).
    bias_spring_rate : float
        Rate of a bias spring [N/m] (default 0 = a constant load): the force grows
        with the contraction x, F = bias_force + bias_spring_rate·x, and the wire
        stress is σ = F / A_wire with A_wire = volume / wire_length.
    """

    density: float = 6450.0
    specific_heat: float = 320.0
    volume: float = 3.10e-10
    surface_area: float = 3.26e-5
    ambient_temperature: float = 26.0
    h0: float = 42.53
    h1: float = 0.0
    h2: float = 0.0029
    rho_martensite: float = 80e-8
    rho_austenite: float = 100e-8
    mu_plus: float = 73.0
    sigma_plus: float = 3.04
    mu_minus: float = 47.0
    sigma_minus: float = 3.04
    stroke: float = 8e-3
    thermal_expansion: float = 0.0
    clausius_clapeyron: float = 0.0
    bias_force: float = 0.0
    bias_spring_rate: float = 0.0

    @classmethod
    def names(cls) -> list[str]:
        """Return the canonical parameter names in vector order.

        Returns
        -------
        list of str
            The dataclass fields' names.
        """
        return [f.name for f in fields(cls)]

    @property
    def wire_length(self) -> float:
        """Martensite wire length l_M = A_s² / (4 π V) [m] (cylinder of that area and volume)."""
        return martensite_length(self.surface_area, self.volume)

    @property
    def wire_diameter(self) -> float:
        """Wire diameter d = 4 V / A_s [m]."""
        return 4.0 * self.volume / self.surface_area

    @property
    def wire_cross_section(self) -> float:
        """Wire cross-section A_wire = V / l_M [m²] (the area the bias force acts on)."""
        return self.volume / self.wire_length

    def wire_stress(self, contraction: float = 0.0) -> float:
        """Stress of the wire under the bias load, (F + k·x) / A_wire [Pa].

        Parameters
        ----------
        contraction : float
            Contraction x [m] (0 at the martensite length; ``stroke`` when fully
            austenitic).

        Returns
        -------
        float
            σ [Pa].
        """
        return (self.bias_force + self.bias_spring_rate * contraction) / self.wire_cross_section

    @property
    def heat_capacity(self) -> float:
        """Thermal capacity ρ c V [J/°C]."""
        return self.density * self.specific_heat * self.volume

    def convection(self, temperature: float) -> float:
        """Convection coefficient h(T) = h0 + h1 T + h2 T² [W/(m²·°C)].

        Parameters
        ----------
        temperature : float
            T [°C].

        Returns
        -------
        float
            h(T) [W/(m²·°C)].
        """
        return convection(temperature, self.h0, self.h1, self.h2)

    def heat_loss(self, temperature):
        """Heat carried away by convection, h(T) A_s (T − T_e) [W].

        Parameters
        ----------
        temperature : float or casadi.SX
            T [°C].

        Returns
        -------
        float or casadi.SX
            h(T) A_s (T − T_e) [W], of the type of ``temperature``.
        """
        return heat_loss(temperature, self.h0, self.h1, self.h2, self.surface_area,
                         self.ambient_temperature)

    def thermal_time_constant(self, temperature: float) -> float:
        """Thermal time constant ρ c V / (h(T) A_s) [s] linearised at ``temperature``.

        Parameters
        ----------
        temperature : float
            T [°C] at which h is evaluated.

        Returns
        -------
        float
            τ [s].
        """
        return self.heat_capacity / (self.convection(temperature) * self.surface_area)

    def to_dict(self) -> dict[str, float]:
        """Return the parameters as a ``{name: value}`` dictionary.

        Returns
        -------
        dict of str to float
        """
        return asdict(self)

    def to_vector(self) -> list[float]:
        """Return the values in the order of :meth:`names`.

        Returns
        -------
        list of float
        """
        return [getattr(self, n) for n in self.names()]

    @classmethod
    def from_vector(cls, values) -> Parameters:
        """Build parameters from a vector ordered as :meth:`names`.

        Parameters
        ----------
        values : sequence of float
            One value per canonical name.

        Returns
        -------
        Parameters

        Raises
        ------
        ParameterError
            If the number of values is not the number of parameters.
        """
        values = [float(v) for v in values]
        if len(values) != len(cls.names()):
            raise ParameterError(f"expected {len(cls.names())} parameter values, got {len(values)}")
        return cls(**dict(zip(cls.names(), values, strict=True)))

    def replace(self, **changes: float) -> Parameters:
        """Return a copy with some parameters changed (names are checked).

        Parameters
        ----------
        **changes : float
            New values by canonical name.

        Returns
        -------
        Parameters

        Raises
        ------
        ParameterError
            For an unknown name or a value that is not a number.
        """
        unknown = sorted(set(changes) - set(self.names()))
        if unknown:
            raise ParameterError(f"unknown parameter name(s): {', '.join(unknown)}; "
                                 f"known: {', '.join(self.names())}")
        values = {}
        for name, value in changes.items():
            try:
                if isinstance(value, bool):
                    raise TypeError
                values[name] = float(value)
            except (TypeError, ValueError):
                raise ParameterError(f"parameter {name} must be a number, got {value!r}") from None
        return replace(self, **values)

    def crossing_temperature(self) -> float | None:
        """Temperature T* where the major heating and cooling curves cross, if any.

        Returns
        -------
        float or None
            ``(μ− σ+ − μ+ σ−) / (σ+ − σ−)``, or ``None`` when σ+ = σ− (no crossing).
        """
        if self.sigma_plus == self.sigma_minus:
            return None
        return ((self.mu_minus * self.sigma_plus - self.mu_plus * self.sigma_minus)
                / (self.sigma_plus - self.sigma_minus))

    def validate(self, operating_range: tuple[float, float] = (-40.0, 200.0)) -> Parameters:
        """Check physical consistency; raise :class:`ParameterError` or warn.

        Parameters
        ----------
        operating_range : (float, float)
            Temperatures [°C] over which crossing major curves trigger a warning.

        Returns
        -------
        Parameters
            ``self``, so that calls can be chained.

        Raises
        ------
        ParameterError
            One line naming the first violated constraint.
        """
        positive = ["density", "specific_heat", "volume", "surface_area", "rho_martensite",
                    "rho_austenite", "sigma_plus", "sigma_minus", "stroke"]
        for name in self.names():
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ParameterError(f"parameter {name} must be finite, got {value}")
        for name in positive:
            value = getattr(self, name)
            if value <= 0:
                raise ParameterError(f"parameter {name} must be positive, got {value}")
        for name in ("ambient_temperature", "mu_plus", "mu_minus"):
            if getattr(self, name) <= ABSOLUTE_ZERO:
                raise ParameterError(f"parameter {name} must be above absolute zero "
                                     f"({ABSOLUTE_ZERO} °C), got {getattr(self, name)}")
        if self.ambient_temperature >= MELTING_POINT:
            raise ParameterError(f"parameter ambient_temperature must be below the melting "
                                 f"point of NiTi ({MELTING_POINT:g} °C), got "
                                 f"{self.ambient_temperature}")
        for name in NON_NEGATIVE:
            value = getattr(self, name)
            if value < 0:
                raise ParameterError(f"parameter {name} must be ≥ 0 (0 = off), got {value}")
        if self.mu_plus <= self.mu_minus:
            raise ParameterError(f"mu_plus ({self.mu_plus}) must exceed mu_minus ({self.mu_minus}):"
                                 " the heating curve lies above the cooling curve")
        if self.convection(self.ambient_temperature) <= 0:
            raise ParameterError("convection h(T) = h0 + h1 T + h2 T² must be positive at ambient")
        derived = {"wire_length": lambda: self.wire_length,
                   "heat_capacity": lambda: self.heat_capacity,
                   "resistance": lambda: self.rho_martensite * self.wire_length**2 / self.volume}
        for name, compute in derived.items():
            try:
                value = compute()
            except OverflowError:   # float ** raises where * gives inf
                value = math.inf
            if not (math.isfinite(value) and value > 0):
                raise ParameterError(f"derived {name} = {value:g} must be positive and finite "
                                     "(check density, specific_heat, volume, surface_area and the "
                                     "resistivities)")
        if self.stroke >= self.wire_length:
            raise ParameterError(f"stroke ({self.stroke} m) must be shorter than the wire "
                                 f"({self.wire_length:.4g} m)")
        stress = self.wire_stress(self.stroke)
        if stress > MAX_BIAS_STRESS:
            raise ParameterError(f"the bias load stresses the wire to {stress / 1e6:.4g} MPa at"
                                 f" full stroke (bias_force + bias_spring_rate·stroke over "
                                 f"A_wire = {self.wire_cross_section:.4g} m²); NiTi breaks near "
                                 f"1000 MPa, at most {MAX_BIAS_STRESS / 1e6:g} MPa accepted")
        t_cross = self.crossing_temperature()
        if t_cross is not None and operating_range[0] <= t_cross <= operating_range[1]:
            # Beyond T* the band is inverted (ξ_C > ξ_H). Deep in the tails of both
            # curves it is inverted by < 1e-6 (the flexinol_381um preset: ~1e-26 at
            # −40 °C): no model output can show that, so it is not worth a warning.
            side = "below" if self.sigma_plus > self.sigma_minus else "above"
            end = operating_range[0] if side == "below" else operating_range[1]
            inversion = max(self._band_inversion(t) for t in _linspace(t_cross, end, 201))
            if inversion > INVERSION_TOLERANCE:
                warnings.warn(f"major heating and cooling curves cross at T* = {t_cross:.1f} °C,"
                              f" inside the operating range {operating_range}: {side} it the"
                              f" hysteresis band is inverted (by up to {inversion:.2g})",
                              stacklevel=2)
        return self

    def _band_inversion(self, temperature: float) -> float:
        """ξ_C − ξ_H = h+(T) − h−(T) where positive (the band is inverted there), else 0."""
        return max(float(austenite_curve(temperature, self.mu_plus, self.sigma_plus))
                   - float(austenite_curve(temperature, self.mu_minus, self.sigma_minus)), 0.0)


def wire_geometry(diameter: float, length: float) -> dict[str, float]:
    """Volume and surface area of a cylindrical wire, the form :class:`Parameters` takes.

    Parameters
    ----------
    diameter : float
        d [m].
    length : float
        l [m].

    Returns
    -------
    dict
        ``{"volume": π d² l / 4, "surface_area": π d l}`` [m³], [m²].
    """
    return {"volume": math.pi * diameter**2 / 4.0 * length,
            "surface_area": math.pi * diameter * length}


def _thick_wire(diameter: float = 0.381e-3, length: float = 0.273) -> Parameters:
    # Geometry recomputed from d and l so that the preset stays self-consistent;
    # hysteresis from Dutta & Ghorbel 2005, Table I (0.381 mm Flexinol).
    return Parameters(**wire_geometry(diameter, length), mu_plus=78.9, sigma_plus=11.2,
                      mu_minus=34.0, sigma_minus=5.8)


def _ht_wire(diameter: float = 0.5e-3, length: float = 1.0) -> Parameters:
    # A 0.5 mm × 1 m high-temperature (90 °C) grade wire against a bias spring:
    # datasheet-like transformation temperatures under the recommended load
    # (clausius_clapeyron left 0, so these μ± are the loaded ones), 1.5 % stroke.
    return Parameters(**wire_geometry(diameter, length), mu_plus=93.0, sigma_plus=3.5,
                      mu_minus=67.0, sigma_minus=3.5, stroke=0.015)


#: Built-in presets. ``paper`` is Table 1 of the seed paper with Flexinol 70 °C
#: transformation temperatures; ``flexinol_381um`` a consistent 0.381 mm wire;
#: ``flexinol_ht_500um`` a 0.5 mm × 1 m 90 °C-grade wire (a rig's datasheet start).
PRESETS: dict[str, Parameters] = {
    "paper": Parameters(),
    "flexinol_381um": _thick_wire(),
    "flexinol_ht_500um": _ht_wire(),
}


def preset(name: str = "paper") -> Parameters:
    """Return a built-in parameter preset.

    Parameters
    ----------
    name : str
        One of :data:`PRESETS` (``paper``, ``flexinol_381um``, ``flexinol_ht_500um``).

    Returns
    -------
    Parameters

    Raises
    ------
    ParameterError
        For an unknown preset name.
    """
    try:
        return PRESETS[name]
    except KeyError:
        raise ParameterError(f"unknown preset {name!r}; available: {', '.join(PRESETS)}") from None


def load_parameters(path: str | Path, base: Parameters | None = None) -> Parameters:
    """Load a TOML or JSON parameter file of canonical names.

    Missing names are taken from ``base`` (default: the ``paper`` preset).
    FIT.json files are accepted too: their ``fixed`` and ``parameters`` values are used.

    Parameters
    ----------
    path : str or Path
        ``.toml`` or ``.json`` file.
    base : Parameters, optional
        Values for names the file does not set.

    Returns
    -------
    Parameters

    Raises
    ------
    ParameterError
        One line naming ``path``: file not found or not valid, an unknown name, a
        value that is missing, not a number or not finite.
    """
    path = Path(path)
    if not path.is_file():
        raise ParameterError(f"{path}: parameter file not found")
    # JSON for .json, TOML for every other suffix
    kind = "JSON" if path.suffix.lower() == ".json" else "TOML"
    try:
        text = path.read_text()
        data = json.loads(text) if kind == "JSON" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        hint = "" if kind == "JSON" or path.suffix.lower() == ".toml" else \
            " (read as TOML: only a .json suffix is read as JSON)"
        raise ParameterError(f"{path}: not a valid {kind} file{hint}: "
                             f"{str(err).splitlines()[0]}") from None
    if not data:
        raise ParameterError(f"{path}: holds no parameters (an empty file?)")
    if isinstance(data, dict) and "parameters" in data and isinstance(data["parameters"], dict):
        if not isinstance(data.get("fixed", {}), dict):
            raise ParameterError(f"{path}: \"fixed\" must be a table of parameter names")
        merged = dict(data.get("fixed", {}))
        for key, value in data["parameters"].items():
            if isinstance(value, dict) and "value" not in value:
                raise ParameterError(f"{path}: parameter {key} has no \"value\"")
            merged[key] = value["value"] if isinstance(value, dict) else value
        data = merged
    if not isinstance(data, dict):
        raise ParameterError(f"{path}: expected a table of parameter names")
    base = base or preset("paper")
    unknown = sorted(set(data) - set(Parameters.names()))
    if unknown:
        raise ParameterError(f"{path}: unknown parameter name(s): {', '.join(unknown)}")
    for key, value in data.items():
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ParameterError(f"{path}: parameter {key} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise ParameterError(f"{path}: parameter {key} must be finite, got {value}")
    return base.replace(**data)


def fit_initial_temperatures(path: str | Path) -> dict[str, float]:
    """The initial temperatures a FIT.json estimated, by log name.

    Parameters
    ----------
    path : str or Path
        A parameter file; only a FIT.json (JSON with ``parameters`` and
        ``initial_temperatures`` tables) has any.

    Returns
    -------
    dict of str to float
        ``{log name: T0 [°C]}``; empty for a TOML, a plain parameter file, or a fit
        that estimated none.

    Raises
    ------
    ParameterError
        A FIT.json whose ``initial_temperatures`` entry is not a finite number.
    """
    path = Path(path)
    if path.suffix.lower() != ".json" or not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        return {}                      # load_parameters reports a bad file
    if not (isinstance(data, dict) and isinstance(data.get("parameters"), dict)):
        return {}
    table = data.get("initial_temperatures") or {}
    out = {}
    for name, entry in (table.items() if isinstance(table, dict) else ()):
        value = entry.get("value") if isinstance(entry, dict) else entry
        if isinstance(value, bool) or not isinstance(value, int | float) \
                or not math.isfinite(value):
            raise ParameterError(f"{path}: initial_temperatures.{name} must be a finite "
                                 f"number, got {value!r}")
        out[str(name)] = float(value)
    return out


def save_parameters(params: Parameters, path: str | Path) -> Path:
    """Write parameters as TOML (or JSON if the suffix is ``.json``), atomically.

    Parameters
    ----------
    params : Parameters
        The values to write (all canonical names).
    path : str or Path
        Destination; ``.json`` for JSON, anything else for TOML.

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    ParameterError
        A value is NaN or infinite (no file is written: :func:`load_parameters`
        would refuse it).
    """
    from .data import atomic_write_text

    path = Path(path)
    values = params.to_dict()
    for name, value in values.items():
        if not math.isfinite(value):
            raise ParameterError(f"cannot write {path}: parameter {name} must be finite, "
                                 f"got {value}")
    if path.suffix.lower() == ".json":
        text = json.dumps(values, indent=2, allow_nan=False) + "\n"
    else:
        lines = ["# sma-casadi parameter file: SI units, temperatures in °C",
                 f"# derived: wire_length = {params.wire_length:.6g} m"]
        lines += [f"{k} = {v!r}" for k, v in values.items()]
        text = "\n".join(lines) + "\n"
    return atomic_write_text(path, text)


def parse_override(text: str) -> tuple[str, float]:
    """Parse a ``NAME=VALUE`` override string.

    Parameters
    ----------
    text : str

    Returns
    -------
    (str, float)

    Raises
    ------
    ParameterError
        If ``text`` is not ``NAME=VALUE``, the name is unknown or the value is not a
        finite number.
    """
    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep or not name:
        raise ParameterError(f"--set {text!r}: expected NAME=VALUE")
    if name not in Parameters.names():
        raise ParameterError(f"--set {text!r}: unknown parameter name {name!r}")
    try:
        number = float(value)
    except ValueError:
        raise ParameterError(f"--set {text!r}: value {value!r} is not a number") from None
    if not math.isfinite(number):
        raise ParameterError(f"--set {text!r}: the value must be finite")
    return name, number


def apply_overrides(params: Parameters, overrides) -> Parameters:
    """Apply ``NAME=VALUE`` strings (or ``(name, value)`` pairs) to a parameter set.

    Parameters
    ----------
    params : Parameters
    overrides : iterable of str or (str, float)

    Returns
    -------
    Parameters
    """
    changes = {}
    for item in overrides or []:
        name, value = parse_override(item) if isinstance(item, str) else item
        changes[name] = value
    return params.replace(**changes) if changes else params


def resolve_parameters(preset_name: str | None = None, params_file: str | Path | None = None,
                       overrides=None) -> Parameters:
    """Build the parameter set the command line describes and validate it.

    Parameters
    ----------
    preset_name : str, optional
        Preset name (default ``paper``); the base when ``params_file`` is given too.
    params_file : str or Path, optional
        Parameter file; its values replace the preset's.
    overrides : iterable of str, optional
        ``NAME=VALUE`` strings, applied last.

    Returns
    -------
    Parameters

    Raises
    ------
    ParameterError
        The file or an override is not valid, or the result is not a physical wire
        (then naming the file, if one was given).
    """
    params = preset(preset_name or "paper")
    if params_file is not None:
        params = load_parameters(params_file, base=params)
    params = apply_overrides(params, overrides)
    try:
        return params.validate()
    except ParameterError as err:
        if params_file is None:
            raise
        with_set = " with --set" if list(overrides or ()) else ""
        raise ParameterError(f"{params_file}{with_set}: {err}") from None
