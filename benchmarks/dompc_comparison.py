"""The NMPC step against do-mpc's MPC on the same plant, horizon and transcription.

    python benchmarks/dompc_comparison.py --out out/bench_dompc_comparison.json
    python benchmarks/dompc_comparison.py --freq 1 --duration 4 --horizon 15

Both controllers predict with the same wire model (:func:`sma_casadi.interop.to_dompc_model`
for do-mpc; the NMPC's own prediction, with the same switch smoothing), over the same
horizon of ``N`` uniform intervals of one sample time, transcribed by Radau collocation
(degree 3, one element per interval), solved by Ipopt with MUMPS and warm-started from
the previous solution at every sample. A third run, ``nmpc_rti``, is the project's
default NMPC (the real-time iteration: RK4 multiple shooting, one Gauss–Newton step and
a ``daqp`` QP per sample) on the same horizon of N intervals of one sample time — the
controller a user runs, which is what the ratio ``ratio_do_mpc_over_nmpc_rti`` compares
with do-mpc's collocation + Ipopt. Each runs in closed loop on the plant
(:func:`sma_casadi.closedloop.run_closed_loop`, 4 + 3 sin(2π f t) mm from the cold start)
and the harness times every controller call (``time.perf_counter``); the first, cold
call is reported apart. The JSON holds, for both, the step time median / p99 / max
[ms], the tracking RMSE over the last reference period [mm], and the ratios
do-mpc / NMPC.

The objectives are each library's natural tracking problem, not one formula: the NMPC
its own (DESIGN.md: position error, power-rate term, hysteresis guides, soft
temperature limit, in u = (v/vmax)²); do-mpc the position error squared with the same
weight, a small penalty on the voltage change, v in [0, vmax] and the same soft
temperature limit. The RMSE says how well each problem tracks; the step time what
each costs. Measured figures: docs/interop.md.
do-mpc is an optional dependency of this benchmark only
(``pip install sma-casadi[interop]``). Timings depend on the machine's load.
"""

from __future__ import annotations

import argparse
import math
import os
import time as _time
import warnings

import numpy as np

from mpc.nmpc import NMPCController, NMPCSettings
from mpc.transcription import DirectCollocation
from sma_casadi.bench import machine_info, step_time_stats
from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop
from sma_casadi.controllers import ControllerLimits
from sma_casadi.data import atomic_write_text, json_text
from sma_casadi.interop import to_dompc_model
from sma_casadi.model import SMAModel
from sma_casadi.parameters import preset
from sma_casadi.reference import Sine

#: Ipopt options shared by both: the NMPC's own for ``solver="ipopt"`` (MUMPS is Ipopt's
#: default linear solver in the casadi wheel), given to do-mpc as they are.
IPOPT = {"linear_solver": "mumps", "print_level": 0, "sb": "yes", "tol": 1e-6,
         "max_iter": 100, "warm_start_init_point": "yes", "mu_init": 1e-3}


class DoMPCController:
    """A do-mpc MPC as a Python-stepped controller for ``run_closed_loop``.

    Parameters
    ----------
    params : Parameters
        The prediction model.
    limits : ControllerLimits
        Sample time, vmax, tmax.
    settings : NMPCSettings
        Horizon, weights, temperature margin and penalty, switch smoothing: the NMPC's.
    """

    name = "do-mpc"

    def __init__(self, params, limits: ControllerLimits, settings: NMPCSettings):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            import do_mpc
        self.params, self.limits, self.settings = params, limits, settings
        self.stroke_mm = 1e3 * params.stroke
        start = _time.perf_counter()
        model = to_dompc_model(params, SMAModel(settings.model), setup=False)
        model.set_variable("_tvp", "reference_mm")
        model.setup()
        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = settings.horizon
        mpc.settings.t_step = limits.sample_time
        mpc.settings.n_robust = 0
        mpc.settings.state_discretization = "collocation"
        mpc.settings.collocation_type = "radau"
        mpc.settings.collocation_deg = settings.transcription.degree
        mpc.settings.collocation_ni = 1
        mpc.settings.store_full_solution = False
        mpc.settings.nlpsol_opts = {"print_time": False,
                                    **{f"ipopt.{k}": v for k, v in IPOPT.items()}}
        error = (model.aux["position_mm"] - model.tvp["reference_mm"]) ** 2
        mpc.set_objective(lterm=settings.position_weight * error,
                          mterm=settings.position_weight * error)
        mpc.set_rterm(voltage_V=settings.rate_weight)
        mpc.bounds["lower", "_u", "voltage_V"] = 0.0
        mpc.bounds["upper", "_u", "voltage_V"] = limits.vmax
        mpc.set_nl_cons("temperature_C", model.x["temperature_C"],
                        ub=limits.tmax - settings.temperature_margin, soft_constraint=True,
                        penalty_term_cons=settings.temperature_penalty)
        self._template = mpc.get_tvp_template()
        self._preview = np.zeros(settings.horizon + 1)
        mpc.set_tvp_fun(self._tvp)
        mpc.setup()
        self.mpc = mpc
        self.build_time = _time.perf_counter() - start
        self.failures = 0
        self.cold_solve_time = math.nan

    @property
    def preview_length(self) -> int:
        """Reference samples per step: the horizon's nodes."""
        return self.settings.horizon + 1

    def _tvp(self, t_now):
        for k in range(self.settings.horizon + 1):
            self._template["_tvp", k, "reference_mm"] = self._preview[k]
        return self._template

    def _state(self, sample):
        xi = min(max(1.0 - sample["position_mm"] / self.stroke_mm, 0.0), 1.0)
        return np.array([[sample["temperature_C"]], [xi]])

    def reset(self, sample=None, time: float = 0.0) -> None:
        """Start a run from the first measurement.

        The initial guess holds the state and vmax/2: the heat input is v²/R, so at
        v = 0 every gradient with respect to the voltage vanishes (at 0 V do-mpc's
        first solves stall: RMSE 4.5 instead of 1.2 mm measured).

        Parameters
        ----------
        sample : dict, optional
            ``position_mm``, ``temperature_C``.
        time : float
            Start time [s] (unused).
        """
        self.failures = 0
        self._samples = 0
        if sample is not None:
            self.mpc.x0 = self._state(sample)
            self.mpc.u0 = np.full((1, 1), 0.5 * self.limits.vmax)
            self.mpc.set_initial_guess()

    def step(self, time: float, sample, reference_preview) -> float:
        """Voltage for this sample (do-mpc warm-starts from its previous solution).

        Parameters
        ----------
        time : float
            Sample time [s].
        sample : dict
            ``position_mm`` and ``temperature_C`` measured now.
        reference_preview : array_like
            Reference [mm] at the horizon's nodes.

        Returns
        -------
        float
            Voltage [V].
        """
        self._preview[:] = np.asarray(reference_preview, dtype=float)[:self.preview_length]
        start = _time.perf_counter()
        u = self.mpc.make_step(self._state(sample))
        if self._samples == 0:
            self.cold_solve_time = _time.perf_counter() - start
        self._samples += 1
        if not self.mpc.solver_stats["success"]:
            self.failures += 1
        return float(np.clip(np.asarray(u).ravel()[0], 0.0, self.limits.vmax))


