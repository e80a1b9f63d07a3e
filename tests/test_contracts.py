"""docs/contracts.md stays true: every key a command writes is documented there, and
every key the page calls required is written.

The page has one key table per file format, each after a marker line
``<!-- contract: NAME -->`` (optionally ``... include OTHER:PREFIX as PREFIX``, which
reuses another table's keys under a new prefix). A table's first column is the key
path in backticks (``rows[].solve_time_ms.median``: ``[]`` collapses list items,
``<parameter>`` and the other placeholders of :data:`PLACEHOLDERS` stand for a
family of keys), its fourth column says whether it is required (``yes``: present in
every object it belongs to). The commands below run in-process on small inputs and
their outputs are checked against those tables: a writer that adds a key without
documenting it fails here.
"""

from __future__ import annotations

import contextlib
import csv
import importlib.util
import io
import json
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from sma_casadi.cli import main
from sma_casadi.data import MEASUREMENT_COLUMNS
from sma_casadi.hysteresis import major_curves
from sma_casadi.parameters import Parameters

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "contracts.md"

#: What each placeholder of a key path may stand for.
PLACEHOLDERS = {
    "parameter": lambda s: s in Parameters.names(),
    "channel": lambda s: s in MEASUREMENT_COLUMNS,
    "signal": lambda s: s in ("strain", "position_mm"),
    "log": lambda s: bool(s),
    "loop": lambda s: bool(s),
}

_MARKER = re.compile(r"<!--\s*contract:\s*(\w+)(?:\s+include\s+(\w+):(\S*)\s+as\s+(\S*))?\s*-->")


# ------------------------------------------------------------------ the page's tables
def split_path(path: str) -> tuple:
    """``"rows[].solve_time_ms.median"`` → ``("rows", "[]", "solve_time_ms", "median")``."""
    out = []
    for part in path.split(".") if path else []:
        brackets = 0
        while part.endswith("[]"):
            part, brackets = part[:-2], brackets + 1
        if part:
            out.append(part)
        out += ["[]"] * brackets
    return tuple(out)


def parse_page(text: str) -> dict:
    """``{contract: {path tuple: required}}`` from the marked tables of the page."""
    lines = text.splitlines()
    tables, includes = {}, []
    for i, line in enumerate(lines):
        found = _MARKER.search(line)
        if not found:
            continue
        name = found.group(1)
        assert name not in tables, f"contract {name} has two tables"
        if found.group(2):
            includes.append((name, found.group(2), found.group(3), found.group(4)))
        j = i + 1
        while j < len(lines) and not lines[j].startswith("|"):
            j += 1
        rows = []
        while j < len(lines) and lines[j].startswith("|"):
            rows.append(lines[j])
            j += 1
        assert len(rows) > 2, f"contract {name}: no table after its marker"
        entries = {}
        for row in rows[2:]:
            cells = [c.strip() for c in row.strip().strip("|").split("|")]
            assert len(cells) >= 5, f"contract {name}: row {row!r} needs 5 columns"
            key = re.fullmatch(r"`([^`]+)`", cells[0])
            assert key, f"contract {name}: first cell of {row!r} is not a `key`"
            required = cells[3].lower()
            assert required in ("yes", "no"), f"contract {name}: required {cells[3]!r}"
            assert cells[1] and cells[4], f"contract {name}: {row!r} lacks a type or meaning"
            path = split_path(key.group(1))
            assert path not in entries, f"contract {name}: {key.group(1)} listed twice"
            entries[path] = required == "yes"
        tables[name] = entries
    for name, other, source, target in includes:
        source, target = split_path(source), split_path(target)
        for path, required in tables[other].items():
            if path[:len(source)] == source and len(path) > len(source):
                tables[name].setdefault(target + path[len(source):], required)
    return tables


@pytest.fixture(scope="module")
def contracts() -> dict:
    return parse_page(PAGE.read_text(encoding="utf-8"))


def _segment_matches(pattern: str, key: str) -> bool:
    """A key against one segment of a documented path (placeholders checked)."""
    parts = re.split(r"(<\w+>)", pattern)
    names = [p[1:-1] for p in parts[1::2]]
    if not names:
        return pattern == key
    found = re.fullmatch("".join("(.+?)" if k % 2 else re.escape(p)
                                 for k, p in enumerate(parts)), key)
    return bool(found) and all(PLACEHOLDERS[n](v)
                               for n, v in zip(names, found.groups(), strict=True))


