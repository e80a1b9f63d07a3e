"""Sphinx configuration: the API reference from the numpydoc docstrings, and the guides.

Build with ``make docs`` (warnings are errors). The API pages are generated here at
every build, one per module of ``sma_casadi``, ``identification`` and ``mpc``, so a
module added, moved or split is documented without editing anything.
"""

from __future__ import annotations

import importlib
import pkgutil
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

project = "sma-casadi"
author = "sma-casadi contributors"
release = importlib.import_module("sma_casadi").__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.mathjax",
    "numpydoc",
    "myst_parser",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build", "api/_template.rst"]
myst_heading_anchors = 3
myst_enable_extensions = ["dollarmath"]
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
autodoc_member_order = "bysource"
autodoc_typehints = "none"
autodoc_default_options = {"members": True, "show-inheritance": True}
html_theme = "alabaster"
html_title = f"sma-casadi {release}"
# Cross-references to names outside the project (numpy, casadi, pandas) are not resolved.
nitpicky = False

PACKAGES = ["sma_casadi", "identification", "mpc"]


def public_modules() -> list[str]:
    """Every importable public module of the project's packages, in import order.

    Returns
    -------
    list of str
    """
    names = []
    for package in PACKAGES:
        names.append(package)
        module = importlib.import_module(package)
        for info in pkgutil.walk_packages(module.__path__, prefix=f"{package}."):
            if any(part.startswith("_") for part in info.name.split(".")):
                continue
            names.append(info.name)
    return names


def write_api_pages(out: Path) -> None:
    """Write ``api/<module>.rst`` for every public module and the ``api/index.rst`` list.

    Parameters
    ----------
    out : Path
        The ``api`` directory (rewritten: pages of modules that are gone are removed).
    """
    out.mkdir(exist_ok=True)
    modules = public_modules()
    wanted = {f"{name}.rst" for name in modules} | {"index.rst"}
    for stale in out.glob("*.rst"):
        if stale.name not in wanted:
            stale.unlink()
    for name in modules:
        # Only what the module defines: re-exports are documented where they live.
        text = f"{name}\n{'=' * len(name)}\n\n.. automodule:: {name}\n   :ignore-module-all:\n"
        page = out / f"{name}.rst"
        if not page.exists() or page.read_text() != text:
            page.write_text(text)
    toc = "\n".join(f"   {name}" for name in modules)
    index = ("API reference\n=============\n\nOne page per module, from its docstrings "
             "(numpydoc).\n\n.. toctree::\n   :maxdepth: 1\n\n" + toc + "\n")
    if not (out / "index.rst").exists() or (out / "index.rst").read_text() != index:
        (out / "index.rst").write_text(index)


write_api_pages(Path(__file__).resolve().parent / "api")


#: ``|x|`` written as an absolute value (not a reStructuredText substitution).
_BARS = re.compile(r"(?<![\\`|])\|(?=[^\s|`])([^|`\n]*?[^\s|`\\])\|(?![|_])")


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip())


def plain_text_docstring(app, what, name, obj, options, lines):
    """Read docstrings written as plain text the way their authors meant them.

    An indented block after a line ending with ``:`` (a formula, a table) becomes
    a literal block, and ``|x|`` (an absolute value) outside literal blocks and
    inline code is escaped, so neither is a reStructuredText error.

    Parameters
    ----------
    app, what, name, obj, options
        As Sphinx's ``autodoc-process-docstring`` event passes them.
    lines : list of str
        The docstring's lines, edited in place.
    """
    literal_indent = None
    for i, line in enumerate(lines):
        if literal_indent is not None:
            if line.strip() == "" or _indent(line) > literal_indent:
                continue
            literal_indent = None
        stripped = line.rstrip()
        if stripped.endswith(":") and not stripped.lstrip().startswith(">>>"):
            following = next((lines[j] for j in range(i + 1, len(lines)) if lines[j].strip()),
                             None)
            blank_after = i + 1 < len(lines) and lines[i + 1].strip() == ""
            if following is not None and blank_after and _indent(following) > _indent(line):
                if not stripped.endswith("::"):
                    stripped += ":"
                literal_indent = _indent(line)
        lines[i] = _BARS.sub(r"\\|\1\\|", stripped)


def setup(app):
    """Connect :func:`plain_text_docstring` before numpydoc parses the docstrings.

    Parameters
    ----------
    app : sphinx.application.Sphinx
    """
    app.connect("autodoc-process-docstring", plain_text_docstring, priority=400)
