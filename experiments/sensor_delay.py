"""The SIMC cascade against a delayed position sensor: tracking RMSE per delay.

    python experiments/sensor_delay.py --delays 0,1,2,3,4 --durations 20,60

The cascade with its default (SIMC) gains on the ``paper`` wire tracks
4 + 3 sin(2π·0.2 t) mm from the cold start at Ts = 10 ms, through
:func:`sma_casadi.plants.run_with_plant` on the model as the plant wrapped in
``Delayed(samples)`` (every measurement that many samples old). RMSE over the
last period, as the benchmark, and the largest |error| there; over the run's
second half, the RMS error and the frequency of its largest spectral line
(0.2 Hz: the error follows the reference; above: the loop oscillates). Quoted
in docs/plants.md.
"""

from __future__ import annotations

import argparse

import numpy as np

from sma_casadi.parameters import preset
from sma_casadi.plants import Delayed, compose, layer, model_plant, run_with_plant
from sma_casadi.reference import Sine
from sma_casadi.tuning_rules import default_controller


def main(argv=None) -> None:
    """Print one row per delay and duration.

    Parameters
    ----------
    argv : list of str, optional
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--delays", default="0,1,2,3,4", help="delays [samples]")
    parser.add_argument("--durations", default="20,60", help="run lengths [s]")
    parser.add_argument("--freq", type=float, default=0.2, help="reference frequency [Hz]")
    args = parser.parse_args(argv)
    params = preset("paper")
    reference = Sine(args.freq)
    print("delay_samples,duration_s,rmse_mm,max_abs_error_mm,second_half_rms_mm,"
          "second_half_peak_hz")
    for delay in (int(d) for d in args.delays.split(",")):
        for duration in (float(d) for d in args.durations.split(",")):
            controller = default_controller("cascade", params)
            factory = compose(model_plant(params), layer(Delayed, samples=delay))
            run = run_with_plant(controller, factory, reference, controller.limits.sample_time,
                                 duration=duration)
            error = run.position - run.reference
            last = np.abs(error[run.time >= run.time[-1] - 1.0 / args.freq])
            half = error[run.time >= duration / 2]
            spectrum = np.abs(np.fft.rfft(half - half.mean()))
            peak = np.fft.rfftfreq(len(half), controller.limits.sample_time)[spectrum.argmax()]
            print(f"{delay},{duration:g},{run.metrics.rmse_mm:.3f},{last.max():.3f},"
                  f"{np.sqrt(np.mean(half ** 2)):.3f},{peak:.2f}", flush=True)


if __name__ == "__main__":
    main()
