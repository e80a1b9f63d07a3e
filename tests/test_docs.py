"""Every public function and class has a numpydoc docstring documenting every argument.

In the style of python-control's ``test_docstrings``: for each public module-level
function, each public class (its constructor arguments) and each public method
defined in the class, every argument other than ``self``/``cls`` must appear in
the docstring's ``Parameters`` section (for classes, ``Attributes`` also counts:
that is where result dataclasses document their fields).

The test covers every public module of ``sma_casadi``, ``identification`` and
``mpc``, found with :func:`pkgutil.walk_packages` (a module is public when no part
of its dotted name starts with ``_``); a module that fails to import is a gap too.
``python tests/test_docs.py`` prints all the gaps.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import re
import sys

import pytest

PACKAGES = ["sma_casadi", "identification", "mpc"]


def existing_modules() -> list[str]:
    """Every public module of :data:`PACKAGES` (the packages themselves included)."""
    found = []

    def skip(name):   # a subpackage that fails to import is reported by its test
        found.append(name)

    for package in PACKAGES:
        try:
            root = importlib.import_module(package)
        except ImportError:
            continue
        found.append(package)
        for info in pkgutil.walk_packages(root.__path__, f"{package}.", onerror=skip):
            if not any(part.startswith("_") for part in info.name.split(".")):
                found.append(info.name)
    return sorted(set(found))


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
        # a Protocol's __init__ is typing's placeholder: it is never instantiated
        init = None if obj.__dict__.get("_is_protocol") else obj.__dict__.get("__init__")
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


@pytest.mark.parametrize("module_name", existing_modules())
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


def test_readme_layout_section_lists_every_module():
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    done = subprocess.run([sys.executable, str(root / "docs" / "readme_layout.py"), "--check"],
                          capture_output=True, text=True, cwd=root)
    assert done.returncode == 0, done.stdout + done.stderr
