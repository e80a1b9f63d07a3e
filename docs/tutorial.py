# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#   kernelspec:
#     display_name: Python 3
#     name: python3
# ---

# %% [markdown]
# # Tutorial: from rig logs to C code
#
# One pass through the toolkit on synthetic rig logs: **log → fit → tune → bench →
# codegen**. The script is a [jupytext](https://jupytext.readthedocs.io) "percent"
# notebook (`jupytext --to notebook docs/tutorial.py` opens it in Jupyter) and a
# plain script: `python docs/tutorial.py` runs it, and `tests/test_tutorial.py`
# runs it in the test suite so that it never rots. Durations are short so that it
# runs in seconds; the comments say what a real study would use.
#
# Outputs go to `$SMA_TUTORIAL_OUT` (default: a temporary directory).

# %%
import os
import tempfile
from pathlib import Path

import numpy as np

from identification import FitSettings, fit
from identification.synthetic import steps_profile, synthetic_log
from mpc.codegen import generate_controller_code
from mpc.tuning import TuningSettings, tune_gains
from sma_casadi import ExperimentLog, preset, read_log, write_csv
from sma_casadi.bench import BenchSettings, run_benchmark
from sma_casadi.controllers import ControllerLimits
from sma_casadi.reference import Sine

OUT = Path(os.environ.get("SMA_TUTORIAL_OUT") or tempfile.mkdtemp(prefix="sma_tutorial_"))
OUT.mkdir(parents=True, exist_ok=True)

# %% [markdown]
# ## 1. A rig log
#
# The "rig" is the paper's wire with its convection and transformation
# temperatures a little off: that is what the fit has to find. A log is a CSV file
# with units in the column names (`time_s`, `voltage_V`, `temperature_C`,
# `position_mm`, …, see the data contract in the guides).

# %%
rig = preset("paper").replace(h0=48.0, mu_plus=75.0, mu_minus=45.0)
time, voltage = steps_profile(duration=6.0, dt=0.02)       # a real test: 12 s or more
columns, comments = synthetic_log(rig, time, voltage, seed=1)
log_path = write_csv(OUT / "steps.csv", columns, comments)
log = read_log(log_path)
print(f"{log.name}: {log.n_samples} samples, channels {sorted(log.channels)}")

# %% [markdown]
# With the `interop` extra (`pip install sma-casadi[interop]`) the same log can come
# from a pandas DataFrame, checked with the same rules and error messages as the
# CSV reader:

# %%
try:
    import pandas as pd
except ImportError:
    pd = None
if pd is not None:
    frame = pd.read_csv(log_path, comment="#")
    from_frame = ExperimentLog.from_dataframe(frame, name="steps")
    assert np.array_equal(from_frame.time, log.time)

# %% [markdown]
# ## 2. Fit the model to the log
#
# Estimate the convection coefficient and the two transformation temperatures,
# starting from the paper's values. The fit reports a standard deviation and a
# 95 % interval per parameter.

# %%
result = fit([log], ["h0", "mu_plus", "mu_minus"], base=preset("paper"),
             settings=FitSettings(starts=1))
print(result.summary())
params = result.parameters
for name in result.estimate:
    assert abs(result.values[name] - getattr(rig, name)) < 5 * result.std[name] + 1e-6, name
if pd is not None:
    print(result.to_dataframe())

# %% [markdown]
# ## 3. Tune a PID on the fitted model
#
# Trajectory optimisation of the gains from the SIMC rule's start, on a sinusoid
# (a real tuning: the default 20 s scenarios and more iterations).

# %%
limits = ControllerLimits(sample_time=0.01, vmax=10.0, tmax=90.0,
                          ambient_temperature=params.ambient_temperature)
tuned = tune_gains("pid", params, TuningSettings(references=(Sine(0.2),), duration=5.0,
                                                 max_iter=5, restarts=0), progress=None)
print(f"tuned gains {tuned.gains}: objective {tuned.initial_objective:.4g} → "
      f"{tuned.objective:.4g} mm²")

# %% [markdown]
# ## 4. Benchmark the tuned PID and the cascade on the rig
#
# The controllers are designed on the fitted model (the cascade with its default
# rule) and run on the rig (here the synthetic truth), tracking 4 + 3 sin(2π f t)
# mm; the metrics cover the last reference period, after the start-up.

# %%
bench = run_benchmark(BenchSettings(controllers=("pid", "cascade"), freqs=(0.2,), duration=10.0,
                                    timing_samples=50),
                      plant_params=rig, model_params=params, gains={"pid": tuned.gains},
                      progress=None)
print(bench.table())
if pd is not None:
    print(bench.to_dataframe()[["controller", "freq_hz", "rmse_mm", "solve_time_p99_ms"]])

# %% [markdown]
# ## 5. Generate the controller's C code
#
# Dependency-free C (no allocation, fixed memory) with a test harness; `make` in the
# output directory builds it where a C compiler is present.

# %%
code = generate_controller_code("pid", OUT / "pid_c", model_params=params, limits=limits,
                                gains=tuned.gains)
print(code.summary())
