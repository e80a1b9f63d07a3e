"""A CasADi SX function turned into a C loop vectorised over plants (SIMD lanes).

CasADi's ``map`` calls the compiled step once per plant, one scalar lane at a
time. Here the step's instruction list (``Function.instruction_id`` and friends)
is written out as the body of a ``#pragma omp simd`` loop over plants, with the
plants' values in structure-of-arrays layout, so the C compiler runs 4 or 8
plants per instruction (AVX2 / AVX-512) and calls glibc's vector maths library
(``libmvec``) for ``exp``, ``erf``, ``tanh``, …

Arithmetic stays IEEE (no ``-ffast-math``, no FMA contraction), so ``+ − × ÷``
and ``sqrt`` round exactly as in CasADi's interpreter; only the vector
``exp``/``erf``/``tanh``/… of libmvec differ from the scalar libm by a few ulp
(``tests/test_batch.py`` bounds the effect on a closed loop: ≤ 1e-12 mm).

The generated file, its shared library and the kernel handle are cached (per
process, and on disk in :mod:`sma_casadi.compile`'s directory by a hash of the
source), so each controller kind is compiled once per machine.
"""

from __future__ import annotations

import ctypes
import hashlib
from pathlib import Path

import casadi as ca

from .compile import CompileError, build_libraries, find_c_compiler, load_library
from .errors import InputError

__all__ = ["KernelUnavailable", "PlantKernel", "generate_source", "plant_kernel",
           "kernel_available", "COMPILER_FLAGS"]

#: Flags of the kernel's build: vectorised, IEEE arithmetic (no contraction into FMA,
#: no fast-math), errno-free maths so that the loop may call libmvec.
COMPILER_FLAGS = ("-O3", "-march=native", "-mprefer-vector-width=512", "-fopenmp-simd",
                  "-ffp-contract=off", "-fno-math-errno", "-fPIC", "-shared")

#: Linker arguments: glibc's vector maths, then the scalar one.
LINK = ("-lmvec", "-lm")

#: Functions glibc's libmvec (≥ 2.35) has vector variants of.
_VECTOR_MATH = ("exp", "log", "pow", "sin", "cos", "tan", "asin", "acos", "atan", "atan2",
                "sinh", "cosh", "tanh", "asinh", "acosh", "atanh", "erf", "expm1", "log1p",
                "hypot")

_BINARY = {ca.OP_ADD: "{0} + {1}", ca.OP_SUB: "{0} - {1}", ca.OP_MUL: "{0} * {1}",
           ca.OP_DIV: "{0} / {1}", ca.OP_POW: "pow({0}, {1})", ca.OP_CONSTPOW: "pow({0}, {1})",
           ca.OP_ATAN2: "atan2({0}, {1})", ca.OP_HYPOT: "hypot({0}, {1})",
           ca.OP_COPYSIGN: "copysign({0}, {1})", ca.OP_FMOD: "fmod({0}, {1})",
           # fmax/fmin with C99's NaN rule (the other operand wins), as CasADi's std::fmax
           ca.OP_FMAX: "(({0} > {1} || {1} != {1}) ? {0} : {1})",
           ca.OP_FMIN: "(({0} < {1} || {1} != {1}) ? {0} : {1})",
           ca.OP_LT: "(double)({0} < {1})", ca.OP_LE: "(double)({0} <= {1})",
           ca.OP_EQ: "(double)({0} == {1})", ca.OP_NE: "(double)({0} != {1})",
           ca.OP_AND: "(double)({0} && {1})", ca.OP_OR: "(double)({0} || {1})",
           ca.OP_IF_ELSE_ZERO: "({0} == 0 ? 0.0 : {1})"}
_UNARY = {ca.OP_ASSIGN: "{0}", ca.OP_NEG: "-{0}", ca.OP_SQ: "{0} * {0}",
          ca.OP_TWICE: "{0} + {0}", ca.OP_INV: "1.0 / {0}", ca.OP_SQRT: "sqrt({0})",
          ca.OP_FABS: "fabs({0})", ca.OP_FLOOR: "floor({0})", ca.OP_CEIL: "ceil({0})",
          ca.OP_NOT: "(double)(!{0})",
          ca.OP_SIGN: "({0} < 0 ? -1.0 : ({0} > 0 ? 1.0 : {0}))",
          **{getattr(ca, f"OP_{name.upper()}"): f"{name}({{0}})"
             for name in ("exp", "log", "sin", "cos", "tan", "asin", "acos", "atan", "sinh",
                          "cosh", "tanh", "asinh", "acosh", "atanh", "erf", "expm1", "log1p")}}


class KernelUnavailable(InputError):
    """No vectorised kernel on this machine (no C compiler, or the build failed)."""


def _literal(value: float) -> str:
    if value != value:
        return "NAN"
    if value in (float("inf"), float("-inf")):
        return "INFINITY" if value > 0 else "-INFINITY"
    return repr(float(value))


