"""The compiled fast path's one switch: numba when it is installed, plain Python when not.

Kernels (``sitl_plant.fast``, ``autopilot.control.fast``, ``autopilot.estimation.fast``) are
ordinary Python functions of floats and float64 arrays, decorated with ``njit``. With numba
(``pip install '.[fast]'``) they are compiled to machine code; without it the decorator returns
them unchanged and they run as Python (slowly, but the same numbers), so the code has one form.

Bit for bit with the pure-Python reference. The compiled kernels must give the floats the
reference gives, so:

- No contraction: ``njit`` compiles without ``fastmath``, so LLVM keeps every multiply and add
  apart (no fused multiply-add, no reassociation, no reciprocal tricks); tests/test_fast_path.py
  holds every golden flight to the last bit on both paths.
- The same libm: ``math.sin``, ``cos``, ``sqrt``, ``atan2`` and the rest compile to calls into
  the process's libm, the one CPython calls. Two functions need care:
  * ``x ** y`` in CPython is libm's ``pow``, which is *not* ``x * x`` for y = 2 (glibc's pow is
    within 0.52 ulp, not correctly rounded: 2,497 of 3 million random x differ). numba turns
    ``x ** 2`` into ``x * x`` and LLVM rewrites ``pow(x, 2.0)`` the same way, so kernels write
    ``libm_pow(x, 2.0)``: a call to libm's pow under a name LLVM does not know, which it cannot
    rewrite.
  * ``math.hypot`` in CPython 3.11 is not libm's ``hypot`` but CPython's own correctly rounded
    algorithm (Modules/mathmodule.c, ``vector_norm``); numba calls libm's. Kernels write
    ``py_hypot(a, b)``, a port of CPython's (equal to ``math.hypot`` on every normal input;
    tests/test_fast_path.py checks 300,000 random pairs over the whole exponent range).
- ``error_model="python"`` (numba's default for ``njit``): a division by zero raises
  ZeroDivisionError as in Python, never a silent inf.

``cache=True``: the machine code is kept in ``__pycache__`` beside the source, so only the first
run on a machine pays the compilation (seconds); later processes load it.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math

try:  # the optional extra: pip install '.[fast]'
    import numba as _numba
except ImportError:  # pragma: no cover - exercised on machines without numba
    _numba = None

AVAILABLE = _numba is not None
"""True when numba is installed, so ``njit`` compiles."""

MISSING_REASON = ("the compiled fast path needs numba, which is not installed: "
                  "pip install -e '.[fast]'")


def require() -> None:
    """Raise RuntimeError with ``MISSING_REASON`` when numba is not installed."""
    if not AVAILABLE:
        raise RuntimeError(MISSING_REASON)


def njit(func):
    """Compile ``func`` with numba (no fastmath, cached), or return it unchanged without numba."""
    if _numba is None:
        return func
    return _numba.njit(cache=True, fastmath=False, nogil=True)(func)


if _numba is not None:
    import llvmlite.binding as _llvm
    from llvmlite import ir as _ir
    from numba.core import cgutils as _cgutils
    from numba.core import types as _types
    from numba.extending import intrinsic as _intrinsic

    _LIBM = ctypes.CDLL(ctypes.util.find_library("m"))
    _POW_SYMBOL = "smc_sitl_libm_pow"
    # libm's pow under a name of our own: LLVM knows ``pow`` and would rewrite pow(x, 2.0) as
    # x * x; it cannot rewrite a call it does not recognise. Registered at every import, so
    # cached machine code (which refers to the symbol by name) links in a new process.
    _llvm.add_symbol(_POW_SYMBOL, ctypes.cast(_LIBM.pow, ctypes.c_void_p).value)

    @_intrinsic
    def _libm_pow(typingctx, x, y):
        sig = _types.float64(_types.float64, _types.float64)

        def codegen(context, builder, signature, args):
            fnty = _ir.FunctionType(_ir.DoubleType(), [_ir.DoubleType(), _ir.DoubleType()])
            fn = _cgutils.get_or_insert_function(builder.module, fnty, _POW_SYMBOL)
            return builder.call(fn, args)

        return sig, codegen

    @njit
    def libm_pow(x: float, y: float) -> float:
        """x ** y as CPython computes it (libm's pow), never rewritten by the compiler."""
        return _libm_pow(float(x), float(y))
else:  # pragma: no cover
    def libm_pow(x: float, y: float) -> float:
        """x ** y as CPython computes it (libm's pow)."""
        return x ** y


@njit
def _split(x: float):
    """Dekker's split of x into hi + lo, each of 26 bits (CPython's dl_split)."""
    t = x * 134217729.0  # Veltkamp's constant, 2 ** 27 + 1
    hi = t - (t - x)
    return hi, x - hi


@njit
def _mul(x: float, y: float):
    """x * y as an exact hi + lo pair (Dekker's mul12; CPython's dl_mul without FMA)."""
    xh, xl = _split(x)
    yh, yl = _split(y)
    p = xh * yh
    q = xh * yl + xl * yh
    z = p + q
    return z, p - z + q + xl * yl


@njit
def _py_hypot(a: float, b: float) -> float:
    a = abs(a)
    b = abs(b)
    if math.isinf(a) or math.isinf(b):
        return math.inf
    if math.isnan(a) or math.isnan(b):
        return math.nan
    largest = max(a, b)
    if largest == 0.0:
        return largest
    _, exponent = math.frexp(largest)
    if exponent < -1023:  # subnormal: scale up first (ldexp(1, -e) would overflow)
        tiny = 2.2250738585072014e-308
        return tiny * _py_hypot(a / tiny, b / tiny)
    scale = math.ldexp(1.0, -exponent)
    csum = 1.0
    frac1 = 0.0
    frac2 = 0.0
    for x in (a, b):
        x *= scale  # lossless
        ph, pl = _mul(x, x)  # lossless square
        sh = csum + ph  # lossless sum (|csum| >= |ph|)
        sl = (csum - sh) + ph
        csum = sh
        frac1 += pl
        frac2 += sl
    h = math.sqrt(csum - 1.0 + (frac1 + frac2))
    ph, pl = _mul(-h, h)
    sh = csum + ph
    sl = (csum - sh) + ph
    csum = sh
    frac1 += pl
    frac2 += sl
    x = csum - 1.0 + (frac1 + frac2)
    h += x / (2.0 * h)  # differential correction
    return h / scale


if AVAILABLE:
    py_hypot = _py_hypot
    """math.hypot(a, b) as CPython 3.11 computes it (not libm's hypot), compiled."""
else:  # pragma: no cover
    py_hypot = math.hypot