def path_matches(pattern: tuple, path: tuple) -> bool:
    return len(pattern) == len(path) and all(
        _segment_matches(p, k) for p, k in zip(pattern, path, strict=True))


# ------------------------------------------------------------------ what a file holds
def nodes(document, path=()):
    """Every ``(path, value)`` of a JSON document; list items under ``"[]"``."""
    yield path, document
    if isinstance(document, dict):
        for key, value in document.items():
            yield from nodes(value, path + (str(key),))
    elif isinstance(document, list):
        for value in document:
            yield from nodes(value, path + ("[]",))


def check(document, contract: dict, what: str) -> list[str]:
    """Problems of one document against one contract: undocumented keys, missing ones."""
    problems = []
    all_nodes = list(nodes(document))
    seen = {p for p, _ in all_nodes if p and p[-1] != "[]"}
    for path in sorted(seen):
        if not any(path_matches(pattern, path) for pattern in contract):
            problems.append(f"{what}: {dotted(path)} is not documented")
    for pattern, required in contract.items():
        if not required or re.search(r"<\w+>", pattern[-1]):
            continue
        for path, value in all_nodes:
            if isinstance(value, dict) and path_matches(pattern[:-1], path) \
                    and pattern[-1] not in value:
                problems.append(f"{what}: required {dotted(pattern)} missing at "
                                f"{dotted(path) or 'the top'}")
    return problems


def csv_header(path: Path) -> dict:
    """A CSV's column names as a document (one key per column)."""
    with open(path, newline="", encoding="utf-8") as stream:
        rows = [r for r in csv.reader(stream) if r and not r[0].startswith("#")]
    return dict.fromkeys(rows[0])


def json_lines(path: Path) -> list:
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines()
            if line.strip()]


# ------------------------------------------------------------------ the commands
PLUGIN = '''
import math


class FirstOrderWire:
    def __init__(self, sample_time):
        self.decay = math.exp(-sample_time / 2.0)

    def reset(self):
        self.temperature = 26.0
        return self.measure()

    def step(self, voltage_V):
        target = 26.0 + voltage_V ** 2
        self.temperature = target + (self.temperature - target) * self.decay
        return self.measure()

    def measure(self):
        fraction = 1 / (1 + math.exp(-(self.temperature - 70.0) / 5.0))
        return {"position_mm": 8.0 * fraction, "temperature_C": self.temperature}


def make(sample_time):
    return FirstOrderWire(sample_time)
'''


def dotted(path: tuple) -> str:
    """``("rows", "[]", "x")`` → ``"rows[].x"``."""
    return ".".join(path).replace(".[]", "[]")