def _body(function: ca.Function, inputs, outputs) -> list[str]:
    """C statements of ``function`` for one lane; ``inputs[i](nz)`` and ``outputs[o](nz)``
    give the C lvalue of an input or output nonzero."""
    lines = []
    for k in range(function.n_instructions()):
        op = function.instruction_id(k)
        arg = function.instruction_input(k)
        res = function.instruction_output(k)
        if op == ca.OP_INPUT:
            lines.append(f"w{res[0]} = {inputs[arg[0]](arg[1])};")
        elif op == ca.OP_OUTPUT:
            target = outputs[res[0]](res[1])
            if target is not None:
                lines.append(f"{target} = w{arg[0]};")
        elif op == ca.OP_CONST:
            lines.append(f"w{res[0]} = {_literal(function.instruction_constant(k))};")
        elif op in _BINARY:
            lines.append(f"w{res[0]} = " + _BINARY[op].format(f"w{arg[0]}", f"w{arg[1]}") + ";")
        elif op in _UNARY:
            lines.append(f"w{res[0]} = " + _UNARY[op].format(f"w{arg[0]}") + ";")
        else:
            raise KernelUnavailable(f"the vectorised kernel has no C form of CasADi "
                                    f"operation {op}")
    return lines


def generate_source(step: ca.Function, name: str = "batch") -> str:
    """C source of the batch kernels of a closed-loop step with metrics outputs.

    ``step`` maps ``(z, reference, noise, gains, theta)`` to ``(z_next, voltage,
    inner_reference, temperature, position, electric_power, current)`` (all but
    ``z``, ``noise``, ``gains``, ``theta`` scalars). Two kernels are written,
    ``NAME_full`` (keeps the state, voltage, inner reference, position and current
    of every sample) and ``NAME_metrics`` (keeps two states only), both with the
    signature::

        void f(long P, long n, long k0, long window_start, const double *z0,
               const double *ref, const double *noise, const double *gains,
               const double *theta, double *z, double *voltage, double *inner,
               double *position, double *current, double *acc)

    for ``P`` plants and ``n`` samples (global indices ``k0 … k0 + n − 1``): ``z0``
    (nz, P); ``ref`` (n,); ``noise`` (2, n, P); ``gains`` (ng, P); ``theta`` (np, P);
    ``z`` (n, nz, P) for ``full``, (2, nz, P) for ``metrics``; ``voltage``, ``inner``,
    ``position``, ``current`` (n, P) (``full`` only); ``acc`` (4, P) accumulates per
    plant the sum of squared tracking errors and their largest magnitude from
    ``window_start`` on, the peak temperature and the sum of electric power, all
    samples.

    Parameters
    ----------
    step : casadi.Function
        An SX function with the inputs and outputs above.
    name : str
        Prefix of the C functions.

    Returns
    -------
    str

    Raises
    ------
    KernelUnavailable
        When the step uses an operation without a C form here.
    """
    nz = step.size1_in(0)
    n_work = step.sz_w()
    inputs = [lambda j: f"zi[{j} * P + i]", lambda j: "r",
              lambda j: f"noise[({j} * n + k) * P + i]", lambda j: f"gains[{j} * P + i]",
              lambda j: f"theta[{j} * P + i]"]
    kernels = []
    for variant in ("full", "metrics"):
        keep = variant == "full"
        outputs = [lambda j: f"zo[{j} * P + i]",
                   (lambda j: "voltage[k * P + i]") if keep else (lambda j: None),
                   (lambda j: "inner[k * P + i]") if keep else (lambda j: None),
                   lambda j: "t_", lambda j: "y_", lambda j: "e_",
                   (lambda j: "current[k * P + i]") if keep else (lambda j: None)]
        body = "\n      ".join(_body(step, inputs, outputs))
        zi = "z + (k - 1) * NZ * P" if keep else "z + ((k - 1) & 1) * NZ * P"
        zo = "z + k * NZ * P" if keep else "z + (k & 1) * NZ * P"
        kernels.append(f"""
void {name}_{variant}(long P, long n, long k0, long window_start, const double *z0,
    const double *ref, const double *noise, const double *gains, const double *theta,
    double *z, double *voltage, double *inner, double *position, double *current,
    double *acc) {{
  for (long k = 0; k < n; ++k) {{
    const double *zi = k == 0 ? z0 : {zi};
    double *zo = {zo};
    const double r = ref[k];
    const double on = (k0 + k) >= window_start ? 1.0 : 0.0;
    #pragma omp simd
    for (long i = 0; i < P; ++i) {{
      double t_, y_, e_, err;
      double {', '.join(f'w{j}' for j in range(n_work))};
      {body}
      {"position[k * P + i] = y_;" if keep else ""}
      err = y_ - r;
      acc[i] += on * (err * err);
      err = on * fabs(err);
      acc[P + i] = (err > acc[P + i] || err != err) ? err : acc[P + i];
      acc[2 * P + i] = (t_ > acc[2 * P + i] || t_ != t_) ? t_ : acc[2 * P + i];
      acc[3 * P + i] += e_;
    }}
  }}
}}
""")
    declarations = "\n".join(f'double {f}(double) __attribute__((simd("notinbranch")));'
                             for f in _VECTOR_MATH if f not in ("pow", "atan2", "hypot"))
    declarations += "\n" + "\n".join(
        f'double {f}(double, double) __attribute__((simd("notinbranch")));'
        for f in ("pow", "atan2", "hypot"))
    return (f"/* generated by sma_casadi.batchkernel from {step.name()} */\n"
            f"#include <math.h>\n{declarations}\n#define NZ {nz}\n" + "".join(kernels))


