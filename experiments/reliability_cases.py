"""Issue 13's reproductions against the real command line: the case table of docs/reliability.md.

Each case starts ``python -m sma_casadi.cli`` in a fresh directory (with earlier
outputs in place where the case is about them), and checks the contract: the
expected exit status, no traceback, one ``error:`` line (exit 2), every earlier
output byte for byte as it was, no temporary left behind, and no NaN/inf in a
written output. ``--out`` writes the results as JSON, ``--doc`` rewrites the table
between ``<!-- cases:begin -->`` and ``<!-- cases:end -->`` of a Markdown file.

Usage: ``python experiments/reliability_cases.py --out out/reliability_cases.json
--doc docs/reliability.md``.
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sma_casadi.data import write_csv, write_json  # noqa: E402

OLD = "OLD\n"
BEGIN, END = "<!-- cases:begin -->", "<!-- cases:end -->"
LONG = "s" * 251 + ".png"     # 255 characters: legal
TOO_LONG = "s" * 256 + ".png"  # refused by the file system when the output set commits


@dataclass
class Case:
    """One reproduction: the command, what is in the directory first, what must happen."""

    issue: str
    argv: list
    expect: int = 2
    old: tuple = ()              # files that exist (content OLD) and must stay as they were
    words: str = ""              # must appear in stderr
    setup: object = None         # callable(directory) run before
    signal_after: object = None  # (signal, "compile" | seconds): interrupt the run
    needs: str = ""              # "mount" (a small tmpfs, root on Linux)
    note: str = ""
    result: dict = field(default_factory=dict)


def good_log(path: Path) -> None:
    """A valid 2 s log: voltage step, current and temperature."""
    t = np.arange(0, 2.0, 0.01)
    write_csv(path, {"time_s": t, "voltage_V": np.where(t > 0.5, 5.0, 0.0),
                     "current_A": np.where(t > 0.5, 0.2, 0.0),
                     "temperature_C": np.full_like(t, 26.0)})


def _write(name, text):
    return lambda d: (d / name).write_text(text)


def _fit_without_value(d):
    write_json(d / "FIT.json", {"status": "converged", "parameters": {
        "h0": {"value": 40.0, "std": 0.1}, "h2": {"std": 1e-6}}})


def _gap(seconds):
    return lambda d: write_csv(d / "gap.csv", {"time_s": [0, 1, 2, 3, 3 + seconds],
                                               "voltage_V": [0, 1, 1, 1, 0]})


def _pid_gains(d):
    write_json(d / "pid_gains.json", {"controller": "pid",
                                      "gains": {"kp": 1.0, "ki": 0.1, "kd": 0.0}})


STEP = ["--steps", "0:0,1:5", "--duration", "2"]

CASES = [
    # 1. an output that is an input
    Case("1", ["simulate", "--input", "log.csv", "--out", "log.csv"], words="is also an input"),
    Case("1", ["estimate", "log.csv", "--out", "log.csv"], words="is also an input"),
    Case("1", ["fit", "log.csv", "--estimate", "h0", "--out", "log.csv"],
         words="is also an input"),
    # 2. a failed plot must not delete the earlier output
    Case("2", ["simulate", *STEP, "--out", "sim.csv", "--plot", TOO_LONG], old=("sim.csv",),
         words=f"{TOO_LONG}: File name too long",
         note="the plot fails when the set commits"),
    # 3. outputs as a set
    Case("3", ["fit", "log.csv", "--estimate", "h0", "--out", "fit.json", "--params-out",
               "p.toml", "--plot", TOO_LONG, "--quiet"], old=("fit.json", "p.toml")),
    Case("3", ["estimate", "log.csv", "--out", "EST.csv", "--plot", TOO_LONG], old=("EST.csv",)),
    Case("3", ["bench", "--controllers", "pid", "--freqs", "0.5", "--duration", "2", "--out",
               "b.json", "--trajectories", "traj", "--plot-dir", "notadir"], old=("b.json",),
         setup=_write("notadir", OLD), words="not a directory"),
    Case("3", ["tune", "--controller", "pid", "--duration", "4", "--max-iter", "2", "--plot",
               "g.png", "--out", TOO_LONG], old=("g.png",)),
    Case("3", ["codegen", "--controller", "cascade", "--out", "{full}/cg"], needs="mount",
         words="No space left on device", note="a 12 KiB tmpfs"),
    Case("3", ["bench", "--controllers", "pid", "--freqs", "0.2", "--duration", "3000", "--out",
               "b.json", "--trajectories", "traj"], expect=143, old=("b.json",),
         signal_after=(signal.SIGTERM, 1.5), words="terminated",
         note="SIGTERM 1.5 s into the run"),
    # 4. Ctrl-C during the C compilation and during a run
    Case("4", ["fit", "log.csv", "--estimate", "h0,h2", "--out", "fit.json", "--quiet"],
         expect=130, old=("fit.json",), signal_after=(signal.SIGINT, "compile"),
         words="interrupted", note="SIGINT to the process group while gcc runs"),
    Case("4", ["bench", "--controllers", "nmpc", "--out", "b.json"], expect=130,
         old=("b.json",), signal_after=(signal.SIGINT, 3.0), words="interrupted",
         note="SIGINT to the process group 3 s into the run"),
    # 5. work beyond a sane bound, and tracebacks
    Case("5", ["simulate", "--steps", "0:5", "--duration", "1e9", "--out", "s.csv"],
         words="SMA_CASADI_MAX_SAMPLES"),
    Case("5", ["simulate", "--steps", "0:5", "--duration", "inf", "--out", "s.csv"],
         words="--duration"),
    Case("5", ["simulate", "--steps", "0:5", "--duration", "1", "--dt", "1e-10", "--out",
               "s.csv"], words="--dt"),
    Case("5", ["simulate", "--input", "gap.csv", "--out", "s.csv"], setup=_gap(1e7),
         words="SMA_CASADI_MAX_SAMPLES", note="5 rows, one 1e7 s gap"),
    Case("5", ["simulate", "--input", "gap.csv", "--out", "s.csv"], setup=_gap(1e5),
         words="SMA_CASADI_MAX_SAMPLES", note="5 rows, one 1e5 s gap"),
    Case("5", ["bench", "--freqs", "1000", "--out", "b.json"], words="Nyquist"),
    Case("5", ["bench", "--freqs", "1e-9", "--out", "b.json"], words="--freqs"),
    Case("5", ["bench", "--duration", "inf", "--out", "b.json"], words="--duration"),
    Case("5", ["bench", "--sample-time", "100", "--out", "b.json"], words="--sample-time"),
    Case("5", ["bench", "--sample-time", "1e-9", "--out", "b.json"], words="--sample-time"),
    Case("5", ["tune", "--controller", "pid", "--duration", "1e9", "--out", "g.json"],
         words="--duration"),
    Case("5", ["simulate", *STEP, "--params", "FIT.json", "--out", "s.csv"],
         setup=_fit_without_value, words='FIT.json: parameter h2 has no "value"'),
    # 6. non-finite or unphysical results
    Case("6", ["simulate", "--input", "big.csv", "--out", "s.csv"],
         setup=_write("big.csv", "time_s,voltage_V\n0,0\n0.1,1e6\n0.2,1e6\n"), words="big.csv"),
    Case("6", ["simulate", "--input", "log.csv", "--supply", "nan", "--out", "s.csv"],
         words="--supply"),
    Case("6", ["fit", "log.csv", "--estimate", "h0", "--supply", "inf", "--out", "f.json"],
         words="--supply"),
    Case("6", ["simulate", "--input", "duty.csv", "--out", "s.csv"],
         setup=_write("duty.csv", "# supply_V: inf\ntime_s,duty\n0,0\n0.1,0.5\n"),
         words="supply_V comment 'inf'"),
    Case("6", ["estimate", "log.csv", "--initial-temperature", "nan", "--out", "e.csv"],
         words="--initial-temperature"),
    Case("6", ["simulate", *STEP, "--set", "ambient_temperature=-300", "--out", "s.csv"],
         words="absolute zero"),
    Case("6", ["simulate", "--steps", "0:0,1:800", "--duration", "60", "--out", "s.csv"],
         words="within ±250 V"),
    Case("6", ["simulate", "--steps", "0:0,1:199", "--duration", "60", "--out", "s.csv"],
         words="at most 198.6 V", note="the wire's own bound: steady state above 1300 °C"),
    Case("6", ["simulate", "--steps", "0:0,1:150", "--duration", "3", "--out", "s.csv"],
         expect=0, note="150 V: the step shortens; the written T is finite and rises"),
    Case("6", ["bench", "--vmax", "inf", "--out", "b.json"], words="--vmax"),
    # 7. minor
    Case("7", ["bench", "--controllers", "cascade", "--gains", "pid_gains.json", "--out",
               "b.json"], setup=_pid_gains, words="no controller"),
    Case("7", ["simulate", "--input", "rig.csv", "--out", "s.csv"], expect=0,
         setup=_write("rig.csv", "time_s,voltage_V,extra\n0,0,a\n0.1,1,b\n"),
         words="ignored column(s) extra"),
    Case("7", ["simulate", *STEP, "--out", "{full}/sim.csv"], needs="mount",
         words="cannot write", note="a 12 KiB tmpfs: the message names the file"),
    Case("7", ["simulate", *STEP, "--params", "nan.toml", "--out", "s.csv"],
         setup=_write("nan.toml", "h0 = nan\n"), words="nan.toml: parameter h0 must be finite"),
    Case("7", ["simulate", "--steps", "0:5", "--duration", "nan", "--out", "s.csv"],
         words="--duration"),
    Case("7", ["simulate", *STEP, "--out", LONG.replace(".png", ".csv")], expect=0,
         note="a legal 255-character name"),
    Case("7", ["simulate", *STEP, "--out", "x", "--plot", "x"], old=("x",),
         words="also given as --out"),
    Case("7", ["simulate", "--preset", "", *STEP, "--out", "s.csv"], words="--preset"),
    Case("7", ["simulate", *STEP, "--out", "/dev/null"], words="not a regular file"),
    Case("7", ["fit", "log.csv", "--estimate", "h0", "--supply", "nan", "--out", "f.json"],
         words="--supply"),
]


def snapshot(directory: Path) -> dict:
    """Every file under ``directory`` with its bytes."""
    return {str(p.relative_to(directory)): p.read_bytes()
            for p in sorted(directory.rglob("*")) if p.is_file()}


def _mount(path: Path) -> bool:
    path.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=12k", "tmpfs", str(path)],
                          capture_output=True)
    return done.returncode == 0


def _interrupt(proc, how, directory: Path, jit: Path):
    signum, when = how
    if when == "compile":
        deadline = time.monotonic() + 120
        while not list(jit.glob("*.c")) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.1)
    else:
        proc.stdout.readline()   # the command has started (its first line), then wait
        time.sleep(when)
    if proc.poll() is None:
        os.killpg(proc.pid, signum)   # what Ctrl-C at a terminal does: the whole group


def _non_finite(path: Path, data: bytes) -> bool:
    if path.suffix == ".json":
        return any(word in data.decode() for word in ("NaN", "Infinity"))
    if path.suffix == ".csv":
        text = "\n".join(line for line in data.decode().splitlines() if not line.startswith("#"))
        return bool(re.search(r"(?:^|,)\s*[-+]?(?:inf|nan)\s*(?=,|$)", text, re.I | re.M))
    return False


def run_case(case: Case, scratch: Path) -> dict:
    """Run one case in its own directory; returns what happened and the verdict."""
    directory = Path(tempfile.mkdtemp(dir=scratch))
    full = directory / "full"
    if case.needs == "mount" and not _mount(full):
        return {"verdict": "skipped", "why": "needs root to mount a small tmpfs"}
    good_log(directory / "log.csv")
    for name in case.old:
        (directory / name).write_text(OLD)
    if case.setup:
        case.setup(directory)
    argv = [a.replace("{full}", str(full)) for a in map(str, case.argv)]
    before = snapshot(directory)
    env = {**os.environ, "TMPDIR": str(directory), "PYTHONPATH": os.pathsep.join(
        [str(ROOT), os.environ.get("PYTHONPATH", "")])}
    start = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "sma_casadi.cli", *argv], cwd=directory,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True)
    if case.signal_after:
        _interrupt(proc, case.signal_after, directory, directory / f"sma_casadi_jit_{os.getuid()}")
    out, err = proc.communicate(timeout=600)
    seconds = time.monotonic() - start
    after = snapshot(directory)
    if full.is_dir() and case.needs == "mount":
        after.update({f"full/{k}": v for k, v in snapshot(full).items()})
        subprocess.run(["umount", str(full)], capture_output=True)
    lines = [line for line in err.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("error:")]
    changed = [name for name in case.old if after.get(name) != before.get(name)]
    hidden = [name for name in after if any(part.startswith(".") for part in Path(name).parts)
              and not name.startswith("sma_casadi_jit_")]
    non_finite = [name for name, data in after.items()
                  if before.get(name) != data and _non_finite(Path(name), data)]
    problems = []
    if proc.returncode != case.expect:
        problems.append(f"exit {proc.returncode}, expected {case.expect}")
    if "Traceback" in err:
        problems.append("traceback")
    if case.expect == 2 and len(errors) != 1:
        problems.append(f"{len(errors)} error lines")
    if case.expect != 0 and any(after.get(k) != v for k, v in before.items()):
        problems.append("an earlier file changed")
    if changed:
        problems.append("earlier output changed: " + ", ".join(changed))
    if hidden:
        problems.append("temporaries left: " + ", ".join(hidden))
    if non_finite:
        problems.append("non-finite output: " + ", ".join(non_finite))
    if case.expect != 0 and proc.returncode != 0:
        # bench's JSON-lines checkpoint (OUT.jsonl) is kept on an interruption on
        # purpose, so that --resume can continue (docs/sweeps.md): not an output.
        interrupted = proc.returncode in (129, 130, 143)
        new = [k for k in after if k not in before and not k.startswith("sma_casadi_jit_")
               and not (interrupted and k.endswith(".json.jsonl"))]
        if new:
            problems.append("new files on failure: " + ", ".join(new))
    if case.words and case.words not in err:
        problems.append(f"stderr lacks {case.words!r}")
    last = (errors or lines or [out.strip().splitlines()[-1] if out.strip() else ""])[-1]
    return {"status": proc.returncode, "message": last.replace(str(directory) + "/", ""),
            "seconds": round(seconds, 2), "verdict": "ok" if not problems else "FAIL",
            "problems": problems}


def _shown(argv) -> str:
    text = " ".join(map(str, argv)).replace(TOO_LONG, "<256-char name>.png")
    text = text.replace(LONG.replace(".png", ".csv"), "<255-char name>.csv")
    return text.replace("{full}", "FULL")


def table(cases) -> str:
    """The Markdown case table."""
    rows = ["| issue item | input (`sma-casadi ...`) | exit | what it says | verdict |",
            "|---|---|---|---|---|"]
    for case in cases:
        r = case.result
        if r["verdict"] == "skipped":
            rows.append(f"| {case.issue} | `{_shown(case.argv)}` | – | skipped: {r['why']} | – |")
            continue
        message = r["message"].replace("|", "\\|").replace(TOO_LONG, "<256-char name>.png")
        message = message if len(message) <= 150 else message[:147] + "..."
        note = f" ({case.note})" if case.note else ""
        verdict = r["verdict"] if not r["problems"] else f"FAIL: {'; '.join(r['problems'])}"
        rows.append(f"| {case.issue} | `{_shown(case.argv)}`{note} | {r['status']} | "
                    f"{message} | {verdict} |")
    return "\n".join(rows)


def main(argv=None) -> int:
    """Run every case; print the table; optionally write JSON and the doc's table.

    Parameters
    ----------
    argv : list of str, optional

    Returns
    -------
    int
        0 when every case that ran keeps the contract, else 1.
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", help="results as JSON")
    parser.add_argument("--doc", help="Markdown file whose case table to rewrite")
    args = parser.parse_args(argv)
    start = time.monotonic()
    with tempfile.TemporaryDirectory() as scratch:
        for case in CASES:
            case.result = run_case(case, Path(scratch))
            print(f"{case.result['verdict']:>7}  {_shown(case.argv)[:90]}", flush=True)
    text = table(CASES)
    failed = sum(c.result["verdict"] == "FAIL" for c in CASES)
    skipped = sum(c.result["verdict"] == "skipped" for c in CASES)
    summary = (f"{len(CASES)} cases, {len(CASES) - failed - skipped} keep the contract, "
               f"{failed} fail, {skipped} skipped; {time.monotonic() - start:.0f} s")
    print(text + "\n\n" + summary)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        write_json(args.out, {"summary": summary, "cases": [
            {"issue": c.issue, "argv": _shown(c.argv), "expected": c.expect, "note": c.note,
             **c.result} for c in CASES]})
    if args.doc:
        doc = Path(args.doc)
        head, rest = doc.read_text(encoding="utf-8").split(BEGIN, 1)
        _, tail = rest.split(END, 1)
        doc.write_text(f"{head}{BEGIN}\n{text}\n\n{summary}.\n{END}{tail}", encoding="utf-8")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
