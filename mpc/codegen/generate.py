"""Write the files of a controller: :func:`generate_c_code` and the CLI's entry point."""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from pathlib import Path

from sma_casadi.controllers import ControllerLimits, make_pid_controller
from sma_casadi.data import atomic_write_text
from sma_casadi.errors import InputError

from .build import linked_libraries
from .ctext import harness_text, header_text, makefile_rule_text, makefile_text, source_text
from .nmpc_spec import nmpc_spec
from .patch import casadi_sources
from .spec import CONTROLLER_KINDS, CControllerSpec, controller_spec

__all__ = ["CodegenSettings", "GeneratedCode", "generate_c_code", "generate_controller_code"]

_IDENTIFIER = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


@dataclass(frozen=True)
class CodegenSettings:
    """How the C code is generated.

    Parameters
    ----------
    prefix : str or None
        C symbol and file prefix ``P`` (``P_step``, ``P.h``, …); None: ``sma_<controller>``.
        Must be a C identifier.
    real_type : {"double", "float"}
        Floating-point type of CasADi's internal arithmetic (``casadi_real``); the API
        always takes and returns ``double``. ``float`` suits microcontrollers with a
        single-precision FPU, at the cost of ~1e-7 relative rounding.
    harness : bool
        Also write the example harness, ``P.mk`` and the ``Makefile``.
    static_qp_workspace : bool
        NMPC: daqp's workspace in static arrays, no allocation in the step
        (:func:`mpc.codegen.patch.static_daqp_workspace`); False keeps CasADi's call,
        which mallocs and frees it in every step (for comparison).
    """

    prefix: str | None = None
    real_type: str = "double"
    harness: bool = True
    static_qp_workspace: bool = True


@dataclass(frozen=True)
class GeneratedCode:
    """Files written by :func:`generate_c_code`.

    Attributes
    ----------
    kind : str
        ``pid``, ``cascade`` or ``nmpc``.
    prefix : str
        The C prefix ``P``.
    directory : Path
    files : dict of str to Path
        By role: ``header``, ``source``, ``casadi_source``, ``casadi_header`` and, with
        the harness, ``harness``, ``makefile_rule``, ``makefile``.
    n_memory, n_measurement, preview : int
        Sizes of the API's vectors.
    constants : dict of str to float
        The baked-in values.
    libraries : tuple of str
        External libraries the generated code calls (keys of :data:`EXTERNAL_LIBRARIES`,
        e.g. ``daqp`` for the NMPC's QP); empty for pid and cascade (libm only).
    """

    kind: str
    prefix: str
    directory: Path
    files: dict
    n_memory: int
    n_measurement: int
    preview: int
    constants: dict
    libraries: tuple = ()

    @property
    def controller_sources(self) -> list[Path]:
        """The C files firmware compiles (``P.c`` and ``P_casadi.c``)."""
        return [self.files["source"], self.files["casadi_source"]]

    @property
    def source_bytes(self) -> int:
        """Size of the controller's C sources and headers [bytes]."""
        return sum(self.files[k].stat().st_size for k in
                   ("header", "source", "casadi_source", "casadi_header", "libm_extra")
                   if k in self.files)

    def summary(self) -> str:
        """One line per file, with sizes.

        Returns
        -------
        str
        """
        lines = [f"{self.kind}: {self.prefix}_step in {self.directory}"]
        lines += [f"  {path.name:<28} {path.stat().st_size:>9} bytes  ({role})"
                  for role, path in self.files.items()]
        return "\n".join(lines)


def _check_settings(settings: CodegenSettings, kind: str) -> str:
    prefix = settings.prefix or f"sma_{kind}"
    if not _IDENTIFIER.match(prefix):
        raise InputError(f"prefix {prefix!r}: must be a C identifier")
    if settings.real_type not in ("double", "float"):
        raise InputError(f"real type {settings.real_type!r}: expected double or float")
    return prefix