class PlantKernel:
    """The compiled ``full`` and ``metrics`` kernels of :func:`generate_source`.

    Parameters
    ----------
    path : str or Path
        The shared library.
    name : str
        Prefix of its C functions.
    n_state, n_gains, n_parameters : int
        Rows of ``z``, ``gains`` and ``theta``.

    Attributes
    ----------
    path : pathlib.Path
        The shared library.
    n_state, n_gains, n_parameters : int
        Rows of ``z``, ``gains`` and ``theta``.
    """

    def __init__(self, path: Path, name: str, n_state: int, n_gains: int, n_parameters: int):
        self.path = Path(path)
        self.n_state, self.n_gains, self.n_parameters = n_state, n_gains, n_parameters
        self._library = ctypes.CDLL(str(self.path))
        self._kernels = {}
        for variant in ("full", "metrics"):
            function = getattr(self._library, f"{name}_{variant}")
            function.argtypes = [ctypes.c_long] * 4 + [ctypes.c_void_p] * 11
            function.restype = None
            self._kernels[variant] = function

    def __call__(self, variant: str, k0: int, window_start: int, z0, ref, noise, gains, theta,
                 z, voltage=None, inner=None, position=None, current=None,
                 acc=None) -> None:
        """Run ``len(ref)`` samples for ``z0.shape[1]`` plants (arrays as in
        :func:`generate_source`, float64 and C-contiguous; results written in place).

        Parameters
        ----------
        variant : {"full", "metrics"}
        k0, window_start : int
            Global index of the first sample; first sample of the metrics window.
        z0, ref, noise, gains, theta : ndarray
            Inputs.
        z, voltage, inner, position, current, acc : ndarray
            Outputs (all but ``z`` and ``acc`` may be None for ``metrics``).
        """
        plants, samples = z0.shape[1], ref.shape[0]
        for array in (z0, ref, noise, gains, theta, z, voltage, inner, position, current,
                      acc):
            if array is not None and (array.dtype.kind != "f" or array.itemsize != 8
                                      or not array.flags.c_contiguous):
                raise ValueError("kernel arrays must be C-contiguous float64")

        def pointer(a):
            return None if a is None else a.ctypes.data

        self._kernels[variant](plants, samples, int(k0), int(window_start), pointer(z0),
                               pointer(ref), pointer(noise), pointer(gains), pointer(theta),
                               pointer(z), pointer(voltage), pointer(inner),
                               pointer(position), pointer(current), pointer(acc))


_KERNELS: dict = {}
_BY_FUNCTION: dict = {}


def plant_kernel(step: ca.Function) -> PlantKernel:
    """Generate, compile (once per machine) and load the kernels of a step function.

    Parameters
    ----------
    step : casadi.Function
        As :func:`generate_source` takes it.

    Returns
    -------
    PlantKernel

    Raises
    ------
    KernelUnavailable
        No C compiler, an operation without a C form, or a failed build (the
        compiler's first error line is in the message).
    """
    if step in _BY_FUNCTION:  # skip regenerating the source of a step already loaded
        return _BY_FUNCTION[step]
    source = generate_source(step)
    key = hashlib.sha256((source + repr(COMPILER_FLAGS)).encode()).hexdigest()[:20]
    if key in _KERNELS:
        _BY_FUNCTION[step] = _KERNELS[key]
        return _KERNELS[key]
    if find_c_compiler() is None:
        raise KernelUnavailable("the vectorised batch kernel needs a C compiler (cc, gcc or "
                                "clang); none found")
    sizes = (step.size1_in(0), step.size1_in(3), step.size1_in(4))
    try:
        [library] = build_libraries([("sma_batch", source)], COMPILER_FLAGS, LINK)
        kernel = load_library(library, lambda path: PlantKernel(path, "batch", *sizes),
                              ("sma_batch", source), COMPILER_FLAGS, LINK)
    except CompileError as err:
        raise KernelUnavailable(f"building the vectorised batch kernel failed: {err}") from None
    _KERNELS[key] = _BY_FUNCTION[step] = kernel
    return kernel


def kernel_available() -> bool:
    """Whether a C compiler and libmvec are there to build the vectorised kernel.

    Returns
    -------
    bool
        True when a trivial kernel builds and loads.
    """
    x = ca.SX.sym("x")
    z = ca.SX.sym("z", 1)
    probe = ca.Function("probe", [z, x, ca.SX.sym("w", 2), ca.SX.sym("g", 1), ca.SX.sym("t", 1)],
                        [ca.exp(z), x, x, z, z, z, z])
    try:
        plant_kernel(probe)
    except (KernelUnavailable, OSError):
        return False
    return True
