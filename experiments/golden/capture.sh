#!/usr/bin/env bash
# Usage: capture.sh REPO_DIR OUT_DIR — runs a fixed set of CLI commands (every subcommand:
# simulate, two fits, estimate, two tunes, bench pid/cascade/nmpc, a tuned bench, nmpc and
# cascade codegen), outputs to OUT_DIR. The regression check of a refactor:
#   experiments/golden/capture.sh . /tmp/before   # on the old code
#   experiments/golden/capture.sh . /tmp/after    # on the new code
#   python experiments/golden/compare.py /tmp/before /tmp/after   # prints "identical"
# Uses $PYTHON (default REPO_DIR/.venv/bin/python) with PYTHONPATH=REPO_DIR, so a
# checkout without its own venv (a git worktree) can be captured with another venv.
set -u
REPO=$(cd "$1" && pwd); OUT=$(mkdir -p "$2" && cd "$2" && pwd)
PY="${PYTHON:-$REPO/.venv/bin/python}"
export PYTHONPATH="$REPO"
S() { (cd "$REPO" && "$PY" -c "import sys; from sma_casadi.cli import main; sys.exit(main())" "$@"); }
cd "$OUT"
"$PY" "$REPO/experiments/synthetic_logs.py" --out-dir "$OUT/logs" --duration 10 > /dev/null
S simulate --steps 0:0,1:5,6:0 --duration 8 --out "$OUT/sim.csv" > "$OUT/sim.txt" 2>&1
S fit "$OUT"/logs/*.csv --estimate h0,h2,mu_plus --out "$OUT/fit.json" --quiet > "$OUT/fit.txt" 2>&1
"$PY" "$REPO/experiments/synthetic_logs.py" --out-dir "$OUT/logs_i" --duration 10 --kinds steps --channels current_A,position_mm > /dev/null
S estimate "$OUT/logs_i/steps.csv" --out "$OUT/est.csv" > "$OUT/est.txt" 2>&1 || true
"$PY" "$REPO/experiments/synthetic_logs.py" --out-dir "$OUT/logs_pwm" --duration 10 --kinds steps,prbs --channels position_mm --offset position_mm=0.3 --supply 10 > /dev/null
S fit "$OUT"/logs_pwm/*.csv --estimate h0,mu_plus,sigma_plus --offsets position_mm --starts 2 --out "$OUT/fit_pwm.json" --quiet > "$OUT/fit_pwm.txt" 2>&1
S tune --controller pid --reference sine:0.2 --duration 10 --out "$OUT/gains_pid.json" > "$OUT/tune.txt" 2>&1
S tune --controller cascade --reference sine:0.2 --duration 10 --out "$OUT/gains_cascade.json" >> "$OUT/tune.txt" 2>&1
S bench --controllers pid,cascade,nmpc --freqs 0.05,0.5 --duration 20 --out "$OUT/bench.json" --trajectories "$OUT/traj" > "$OUT/bench.txt" 2>&1
S bench --controllers cascade --gains "$OUT/gains_cascade.json" --freqs 0.2 --duration 10 --out "$OUT/bench_tuned.json" > "$OUT/bench_tuned.txt" 2>&1
S codegen --controller nmpc --out "$OUT/cg_nmpc" > "$OUT/cg.txt" 2>&1
S codegen --controller cascade --out "$OUT/cg_cascade" >> "$OUT/cg.txt" 2>&1
echo done