def run(*argv) -> None:
    """Run the command line in this process; its output is kept for a failure's message."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main([str(a) for a in argv])
    assert status == 0, (argv, out.getvalue()[-2000:], err.getvalue()[-2000:])


def write_loop(path: Path, stress_mpa: float, seed: int) -> Path:
    """A quasi-static loop file: heated 0 → 160 °C and cooled back, strain = 0.04 ξ."""
    rng = np.random.default_rng(seed)
    up = np.linspace(0, 160, 60)
    temperature = np.concatenate([up, up[::-1][1:]])
    heating = np.arange(len(temperature)) < len(up)
    shift = stress_mpa / 6.5
    xi_heat, xi_cool = major_curves(temperature, 78.9 + shift, 11.2, 34.0 + shift, 5.8)
    xi = np.where(heating, np.asarray(xi_heat, float).ravel(), np.asarray(xi_cool, float).ravel())
    strain = 0.04 * xi + 0.001 + 2e-5 * rng.standard_normal(len(xi))
    path.write_text("temperature_C,strain,stress_MPa\n" + "".join(
        f"{t:.4f},{s:.8g},{stress_mpa:g}\n" for t, s in zip(temperature, strain, strict=True)))
    return path


def full_benchmark_module():
    spec = importlib.util.spec_from_file_location(
        "full_benchmark", ROOT / "experiments" / "full_benchmark.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> dict:
    from identification.synthetic import write_synthetic_logs
    from sma_casadi.parameters import preset

    d = tmp_path_factory.mktemp("logs")
    fitted = write_synthetic_logs(preset("paper"), d / "fit", kinds=("steps", "prbs"),
                                  duration=8.0, offsets={"position_mm": 0.2})
    held = write_synthetic_logs(preset("paper"), d / "held", kinds=("staircase",), seed=5,
                                duration=8.0,
                                channels=("temperature_C", "position_mm", "current_A"))
    return {"fit": fitted, "held": held[0]}


@pytest.fixture(scope="module")
def outputs(tmp_path_factory, logs) -> list:
    """``[(contract, document, label)]`` of the fast commands' outputs."""
    d = tmp_path_factory.mktemp("outputs")
    out = []

    def add(contract, document, label):
        out.append((contract, document, label))

    # bench: the model plant, with trajectories and a kept checkpoint
    bench = ("bench", "--controllers", "pid", "--freqs", "0.5", "--duration", "2",
             "--jobs", "1", "--quiet")
    run(*bench, "--out", d / "b.json", "--trajectories", d / "traj",
        "--checkpoint", d / "b.jsonl")
    add("bench", json.loads((d / "b.json").read_text()), "bench")
    for path in sorted((d / "traj").glob("*.csv")):
        add("trajectory", csv_header(path), f"bench --trajectories {path.name}")
    for line in json_lines(d / "b.jsonl"):
        add("checkpoint", line, "bench --checkpoint")
    # --plant-params, --plant plug-in, --monte-carlo
    (d / "plant.toml").write_text("h0 = 60.0\nmu_plus = 80.0\n")
    run(*bench, "--plant-params", d / "plant.toml", "--out", d / "bp.json")
    add("bench", json.loads((d / "bp.json").read_text()), "bench --plant-params")
    (d / "rig.py").write_text(PLUGIN)
    run(*bench, "--plant", f"{d / 'rig.py'}:make", "--out", d / "bq.json")
    add("bench", json.loads((d / "bq.json").read_text()), "bench --plant")
    run(*bench, "--monte-carlo", "2", "--spread", "h0=5%", "--out", d / "bm.json")
    add("bench", json.loads((d / "bm.json").read_text()), "bench --monte-carlo")
    # fit: offsets, two starts, estimated T0, validation, profile, parameter file
    run("fit", *logs["fit"], "--estimate", "h0,mu_plus", "--offsets", "position_mm",
        "--starts", "2", "--fit-initial-temperature", "--validate", logs["held"],
        "--profile", "h0", "--out", d / "fit.json", "--params-out", d / "fit.toml", "--quiet")
    add("fit", json.loads((d / "fit.json").read_text()), "fit")
    add("params_out", tomllib.loads((d / "fit.toml").read_text()), "fit --params-out")
    # fit --each
    run("fit", *logs["fit"], "--each", "--estimate", "h0", "--jobs", "1",
        "--out", d / "each.json", "--quiet")
    add("fit_each", json.loads((d / "each.json").read_text()), "fit --each")
    add("fit_each_csv", csv_header(d / "each.csv"), "fit --each table")
    # quasi-static loops
    loops = [write_loop(d / f"loop_{s}MPa.csv", s, k) for k, s in enumerate((50, 150))]
    run("fit", *loops, "--preset", "flexinol_381um", "--estimate",
        "mu_plus,sigma_plus,mu_minus,sigma_minus,clausius_clapeyron", "--out", d / "loops.json",
        "--params-out", d / "curves.toml")
    add("fit_loops", json.loads((d / "loops.json").read_text()), "fit LOOP.csv")
    add("params_out", tomllib.loads((d / "curves.toml").read_text()), "fit LOOP.csv --params-out")
    # tune
    for kind in ("pid", "cascade"):
        run("tune", "--controller", kind, "--duration", "4", "--quiet",
            "--out", d / f"gains_{kind}.json")
        add("gains", json.loads((d / f"gains_{kind}.json").read_text()), f"tune {kind}")
    # simulate, estimate
    run("simulate", "--steps", "0:0,1:5,6:0", "--duration", "3", "--out", d / "sim.csv")
    add("simulate_csv", csv_header(d / "sim.csv"), "simulate")
    run("simulate", "--input", logs["held"], "--compare", "--baseline-offset",
        "--out-compare", d / "cmp.json", "--out", d / "replay.csv")
    add("simulate_csv", csv_header(d / "replay.csv"), "simulate --input")
    add("simulate_compare", json.loads((d / "cmp.json").read_text()), "simulate --out-compare")
    run("estimate", logs["held"], "--out", d / "est.csv")
    add("estimate_csv", csv_header(d / "est.csv"), "estimate")
    # the full benchmark script (PID only: no oracle), and its --merge
    fb = full_benchmark_module()
    assert fb.main(["--presets", "paper", "--freqs", "0.5", "--duration", "2", "--controllers",
                    "pid", "--no-mismatch", "--jobs", "1", "--quiet", "--gains-dir", str(d),
                    "--out-dir", str(d / "fb")]) == 0
    add("full_benchmark", json.loads((d / "fb" / "full_benchmark.json").read_text()),
        "full_benchmark.py")
    for line in json_lines(d / "fb" / "full_benchmark.jsonl"):
        add("checkpoint", line, "full_benchmark.jsonl")
    assert fb.main(["--merge", str(d / "fb"), "--out-dir", str(d / "merged")]) == 0
    add("full_benchmark", json.loads((d / "merged" / "full_benchmark.json").read_text()),
        "full_benchmark.py --merge")
    return out


