"""Demo: write synthetic logs from a known "true" wire, fit them, compare with the truth.

Three logs (steps, staircase with minor loops, PRBS) from a wire whose
hysteresis and convection differ from the ``paper`` preset; the fit starts
from the preset, estimates 6 parameters with 4 starts, validates on a
held-out log and draws the figures. Writes into ``--out`` (default ``out/fit_demo``):
``FIT.json``, ``FIT.png``, ``FIT_validation.png``, ``FIT_profile_mu_plus.png``,
``fitted.toml`` and the logs.

Run: ``.venv/bin/python experiments/fit_demo.py``
"""

from __future__ import annotations

import argparse
from pathlib import Path

from identification import FitSettings, fit
from identification.synthetic import write_synthetic_logs
from sma_casadi.parameters import Parameters

TRUTH = Parameters().replace(h0=50.0, h2=0.0035, mu_plus=75.0, sigma_plus=4.0, mu_minus=45.0,
                             sigma_minus=3.5)
ESTIMATE = ["h0", "h2", "mu_plus", "sigma_plus", "mu_minus", "sigma_minus"]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/fit_demo")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    out = Path(args.out)
    logs = write_synthetic_logs(TRUTH, out / "logs", duration=15.0, seed=1)
    held_out = write_synthetic_logs(TRUTH, out / "held_out", kinds=("prbs",), duration=15.0,
                                    seed=50)
    result = fit(logs, ESTIMATE, base=Parameters(),
                 settings=FitSettings(starts=4, verbose=not args.quiet))
    result.validate(held_out)
    result.profile("mu_plus").plot(out / "FIT_profile_mu_plus.png")
    result.validation.plot(out / "FIT_validation.png")
    result.plot(out / "FIT.png")
    result.save(out / "FIT.json")
    result.save_parameters(out / "fitted.toml")
    print(result.summary())
    print()
    print(f"{'parameter':<14}{'truth':>12}{'fitted':>12}{'± std':>10}{'error/std':>11}")
    for n in ESTIMATE:
        truth, value, std = getattr(TRUTH, n), result.values[n], result.std[n]
        print(f"{n:<14}{truth:>12.6g}{value:>12.6g}{std:>10.2g}{(value - truth) / std:>11.2f}")
    print(f"wrote {out}/FIT.json, FIT.png, FIT_validation.png, FIT_profile_mu_plus.png, "
          "fitted.toml")


if __name__ == "__main__":
    main()
