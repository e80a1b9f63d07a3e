"""``--plant FILE.py:FACTORY`` or ``--plant package.module:FACTORY``: load a plant plug-in."""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import sys
from pathlib import Path

from ..errors import InputError, one_line
from .base import CheckedPlant, PlantError

__all__ = ["load_plant", "PluginFactory", "plant_source_file"]


def _split(spec: str) -> tuple[str, str]:
    if not isinstance(spec, str) or ":" not in spec:
        raise InputError(f"plant {spec!r}: expected FILE.py:FACTORY or package.module:FACTORY")
    source, _, attribute = spec.rpartition(":")
    if not source or not attribute.isidentifier() or ":" in source:
        raise InputError(f"plant {spec!r}: expected FILE.py:FACTORY or package.module:FACTORY")
    # a file that is not Python (a dotted module name has a "suffix" too: its last part)
    suffix = Path(source).suffix
    if suffix != ".py" and (Path(source).is_file() or suffix in _DATA_SUFFIXES):
        raise InputError(f"plant {spec}: {source} is not a Python file (.py)")
    return source, attribute


#: Source digest of each plug-in module when it was (re)loaded in this process.
_MODULE_DIGESTS: dict[str, str] = {}

#: Suffixes of files a user may pass by mistake (logs, parameter files).
_DATA_SUFFIXES = (".csv", ".json", ".jsonl", ".toml", ".txt")


def _source_digest(source: str) -> str:
    """sha256 (12 hex digits) of the plug-in's source file: a ``.py`` path, or the file
    a module is loaded from; ``""`` when there is none (a namespace or built-in module)."""
    if source.endswith(".py"):
        path = Path(source)
    else:
        try:
            found = importlib.util.find_spec(source)
        except (ImportError, ValueError):
            found = None
        origin = getattr(found, "origin", None)
        path = Path(origin) if origin and origin not in ("built-in", "frozen") else None
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()[:12] if path else ""
    except OSError:
        return ""


def plant_source_file(spec) -> Path | None:
    """The plug-in file of a ``FILE.py:FACTORY`` spec (None for ``package.module:FACTORY``
    or no spec): an input of the command, which no output may overwrite.

    Parameters
    ----------
    spec : str or None
        The ``--plant`` value.

    Returns
    -------
    Path or None
    """
    if not spec:
        return None
    source, _ = _split(spec)
    return Path(source) if source.endswith(".py") else None


def _load_module(spec: str, source: str):
    if source.endswith(".py"):
        path = Path(source)
        if not path.is_file():
            raise InputError(f"plant {spec}: no file {source}")
        # keyed by the content too: an edited file (a notebook session) loads anew
        name = f"sma_casadi_plant_{abs(hash(str(path.resolve())))}_{_source_digest(source)}"
        if name in sys.modules:
            return sys.modules[name]
        module_spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(module_spec)
        sys.modules[name] = module
        try:
            module_spec.loader.exec_module(module)
        except Exception as err:
            del sys.modules[name]
            raise InputError(f"plant {spec}: importing {source} raised {one_line(err)}") from err
        return module
    try:
        module = importlib.import_module(source)
        # imported before and edited since (a notebook session): reload it, so that the
        # code that runs is the one the fingerprint hashes
        digest = _source_digest(source)
        if _MODULE_DIGESTS.setdefault(source, digest) != digest:
            module = importlib.reload(module)
            _MODULE_DIGESTS[source] = digest
        return module
    except ModuleNotFoundError as err:
        raise InputError(f"plant {spec}: no module {err.name or source}") from err
    except Exception as err:
        raise InputError(f"plant {spec}: importing {source} raised {one_line(err)}") from err


def _resolve(spec: str):
    source, attribute = _split(spec)
    module = _load_module(spec, source)
    factory = getattr(module, attribute, None)
    if factory is None:
        raise InputError(f"plant {spec}: {source} has no {attribute}")
    if not callable(factory):
        raise InputError(f"plant {spec}: {attribute} is a {type(factory).__name__}, "
                         "not a callable make(sample_time)")
    return factory


class PluginFactory:
    """A loaded plug-in's factory: makes checked plants, pickles as its spec.

    A worker process that unpickles it loads the plug-in again (the file or
    module must be reachable there too).

    Parameters
    ----------
    spec : str
        ``FILE.py:FACTORY`` or ``package.module:FACTORY``.
    required : sequence of str
        Keys every measurement must have (see :class:`CheckedPlant`).

    Attributes
    ----------
    spec : str
    fingerprint : str
        ``spec#digest``, the digest a hash of the plug-in's source file as loaded (the
        ``.py`` file, or the module's file): the bench's task keys change when the file
        is edited, so ``--resume`` reruns its tasks. Other files the plug-in imports
        are not covered.
    """

    def __init__(self, spec: str, required=("position_mm",)):
        self.spec = spec
        self.required = tuple(required)
        self._factory = _resolve(spec)
        self.fingerprint = f"{spec}#{_source_digest(_split(spec)[0])}"

    def __getstate__(self):
        return {"spec": self.spec, "required": self.required}

    def __setstate__(self, state):
        self.__init__(state["spec"], state["required"])

    def __call__(self, sample_time: float) -> CheckedPlant:
        """Make a plant.

        Parameters
        ----------
        sample_time : float
            [s]

        Returns
        -------
        CheckedPlant
            The plug-in's plant behind the measurement checks.

        Raises
        ------
        PlantError
            When the factory raises or returns no plant.
        """
        try:
            plant = self._factory(sample_time)
        except Exception as err:
            raise PlantError(f"plant {self.spec}: the factory raised {one_line(err)}") from err
        return CheckedPlant(plant, self.spec, self.required)


def load_plant(spec: str, required=("position_mm",)) -> PluginFactory:
    """Load a plant factory from ``FILE.py:FACTORY`` or ``package.module:FACTORY``.

    Parameters
    ----------
    spec : str
        Where the factory is; a ``.py`` path is relative to the working directory.
    required : sequence of str
        Keys each measurement must have.

    Returns
    -------
    PluginFactory
        ``make(sample_time)`` returning a :class:`CheckedPlant`.

    Raises
    ------
    InputError
        One line: a malformed spec, a missing file, module or attribute, a
        non-callable factory, an import that raises.
    """
    return PluginFactory(spec, required)