def record(controller, run, build_time) -> dict:
    """A controller's JSON record.

    Parameters
    ----------
    controller : NMPCController or DoMPCController
    run : ClosedLoopResult
    build_time : float
        [s]

    Returns
    -------
    dict
    """
    return {**run.metrics.to_dict(), "solve_time_ms": step_time_stats(run.solve_times[1:]),
            "cold_solve_ms": controller.cold_solve_time * 1e3, "build_time_s": build_time,
            "failures": int(controller.failures)}


def main(argv=None):
    """Run the comparison; see the module docstring.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default ``sys.argv``).
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/bench_dompc_comparison.json")
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--freq", type=float, default=0.5, help="reference frequency [Hz]")
    parser.add_argument("--duration", type=float, default=6.0, help="per run [s]")
    parser.add_argument("--sample-time", type=float, default=0.05, help="[s]")
    parser.add_argument("--horizon", type=int, default=20, help="intervals N")
    args = parser.parse_args(argv)
    params = preset(args.preset)
    limits = ControllerLimits(sample_time=args.sample_time,
                              ambient_temperature=params.ambient_temperature)
    settings = NMPCSettings(horizon=args.horizon, interval=args.sample_time, grid="uniform",
                            transcription=DirectCollocation(degree=3, scheme="radau"),
                            solver="ipopt", max_iter=IPOPT["max_iter"],
                            tolerance=IPOPT["tol"])
    rti = NMPCSettings(horizon=args.horizon, interval=args.sample_time, grid="uniform")
    loop = ClosedLoopSettings(sample_time=args.sample_time, duration=args.duration)
    results = {}
    for name, build in [("nmpc", lambda: NMPCController(params, limits, settings)),
                        ("nmpc_rti", lambda: NMPCController(params, limits, rti)),
                        ("do_mpc", lambda: DoMPCController(params, limits, settings))]:
        start = _time.perf_counter()
        controller = build()
        build_time = _time.perf_counter() - start
        run = run_closed_loop(controller, params, Sine(args.freq), loop)
        results[name] = record(controller, run, build_time)
        print(f"{name:7s} RMSE {results[name]['rmse_mm']:.4f} mm, step median "
              f"{results[name]['solve_time_ms']['median']:.2f} ms, p99 "
              f"{results[name]['solve_time_ms']['p99']:.2f} ms, failures "
              f"{results[name]['failures']}")
    theirs = results["do_mpc"]
    ratios = {}
    for ours_name in ("nmpc", "nmpc_rti"):
        ours = results[ours_name]
        ratios[ours_name] = {
            "step_median": theirs["solve_time_ms"]["median"] / ours["solve_time_ms"]["median"],
            "step_p99": theirs["solve_time_ms"]["p99"] / ours["solve_time_ms"]["p99"],
            "rmse": theirs["rmse_mm"] / ours["rmse_mm"]}
        print(f"do-mpc / {ours_name}: step median ×{ratios[ours_name]['step_median']:.2f}, "
              f"p99 ×{ratios[ours_name]['step_p99']:.2f}, RMSE ×{ratios[ours_name]['rmse']:.2f}")
    ratio = ratios["nmpc"]
    doc = {"benchmark": "dompc_comparison",
           "settings": {"preset": args.preset, "freq_hz": args.freq,
                        "duration_s": args.duration, "sample_time_s": args.sample_time,
                        "horizon": args.horizon, "grid": "uniform",
                        "transcription": "radau collocation, degree 3, 1 element/interval",
                        "ipopt": IPOPT},
           "machine": {**machine_info(), "load_average": list(os.getloadavg())},
           **results, "ratio_do_mpc_over_nmpc": ratio,
           "ratio_do_mpc_over_nmpc_rti": ratios["nmpc_rti"]}
    atomic_write_text(args.out, json_text(doc, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
