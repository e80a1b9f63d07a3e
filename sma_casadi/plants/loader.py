"""``--plant FILE.py:FACTORY`` or ``--plant package.module:FACTORY``: load a plant plug-in."""

from __future__ import annotations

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
    if not source or not attribute.isidentifier():
        raise InputError(f"plant {spec!r}: expected FILE.py:FACTORY or package.module:FACTORY")
    return source, attribute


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
        name = f"sma_casadi_plant_{abs(hash(str(path.resolve())))}"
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
        return importlib.import_module(source)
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
    """

    def __init__(self, spec: str, required=("position_mm",)):
        self.spec = spec
        self.required = tuple(required)
        self._factory = _resolve(spec)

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
