"""Usability traps of the command line found by a new-user trial: repeated list options,
output options without their parent, ignored columns, message wording."""

from __future__ import annotations

import pytest

from sma_casadi.cli import build_parser


def parse(*argv):
    return build_parser(argv[0]).parse_args([str(a) for a in argv])


@pytest.mark.parametrize("argv", [
    ("--validate", "B.csv", "--validate", "C.csv"),
    ("--validate", "B.csv", "C.csv"),
])
def test_fit_validate_repeated_or_listed_keeps_every_log(argv):
    args = parse("fit", "A.csv", "--estimate", "h0", "--out", "f.json", *argv)
    assert args.validate == ["B.csv", "C.csv"]
    assert args.logs == ["A.csv"]


@pytest.mark.parametrize("option", ["--estimate", "--channels", "--offsets", "--profile"])
def test_fit_name_list_options_repeated_keep_every_name(option):
    from identification.inputs import parse_names

    extra = [] if option == "--estimate" else ["--estimate", "h0"]
    args = parse("fit", "A.csv", "--out", "f.json", *extra, option, "h0,h2", option, "mu_plus")
    assert parse_names(getattr(args, option[2:])) == ["h0", "h2", "mu_plus"]


def test_simulate_steps_repeated_joins_the_breakpoints():
    args = parse("simulate", "--steps", "0:0,1:5", "--steps", "6:0", "--duration", "8",
                 "--out", "s.csv")
    from sma_casadi.cli.simulate import _profile

    time, voltage, _ = _profile(args, 0.01)
    assert voltage[time.searchsorted(3.0)] == 5.0 and voltage[-1] == 0.0
