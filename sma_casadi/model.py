"""The symbolic SMA wire model (seed Eq. 1–8), built once in CasADi.

States x = (T [°C], ξ martensite fraction), input v [V], parameters θ: the full
vector of canonical parameters in :meth:`Parameters.names` order. Identification,
autotuning and NMPC call these functions with symbolic sub-vectors of θ.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from .hysteresis import major_curves, martensite_rate, stress_shift
from .parameters import Parameters
from .stepsize import step_count
from .thermal import heat_loss
from .wire import martensite_length, resistance

__all__ = ["ModelSettings", "SMAModel", "OUTPUT_NAMES", "STATE_NAMES", "WIRE_TERMS"]

#: The optional real-wire parameters (all 0 = the base model).
WIRE_TERMS = ("thermal_expansion", "clausius_clapeyron", "bias_force", "bias_spring_rate")

STATE_NAMES = ("temperature_C", "martensite_fraction")
#: Rows of the output map y(x, v, θ), named as CSV columns.
OUTPUT_NAMES = ("temperature_C", "martensite_fraction", "resistance_ohm", "current_A",
                "position_mm")


@dataclass(frozen=True)
class ModelSettings:
    """Numerical settings of the model, not physical parameters.

    Parameters
    ----------
    switch_smoothing : float
        Width ε [°C/s] of the tanh switch between the heating and cooling
        branches. The bias it causes is confined to |Ṫ| ≲ ε, where the rate of ξ
        is itself ∝ Ṫ; at the default it is far below any sensor's noise
        (see ``tests/test_model.py::test_smoothing_converges``).
    max_step : float
        Largest RK4 step [s] used by simulations; intervals are split to respect it.
    project_to_band : bool
        Clip ξ after each RK4 step to the band between the major curves at the
        new temperature. The continuous model keeps the band invariant, but
        RK4 does not when the wire heats through the transformation within a
        few steps (24 V on the paper's wire: ~5000 °C/s, ~2 ms): ξ then lags
        ξ_H and, since the clamped rate has no restoring force outside the
        band, stays out of it for good (measured in docs/reliability.md, "States
        outside the band"). Inside the band the clip does nothing.
    wire_terms : bool
        Build the real-wire terms (``thermal_expansion``, the Clausius–Clapeyron
        shift under ``bias_force``/``bias_spring_rate``) into the expressions
        (default). False builds the base model only (≈ 20 % fewer operations per
        RK4 step), valid only for parameter sets whose four terms are all 0:
        :meth:`for_parameters` chooses it.
    """

    switch_smoothing: float = 0.01
    max_step: float = 1e-3
    project_to_band: bool = True
    wire_terms: bool = True

    def for_parameters(self, params: Parameters, estimated=()) -> ModelSettings:
        """These settings with ``wire_terms`` off when the terms are all 0 and not estimated.

        Parameters
        ----------
        params : Parameters
            The parameter set the model will be evaluated with.
        estimated : iterable of str
            Names that will vary (a term estimated from 0 needs the expressions).

        Returns
        -------
        ModelSettings
        """
        from dataclasses import replace

        needed = any(getattr(params, n) != 0 for n in WIRE_TERMS) or bool(
            set(estimated) & set(WIRE_TERMS))
        return replace(self, wire_terms=self.wire_terms and needed)


class SMAModel:
    """Continuous dynamics, outputs and RK4 steps of an SMA wire.

    Parameters
    ----------
    settings : ModelSettings, optional

    Attributes
    ----------
    dynamics : casadi.Function
        ``xdot = dynamics(x, v, theta)``.
    outputs : casadi.Function
        ``y = outputs(x, v, theta)``, rows :data:`OUTPUT_NAMES`.
    rk4 : casadi.Function
        One RK4 step of length h with v held: ``x_next = rk4(x, v, theta, h)``,
        ξ then clipped to the hysteresis band (``ModelSettings.project_to_band``).
    """

    n_states = 2
    n_parameters = len(Parameters.names())

    def __init__(self, settings: ModelSettings | None = None):
        self.settings = settings or ModelSettings()
        x = ca.SX.sym("x", self.n_states)
        v = ca.SX.sym("v")
        theta = ca.SX.sym("theta", self.n_parameters)
        h = ca.SX.sym("h")
        xdot = self.rate(x, v, theta)
        self.dynamics = ca.Function("sma_dynamics", [x, v, theta], [xdot],
                                    ["x", "v", "theta"], ["xdot"])
        self.outputs = ca.Function("sma_outputs", [x, v, theta], [self.output_expr(x, v, theta)],
                                   ["x", "v", "theta"], ["y"])
        k1 = self.dynamics(x, v, theta)
        k2 = self.dynamics(x + h / 2 * k1, v, theta)
        k3 = self.dynamics(x + h / 2 * k2, v, theta)
        k4 = self.dynamics(x + h * k3, v, theta)
        x_next = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if self.settings.project_to_band:
            x_next = self.project_to_band(x_next, theta)
        self.rk4 = ca.Function("sma_rk4", [x, v, theta, h], [x_next],
                               ["x", "v", "theta", "h"], ["x_next"])

    @staticmethod
    def unpack(theta) -> dict:
        """Split a parameter vector (numeric or symbolic) into named entries.

        Parameters
        ----------
        theta : casadi.SX or array_like
            Parameter vector in :meth:`Parameters.names` order.

        Returns
        -------
        dict
            ``{name: theta[i]}``.
        """
        return {name: theta[i] for i, name in enumerate(Parameters.names())}

    @staticmethod
    def wire_length(p) -> object:
        """Martensite wire length l_M = A_s²/(4πV) (the current length is l_M − stroke·(1 − ξ)).

        Parameters
        ----------
        p : dict
            Named parameters, as :meth:`unpack` returns them.

        Returns
        -------
        casadi.SX or float
            l_M [m].
        """
        return martensite_length(p["surface_area"], p["volume"])

    @classmethod
    def position_mm(cls, x, p):
        """Position (contraction) 1e3·(stroke·(1 − ξ) − α·l·(T − T_e)) [mm].

        The one home of the position formula: the transformation shortens the wire
        by up to ``stroke``, thermal expansion (``thermal_expansion`` α, default 0)
        lengthens it by α·l·(T − T_e), l = :meth:`wire_length`. Written so that
        α = 0 gives exactly 1e3·stroke·(1 − ξ).

        Parameters
        ----------
        x : casadi.SX or array_like
            State (T [°C], ξ).
        p : dict
            Named parameters, as :meth:`unpack` returns them.

        Returns
        -------
        casadi.SX or float
            Position [mm].
        """
        return (1e3 * p["stroke"] * (1 - x[1]) - 1e3 * p["thermal_expansion"]
                * cls.wire_length(p) * (x[0] - p["ambient_temperature"]))

    @classmethod
    def martensite_from_position(cls, position_mm, temperature, p):
        """Martensite fraction that a position reading means at a temperature [–].

        The inverse of :meth:`position_mm` in ξ: ξ = 1 − (x + 1e3·α·l·(T − T_e)) /
        (1e3·stroke), not clipped (a reading outside the stroke gives ξ outside
        [0, 1]; callers clip). With α = 0 it is exactly 1 − x / (1e3·stroke).

        Parameters
        ----------
        position_mm : float or casadi.SX
            Position (contraction) [mm].
        temperature : float or casadi.SX
            T [°C] (matters only with ``thermal_expansion``).
        p : dict
            Named parameters, as :meth:`unpack` returns them.

        Returns
        -------
        float or casadi.SX

        Examples
        --------
        >>> from sma_casadi.parameters import preset
        >>> p = SMAModel.unpack(preset("paper").replace(thermal_expansion=1e-5).to_vector())
        >>> x = SMAModel.position_mm((70.0, 0.25), p)
        >>> round(float(SMAModel.martensite_from_position(x, 70.0, p)), 12)
        0.25
        """
        expansion = 1e3 * p["thermal_expansion"] * cls.wire_length(p) * (
            temperature - p["ambient_temperature"])
        return 1.0 - (position_mm + expansion) / (1e3 * p["stroke"])

    @classmethod
    def stress_shift(cls, x, p):
        """Clausius–Clapeyron shift of μ± under the bias load, and its partial derivatives.

        σ = (bias_force + bias_spring_rate·x)/A_wire, A_wire = V/l and x the
        contraction (:meth:`position_mm` in metres); s = clausius_clapeyron·σ
        (:func:`~sma_casadi.hysteresis.stress_shift`). All three are exactly 0 when
        ``clausius_clapeyron`` is 0.

        Parameters
        ----------
        x : casadi.SX or array_like
            State (T [°C], ξ).
        p : dict
            Named parameters, as :meth:`unpack` returns them.

        Returns
        -------
        (shift, d_shift_d_xi, d_shift_d_temperature)
            s [K], ∂s/∂ξ [K], ∂s/∂T [K/K].
        """
        area = p["volume"] / cls.wire_length(p)
        force = p["bias_force"] + p["bias_spring_rate"] * 1e-3 * cls.position_mm(x, p)
        per_metre = stress_shift(p["bias_spring_rate"] / area, p["clausius_clapeyron"])
        return (stress_shift(force / area, p["clausius_clapeyron"]), -per_metre * p["stroke"],
                -per_metre * p["thermal_expansion"] * cls.wire_length(p))

    def resistance(self, x, theta):
        """Resistance R = ρ_e l² / V (seed Eq. 6–8) [Ω].

        Parameters
        ----------
        x : casadi.SX or array_like
            State (T [°C], ξ).
        theta : casadi.SX or array_like
            Parameter vector.

        Returns
        -------
        casadi.SX or casadi.DM
        """
        p = self.unpack(theta)
        return resistance(x[1], p["rho_martensite"], p["rho_austenite"], self.wire_length(p),
                          p["stroke"], p["volume"])

    def holding_voltage_squared(self, temperature, xi, params: Parameters):
        """Squared voltage that holds the wire at a temperature in steady state, v² = loss·R.

        The electrical power v²/R then balances the convective loss
        h(T) A_s (T − T_e) (:func:`~sma_casadi.thermal.heat_loss`) at the state
        (T, ξ); for a point on a major curve take ξ = ξ_H(T) or T =
        :func:`~sma_casadi.hysteresis.curve_temperature` of ξ. The one home of this
        formula: the SIMC operating point and the NMPC's feedforward use it.

        Parameters
        ----------
        temperature : float or casadi.SX
            T [°C].
        xi : float or casadi.SX
            Martensite fraction ξ (sets the resistance).
        params : Parameters
            The wire.

        Returns
        -------
        casadi.DM or casadi.SX
            v² [V²] (1×1; ``float()`` of it for numbers).
        """
        resistance = self.resistance(ca.vertcat(temperature, xi), ca.DM(params.to_vector()))
        return params.heat_loss(temperature) * resistance

    def rate(self, x, v, theta, heating_weight=None):
        """Right-hand side f(x, v, θ) of the thermal balance and the Duhem model.

        Parameters
        ----------
        x : casadi.SX or array_like
            State (T [°C], ξ).
        v : casadi.SX or float
            Applied voltage [V].
        theta : casadi.SX or array_like
            Parameter vector.
        heating_weight : float or casadi.SX, optional
            None: the smoothed Duhem switch. Otherwise the switch is fixed at this
            weight, 1 for the heating branch, 0 for the cooling one, whatever the sign
            of Ṫ (one-sided linearisations for the NMPC).

        Returns
        -------
        casadi.SX or casadi.DM
            (Ṫ [°C/s], dξ/dt [1/s]).
        """
        p = self.unpack(theta)
        temperature, xi = x[0], x[1]
        heat_in = v**2 / self.resistance(x, theta)
        heat_out = heat_loss(temperature, p["h0"], p["h1"], p["h2"], p["surface_area"],
                             p["ambient_temperature"])
        temperature_rate = (heat_in - heat_out) / (p["density"] * p["specific_heat"] * p["volume"])
        if not self.settings.wire_terms:
            return ca.vertcat(temperature_rate, martensite_rate(
                temperature, temperature_rate, xi, p["mu_plus"], p["sigma_plus"],
                p["mu_minus"], p["sigma_minus"], self.settings.switch_smoothing,
                weight=heating_weight))
        # Under a bias load both curves shift by s(ξ, T): μ± + s.
        shift, shift_xi, shift_t = self.stress_shift(x, p)
        xi_rate = martensite_rate(temperature, temperature_rate, xi, p["mu_plus"] + shift,
                                  p["sigma_plus"], p["mu_minus"] + shift, p["sigma_minus"],
                                  self.settings.switch_smoothing, weight=heating_weight,
                                  shift_slope=(shift_xi, shift_t))
        return ca.vertcat(temperature_rate, xi_rate)

    def project_to_band(self, x, theta):
        """State with ξ clipped to the band between ξ_C(T) and ξ_H(T) (either order).

        Parameters
        ----------
        x : casadi.SX or array_like
            State (T [°C], ξ).
        theta : casadi.SX or array_like
            Parameter vector in :meth:`Parameters.names` order.

        Returns
        -------
        casadi.SX or casadi.DM
            ``(T, clip(ξ))``; where σ+ ≠ σ− inverts the band, its ends are swapped.
            Under a bias load the curves are taken at T − s(ξ, T) with the ξ given.
        """
        p = self.unpack(theta)
        mu_plus, mu_minus = p["mu_plus"], p["mu_minus"]
        if self.settings.wire_terms:
            shift = self.stress_shift(x, p)[0]
            mu_plus, mu_minus = mu_plus + shift, mu_minus + shift
        xi_heat, xi_cool = major_curves(x[0], mu_plus, p["sigma_plus"], mu_minus,
                                        p["sigma_minus"])
        low, high = ca.fmin(xi_heat, xi_cool), ca.fmax(xi_heat, xi_cool)
        return ca.vertcat(x[0], ca.fmin(ca.fmax(x[1], low), high))

    def output_expr(self, x, v, theta):
        """Outputs (T, ξ, R, i, position in mm) as a CasADi expression.

        Position from :meth:`position_mm` (thermal expansion included; the
        resistance uses the transformation length only).

        Parameters
        ----------
        x : casadi.SX or array_like
            State (T [°C], ξ).
        v : casadi.SX or float
            Applied voltage [V] (sets the current).
        theta : casadi.SX or array_like
            Parameter vector.

        Returns
        -------
        casadi.SX or casadi.DM
            Rows :data:`OUTPUT_NAMES`.
        """
        p = self.unpack(theta)
        resistance = self.resistance(x, theta)
        position_mm = (self.position_mm(x, p) if self.settings.wire_terms
                       else 1e3 * p["stroke"] * (1 - x[1]))
        return ca.vertcat(x[0], x[1], resistance, v / resistance, position_mm)

    def discrete_step(self, sample_time: float, substeps: int | None = None) -> ca.Function:
        """Plant over one sample with v held (zero-order hold): ``x_next = step(x, v, theta)``.

        Parameters
        ----------
        sample_time : float
            Sample time [s].
        substeps : int, optional
            RK4 steps per sample; default ``ceil(sample_time / settings.max_step)``.

        Returns
        -------
        casadi.Function
        """
        n = substeps or step_count(sample_time, self.settings.max_step)
        x = ca.SX.sym("x", self.n_states)
        v = ca.SX.sym("v")
        theta = ca.SX.sym("theta", self.n_parameters)
        xk = x
        for _ in range(n):
            xk = self.rk4(xk, v, theta, sample_time / n)
        return ca.Function("sma_step", [x, v, theta], [xk], ["x", "v", "theta"], ["x_next"])

    def rk4_steps(self, n: int) -> ca.Function:
        """``rk4`` accumulated over ``n`` steps, built once per ``n`` and cached.

        Building a ``mapaccum`` costs more per step than evaluating it
        (docs/sweeps.md, "Build costs of the model"), so long simulations call one
        fixed-size block repeatedly.

        Parameters
        ----------
        n : int
            Steps per call.

        Returns
        -------
        casadi.Function
            ``X = f(x0, V, theta, H)`` with V and H of shape (1, n); X (2, n) holds the
            state after each step.
        """
        cache = self.__dict__.setdefault("_rk4_steps", {})
        if n not in cache:
            cache[n] = self.rk4.mapaccum(f"sma_rk4_{n}", n)
        return cache[n]

    @classmethod
    def heating_curve_fraction(cls, temperature, p, iterations: int = 50):
        """Martensite fraction on the major heating curve under the bias load, symbolically.

        The one home of the loaded heating curve's ξ at a temperature: ξ solves
        ξ = g(ξ) = 1 − h+(T; μ+ + s(ξ, T), σ+), with s the Clausius–Clapeyron shift
        of :meth:`stress_shift` (the load, and so the shift, depends on the position
        and hence on ξ). f(ξ) = ξ − g(ξ) rises with ξ (∂g/∂ξ ≤ 0: the spring only
        helps) from f(0) ≤ 0 to f(1) ≥ 0, so ``iterations`` bisection steps on
        [0, 1] bracket the root (to 2⁻⁵⁰ by default); one Newton step from there
        carries the implicit function's derivative, −f_θ/f_ξ, exactly to first order
        (the bisection's own derivative is zero), and a last fixed-point step
        ξ = g(ξ) keeps it. Without a Clausius–Clapeyron slope s is exactly 0 and the
        result is exactly 1 − h+(T) with its usual derivatives. Differentiable, so
        the fit's initial state (``identification.integration``) can use it.

        Parameters
        ----------
        temperature : float or casadi.SX or casadi.MX
            T [°C].
        p : dict
            Named parameters, as :meth:`unpack` returns them (floats or symbols).
        iterations : int
            Bisection steps.

        Returns
        -------
        casadi.SX or casadi.MX or casadi.DM
            ξ on the loaded heating curve.

        Examples
        --------
        >>> from sma_casadi.parameters import preset
        >>> p = preset("paper").to_dict()
        >>> float(SMAModel.heating_curve_fraction(p["mu_plus"], p))
        0.5
        """
        from .hysteresis import austenite_curve, curve_slope

        def g(xi):
            shift, d_shift_d_xi, _ = cls.stress_shift([temperature, xi], p)
            mu = p["mu_plus"] + shift
            # ∂g/∂ξ = g+'·∂s/∂ξ ≤ 0, with g+ the heating curve's density at μ+ + s
            return (1.0 - austenite_curve(temperature, mu, p["sigma_plus"]),
                    curve_slope(temperature, mu, p["sigma_plus"]) * d_shift_d_xi)

        low, high = 0.0, 1.0
        for _ in range(iterations):
            middle = 0.5 * (low + high)
            above = middle - g(middle)[0] > 0
            low, high = ca.if_else(above, low, middle), ca.if_else(above, middle, high)
        xi = 0.5 * (low + high)
        value, slope = g(xi)
        xi = xi - (xi - value) / (1.0 - slope)
        return g(xi)[0]

    def heating_curve_state(self, params: Parameters, temperature: float) -> list[float]:
        """State on the major heating curve at a temperature, under the bias load.

        ξ solves ξ = 1 − h+(T − μ+ − s(ξ, T)) (:meth:`heating_curve_fraction`;
        without a Clausius–Clapeyron slope simply 1 − h+(T)): the state of a wire
        heated from cold to T, e.g. a run that starts warm.

        Parameters
        ----------
        params : Parameters
            The wire.
        temperature : float
            T [°C].

        Returns
        -------
        list of float
            ``[T, ξ]``.
        """
        return [float(temperature),
                float(self.heating_curve_fraction(float(temperature), params.to_dict()))]

    def heating_curve_temperature(self, params: Parameters, martensite_fraction: float) -> float:
        """Temperature at which the major heating curve, under the bias load, passes a ξ.

        T solves T = μ+ + s(ξ, T) + σ+ √2 erfinv(1 − 2ξ)
        (:func:`~sma_casadi.hysteresis.curve_temperature` with the Clausius–Clapeyron
        shift s of :meth:`stress_shift`; a fixed point because s depends on T through the
        thermal expansion): the inverse of :meth:`heating_curve_state`. Without a
        Clausius–Clapeyron slope s is exactly 0 and T the unloaded curve's.

        Parameters
        ----------
        params : Parameters
            The wire.
        martensite_fraction : float
            ξ, strictly inside (0, 1).

        Returns
        -------
        float
            T [°C].

        Examples
        --------
        >>> from sma_casadi.parameters import preset
        >>> SMAModel().heating_curve_temperature(preset("paper"), 0.5) == preset("paper").mu_plus
        True
        """
        from .hysteresis import curve_temperature

        p = params.to_dict()
        temperature = params.mu_plus
        for _ in range(100):   # |∂s/∂T| ≪ 1: contracts in a few steps
            shift = float(self.stress_shift([temperature, martensite_fraction], p)[0])
            previous, temperature = temperature, float(curve_temperature(
                martensite_fraction, p["mu_plus"] + shift, p["sigma_plus"]))
            if abs(temperature - previous) <= 1e-12 * max(1.0, abs(temperature)):
                break
        return temperature

    def initial_state(self, params: Parameters, temperature: float | None = None,
                      martensite_fraction: float = 1.0):
        """State (T, ξ); default ambient and fully martensitic, the design's cold start.

        Parameters
        ----------
        params : Parameters
            Supplies the ambient temperature.
        temperature : float, optional
            T [°C]; default ambient.
        martensite_fraction : float
            ξ (default 1, fully martensitic).

        Returns
        -------
        list of float
            ``[T, ξ]``.
        """
        t0 = params.ambient_temperature if temperature is None else temperature
        return [float(t0), float(martensite_fraction)]
