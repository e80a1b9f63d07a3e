"""Write synthetic experiment logs (voltage steps, staircase with minor loops, PRBS).

The logs follow the CSV data contract (same columns as a rig log), from any
parameter set, with chosen noise, optional sensor offsets and optional PWM
``duty`` + supply instead of ``voltage_V``.

Examples
--------
.venv/bin/python experiments/synthetic_logs.py --out-dir out/logs
.venv/bin/python experiments/synthetic_logs.py --out-dir out/logs --set mu_plus=75 \\
    --noise temperature_C=0.5,position_mm=0.05 --offset position_mm=0.3 --supply 10
"""

from __future__ import annotations

import argparse

from identification.cli import parse_assignments
from identification.synthetic import DEFAULT_NOISE, PROFILES, write_synthetic_logs
from sma_casadi.parameters import resolve_parameters


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out-dir", default="out/logs")
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--params", metavar="FILE", help="parameter file (the truth)")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="NAME=VALUE")
    parser.add_argument("--kinds", default="steps,staircase,prbs",
                        help=f"profiles among {', '.join(PROFILES)}")
    parser.add_argument("--noise", action="append", default=[], metavar="CHANNEL=STD",
                        help=f"noise std per channel (default {DEFAULT_NOISE})")
    parser.add_argument("--channels", default="temperature_C,position_mm")
    parser.add_argument("--offset", action="append", default=[], metavar="CHANNEL=VALUE",
                        help="sensor offset of the first log (k-th log: k × VALUE)")
    parser.add_argument("--supply", type=float, help="write duty + '# supply_V' instead of V")
    parser.add_argument("--duration", type=float, help="length of each log [s]")
    parser.add_argument("--dt", type=float, default=0.01, help="sample time [s]")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    truth = resolve_parameters(args.preset, args.params, args.overrides)
    paths = write_synthetic_logs(truth, args.out_dir, kinds=args.kinds.split(","),
                                 noise=parse_assignments(args.noise, "--noise"), seed=args.seed,
                                 duration=args.duration, dt=args.dt,
                                 channels=args.channels.split(","),
                                 offsets=parse_assignments(args.offset, "--offset"),
                                 supply=args.supply)
    for p in paths:
        print(p)


if __name__ == "__main__":
    main()