def generate_c_code(spec: CControllerSpec, directory, settings: CodegenSettings | None = None
                    ) -> GeneratedCode:
    """Write the C sources, header and (optionally) the harness of a controller.

    Every file is first generated in memory, then written atomically; an existing
    directory keeps its other files (several controllers can share one).

    Parameters
    ----------
    spec : CControllerSpec
        From :func:`controller_spec` or :func:`nmpc_spec`.
    directory : str or Path
        Created if needed.
    settings : CodegenSettings, optional

    Returns
    -------
    GeneratedCode

    Raises
    ------
    InputError
        Bad settings, a real type the linked libraries do not support, or a
        ``directory`` that is a file; nothing is written then.
    """
    settings = settings or CodegenSettings()
    prefix = _check_settings(settings, spec.kind)
    directory = Path(directory)
    texts = casadi_sources(spec, prefix, settings.real_type, settings.static_qp_workspace)
    libraries = linked_libraries(texts[f"{prefix}_casadi.c"])
    if "daqp" in libraries and settings.real_type != "double":
        # CasADi hands its casadi_real buffers to daqp as c_float*: with float they
        # are reinterpreted (the step returned 0 V), not converted.
        raise InputError(f"{spec.kind}: real type {settings.real_type!r} needs a daqp built "
                         "with DAQP_SINGLE_PRECISION; the casadi wheel's daqp is double")
    roles = {"casadi_source": f"{prefix}_casadi.c", "casadi_header": f"{prefix}_casadi.h"}
    if f"{prefix}_casadi_libm_extra.h" in texts:
        roles["libm_extra"] = f"{prefix}_casadi_libm_extra.h"
    texts[f"{prefix}.h"] = header_text(spec, prefix, libraries, settings.static_qp_workspace)
    texts[f"{prefix}.c"] = source_text(spec, prefix)
    roles.update(header=f"{prefix}.h", source=f"{prefix}.c")
    if settings.harness:
        texts[f"{prefix}_harness.c"] = harness_text(spec, prefix)
        texts[f"{prefix}.mk"] = makefile_rule_text(prefix, libraries)
        texts["Makefile"] = makefile_text()
        roles.update(harness=f"{prefix}_harness.c", makefile_rule=f"{prefix}.mk",
                     makefile="Makefile")
    if directory.exists() and not directory.is_dir():
        raise InputError(f"{directory}: exists and is not a directory")
    for filename, text in texts.items():
        atomic_write_text(directory / filename, text)
    return GeneratedCode(kind=spec.kind, prefix=prefix, directory=directory,
                         files={role: directory / name for role, name in roles.items()},
                         n_memory=spec.n_memory, n_measurement=spec.n_measurement,
                         preview=spec.preview,
                         constants={k: v for k, (v, _) in spec.constants.items()},
                         libraries=libraries)


def generate_controller_code(kind: str, directory, model_params=None,
                             limits: ControllerLimits | None = None, gains=None,
                             settings: CodegenSettings | None = None, nmpc_settings=None,
                             nmpc_variant: str = "rti") -> GeneratedCode:
    """What ``sma-casadi codegen`` does: build the controller, then :func:`generate_c_code`.

    Parameters
    ----------
    kind : {"pid", "cascade", "nmpc"}
    directory : str or Path
    model_params : Parameters, optional
        The model the default gains (pid, cascade without ``gains``) or the NMPC are
        designed on.
    limits : ControllerLimits, optional
        Sample time, voltage and temperature limits, baked in. Default: the defaults
        at the model's ambient temperature.
    gains : PIDGains or CascadeGains, optional
        None: :func:`sma_casadi.tuning_rules.default_gains` on ``model_params``.
    settings : CodegenSettings, optional
    nmpc_settings : mpc.nmpc.NMPCSettings, optional
        For ``nmpc`` only; ``compile_stages`` is turned off (the generated C is the
        same arithmetic as the plain CasADi functions).
    nmpc_variant : {"rti", "sqp"}
        For ``nmpc`` only: see :func:`nmpc_spec`.

    Returns
    -------
    GeneratedCode

    Raises
    ------
    InputError
        An unknown kind, no model where one is needed, or settings the NMPC rejects.
    """
    if kind not in CONTROLLER_KINDS:
        raise InputError(f"unknown controller {kind!r}: expected one of "
                         f"{', '.join(CONTROLLER_KINDS)}")
    if kind == "nmpc":
        spec = nmpc_spec(_build_nmpc(model_params, limits, nmpc_settings), nmpc_variant)
        return generate_c_code(spec, directory, settings)
    if gains is None:
        if model_params is None:
            raise InputError(f"{kind}: give gains or the model parameters for the default rule")
        from sma_casadi.tuning_rules import default_gains

        limits = _limits_or_default(limits, model_params)
        gains = default_gains(kind, model_params, limits)
    return generate_c_code(controller_spec(make_pid_controller(kind, gains, limits)), directory,
                           settings)


def _limits_or_default(limits, model_params) -> ControllerLimits:
    """``limits``, or the default limits at the model's ambient temperature."""
    return limits or ControllerLimits.for_parameters(model_params)


def _build_nmpc(model_params, limits, nmpc_settings):
    """The NMPC of ``generate_controller_code`` (plain CasADi stages), errors as InputError."""
    try:
        from mpc import nmpc as nmpc_module
    except ModuleNotFoundError as err:
        if err.name not in ("mpc.nmpc", "mpc"):
            raise
        raise InputError("nmpc code generation needs mpc.nmpc, which is not available") from None
    if not hasattr(nmpc_module, "NMPC"):
        raise InputError("nmpc code generation needs mpc.nmpc.NMPC")
    if model_params is None:
        raise InputError("nmpc: the model parameters are needed")
    limits = _limits_or_default(limits, model_params)
    settings = nmpc_settings if nmpc_settings is not None else nmpc_module.NMPCSettings()
    settings = dataclasses.replace(settings, compile_stages=False)
    try:
        return nmpc_module.NMPC(model_params, limits, settings)
    except ValueError as err:  # InputError is a ValueError too
        raise InputError(f"nmpc: {err}") from None