# ------------------------------------------------------------------ the tests
def test_every_key_written_is_documented_and_every_required_key_written(contracts, outputs):
    problems = []
    for contract, document, label in outputs:
        problems += check(document, contracts[contract], label)
    assert not problems, "\n".join(problems)


def test_every_table_of_the_page_is_checked_against_a_real_output(contracts, outputs):
    assert {c for c, _, _ in outputs} == set(contracts)


def test_the_checker_catches_an_undocumented_and_a_missing_key(contracts, outputs):
    """The check above could fail: a writer's new key, or a required key it drops."""
    bench = next(doc for c, doc, _ in outputs if c == "bench")
    extra = json.loads(json.dumps(bench))
    extra["rows"][0]["new_metric_mm"] = 1.0
    extra["settings"]["new_setting"] = 2
    problems = check(extra, contracts["bench"], "bench")
    assert any("rows[].new_metric_mm is not documented" in p for p in problems), problems
    assert any("settings.new_setting is not documented" in p for p in problems), problems
    dropped = json.loads(json.dumps(bench))
    del dropped["rows"][0]["rmse_mm"]
    problems = check(dropped, contracts["bench"], "bench")
    assert problems == ["bench: required rows[].rmse_mm missing at rows[]"], problems
    fit = next(doc for c, doc, _ in outputs if c == "fit")
    fit = json.loads(json.dumps(fit))
    fit["parameters"]["not_a_parameter"] = fit["parameters"]["h0"]
    assert any("parameters.not_a_parameter" in p
               for p in check(fit, contracts["fit"], "fit")), "placeholders must be checked"


def test_key_paths_and_placeholders_parse():
    assert split_path("rows[].solve_time_ms.median") == ("rows", "[]", "solve_time_ms",
                                                         "median")
    assert split_path("correlation.matrix[][]") == ("correlation", "matrix", "[]", "[]")
    assert path_matches(split_path("parameters.<parameter>.std"), ("parameters", "h0", "std"))
    assert not path_matches(split_path("parameters.<parameter>.std"),
                            ("parameters", "h9", "std"))
    assert _segment_matches("<parameter>_std_robust", "mu_plus_std_robust")
    assert not _segment_matches("<parameter>_std", "mu_plus_std_robust")
    assert _segment_matches("rmse_<channel>", "rmse_position_mm")


@pytest.mark.slow
def test_oracle_rows_are_documented(contracts, tmp_path):
    """The oracle's fields (model plant; a plug-in plant, whose row carries a ``note``)."""
    bench = ("bench", "--controllers", "pid,oracle", "--freqs", "2", "--duration", "0.5",
             "--jobs", "1", "--quiet")
    run(*bench, "--out", tmp_path / "b.json", "--checkpoint", tmp_path / "b.jsonl")
    (tmp_path / "rig.py").write_text(PLUGIN)
    run(*bench, "--plant", f"{tmp_path / 'rig.py'}:make", "--out", tmp_path / "p.json")
    problems = []
    for name in ("b.json", "p.json"):
        document = json.loads((tmp_path / name).read_text())
        assert "oracle_status" in document["rows"][-1]
        problems += check(document, contracts["bench"], name)
    assert "note" in json.loads((tmp_path / "p.json").read_text())["rows"][-1]
    lines = json_lines(tmp_path / "b.jsonl")
    assert any("voltage" in line["result"] for line in lines)   # the oracle's guess
    for line in lines:
        problems += check(line, contracts["checkpoint"], "b.jsonl")
    assert not problems, "\n".join(problems)
