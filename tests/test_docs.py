"""Every public function and class has a numpydoc docstring documenting every argument.

In the style of python-control's ``test_docstrings``: for each public module-level
function, each public class (its constructor arguments) and each public method
defined in the class, every argument other than ``self``/``cls`` must appear in
the docstring's ``Parameters`` section (for classes, ``Attributes`` also counts:
that is where result dataclasses document their fields).

The test covers the core modules below. ``python tests/test_docs.py`` prints the
gaps in every existing module of ``sma_casadi``, ``identification`` and ``mpc``.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import re
import sys

import pytest

CHECKED_MODULES = [
    "sma_casadi.parameters",
    "sma_casadi.hysteresis",
    "sma_casadi.model",
    "sma_casadi.data",
    "sma_casadi.simulator",
    "sma_casadi.graphics",
    "sma_casadi.errors",
    "sma_casadi.commands.simulate",
    "sma_casadi.commands.bench",
    "sma_casadi.controllers",
    "sma_casadi.closedloop",
    "sma_casadi.bench",
    "sma_casadi.cli",
    "sma_casadi.tuning_rules",
    "sma_casadi.reference",
    "sma_casadi.compile",
    "mpc.nmpc",
    "mpc.rti",
    "mpc.oracle",
    # identification (identification.cli moves to sma_casadi.cli.fit)
    "identification",
    "identification.settings",
    "identification.inputs",
    "identification.integration",
    "identification.problem",
    "identification.noise",
    "identification.multistart",
    "identification.lm",
    "identification.solution",
    "identification.single_shooting",
    "identification.multiple_shooting",
    "identification.uncertainty",
    "identification.result",
    "identification.fit",
    "identification.profile",
    "identification.validation",
    "identification.plots",
    "identification.synthetic",
]
PACKAGES = ["sma_casadi", "identification", "mpc"]

_SECTION = re.compile(r"^(\s*)(Parameters|Attributes|Other Parameters)\s*\n\1-{3,}\s*$", re.M)
_ANY_SECTION = re.compile(r"^\s*[A-Z][A-Za-z ]+\s*\n\s*-{3,}\s*$", re.M)


def documented_names(doc: str, sections=("Parameters", "Other Parameters")) -> set[str]:
    """Names listed in the given numpydoc sections (``a, b : type`` lines count both)."""
    doc = inspect.cleandoc(doc or "")
    names: set[str] = set()
    for match in _SECTION.finditer(doc):
        if match.group(2) not in sections:
            continue
        body = doc[match.end():]
        following = _ANY_SECTION.search(body)
        body = body[:following.start()] if following else body
        indent = len(match.group(1))
        for line in body.splitlines():
            if not line.strip() or len(line) - len(line.lstrip()) > indent:
                continue   # blank or a description line
            head = line.split(" : ")[0].strip().rstrip(":")
            names.update(n.strip().lstrip("*") for n in head.split(","))
    return names


def arguments(func) -> list[str]:
    try:
        signature = inspect.signature(func)
    except (TypeError, ValueError):
        return []
    return [name for name, p in signature.parameters.items() if name not in ("self", "cls")]


def _defined_here(obj, module) -> bool:
    return getattr(obj, "__module__", None) == module.__name__


def public_objects(module):
    names = getattr(module, "__all__", None)
    if names is None:
        names = [n for n in vars(module) if not n.startswith("_")]
    for name in names:
        obj = getattr(module, name, None)
        if (inspect.isfunction(obj) or inspect.isclass(obj)) and _defined_here(obj, module):
            yield name, obj
    # Subcommand modules: the protocol functions are public without __all__.
    for name in ("configure", "run"):
        obj = getattr(module, name, None)
        if inspect.isfunction(obj) and _defined_here(obj, module) and name not in names:
            yield name, obj


def gaps(module_name: str) -> list[str]:
    """One line per undocumented object or argument of a module."""
    module = importlib.import_module(module_name)
    problems = []

    def check(label, func, doc, sections=("Parameters", "Other Parameters")):
        args = arguments(func)
        if not (doc or "").strip():
            problems.append(f"{label}: no docstring")
            return
        missing = [a for a in args if a not in documented_names(doc, sections)]
        if missing:
            problems.append(f"{label}: undocumented argument(s) {', '.join(missing)}")

    for name, obj in public_objects(module):
        label = f"{module_name}.{name}"
        if inspect.isfunction(obj):
            check(label, obj, obj.__doc__)
            continue
        init = obj.__dict__.get("__init__")
        fields = getattr(obj, "__dataclass_fields__", None)
        if init is not None or fields:
            check(label, obj, obj.__doc__, ("Parameters", "Other Parameters", "Attributes"))
        elif not (obj.__doc__ or "").strip():
            problems.append(f"{label}: no docstring")
        for attr, member in vars(obj).items():
            if attr.startswith("_"):
                continue
            func = member.__func__ if isinstance(member, staticmethod | classmethod) else member
            if inspect.isfunction(func):
                check(f"{label}.{attr}", func, func.__doc__)
    return problems


def existing_modules() -> list[str]:
    found = []
    for package in PACKAGES:
        try:
            root = importlib.import_module(package)
        except ImportError:
            continue
        found.append(package)
        for info in pkgutil.walk_packages(root.__path__, f"{package}."):
            found.append(info.name)
    return found


def test_checker_finds_gaps():
    """The checker itself: a missing argument is reported, documented ones are not."""
    def documented(a, b, *args, c=1, **kwargs):
        """Do it.

        Parameters
        ----------
        a, b : float
            Two numbers.
        *args
            More.
        c : int, optional
            Count : of things.
        **kwargs
            Options.

        Returns
        -------
        x : float
        """

    def undocumented(a, b):
        """Do it.

        Parameters
        ----------
        a : float

        Returns
        -------
        b : float
        """

    assert set(arguments(documented)) <= documented_names(documented.__doc__)
    assert documented_names(undocumented.__doc__) == {"a"}


@pytest.mark.parametrize("module_name", CHECKED_MODULES)
def test_public_api_is_documented(module_name):
    problems = gaps(module_name)
    assert not problems, "\n".join(problems)


if __name__ == "__main__":
    total = 0
    for name in existing_modules():
        try:
            found = gaps(name)
        except Exception as err:   # a module that does not import is a gap too
            found = [f"{name}: import failed: {type(err).__name__}: {err}"]
        total += len(found)
        for line in found:
            print(line)
    print(f"{total} gap(s)")
    sys.exit(1 if total else 0)
