"""Write the README's layout section from the code: one line per module, its docstring's summary.

Usage: ``python docs/readme_layout.py`` rewrites the part of README.md between
``<!-- layout:begin -->`` and ``<!-- layout:end -->``; ``--check`` only says whether it
is up to date (exit 1 if not), for CI.
"""

from __future__ import annotations

import argparse
import ast
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("sma_casadi", "identification", "mpc")
SCRIPTS = ("experiments", "benchmarks")
BEGIN, END = "<!-- layout:begin -->", "<!-- layout:end -->"


def summary(path: Path) -> str:
    """The first sentence of a module's docstring, on one line, reST roles dropped."""
    doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or ""
    text = " ".join(doc.split("\n\n")[0].split())
    text = re.split(r"(?<=\.)\s(?=[A-Z(`])", text)[0]
    return re.sub(r":\w+:`~?([^`]+)`", r"`\1`", text).replace("``", "`")


def _entries(directory: Path, prefix: str) -> list[str]:
    """Tree lines of a package directory: modules, then subpackages, sorted by name."""
    modules = sorted(p for p in directory.glob("*.py") if p.name != "__init__.py")
    packages = sorted(p for p in directory.iterdir()
                      if p.is_dir() and (p / "__init__.py").is_file())
    children = [(m, None) for m in modules] + [(p, p) for p in packages]
    lines = []
    for index, (path, package) in enumerate(children):
        last = index == len(children) - 1
        branch, extend = ("└── ", "    ") if last else ("├── ", "│   ")
        if package is None:
            lines.append((f"{prefix}{branch}{path.name}", summary(path)))
        else:
            lines.append((f"{prefix}{branch}{path.name}/", summary(path / "__init__.py")))
            lines.extend(_entries(path, prefix + extend))
    return lines


def layout() -> str:
    """The layout as a fenced text block: package trees, then the script folders."""
    rows = []
    for name in PACKAGES:
        rows.append((f"{name}/", summary(ROOT / name / "__init__.py")))
        rows.extend(_entries(ROOT / name, ""))
    for name in SCRIPTS:
        rows.append((f"{name}/", ""))
        scripts = sorted((ROOT / name).glob("*.py"))
        for index, path in enumerate(scripts):
            branch = "└── " if index == len(scripts) - 1 else "├── "
            rows.append((f"{branch}{path.name}", summary(path)))
    width = max(len(left) for left, _ in rows) + 2
    text = "\n".join(f"{left:<{width}}{right}".rstrip() for left, right in rows)
    return f"```text\n{text}\n```"


def main(argv=None) -> int:
    """Rewrite (or ``--check``) the README's layout block.

    Parameters
    ----------
    argv : list of str, optional

    Returns
    -------
    int
        0, or 1 with ``--check`` when the README is out of date.
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only check, write nothing")
    args = parser.parse_args(argv)
    readme = ROOT / "README.md"
    text = readme.read_text(encoding="utf-8")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    new = f"{head}{BEGIN}\n{layout()}\n{END}{tail}"
    if args.check:
        if new != text:
            print("README.md: the layout section is out of date (python docs/readme_layout.py)")
            return 1
        return 0
    if new != text:
        readme.write_text(new, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
