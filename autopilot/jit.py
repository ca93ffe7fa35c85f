"""The compiled fast path's one switch: numba when it is installed, plain Python when not.

Kernels (``sitl_plant.dynamics_kernels``, ``autopilot.control.cascade_kernels``,
``autopilot.estimation.eskf_kernels`` and the other ``*_kernels`` modules) are ordinary Python
functions of floats and float64 arrays, decorated with ``njit``. With numba (``pip install
'.[fast]'``) they are compiled to machine code; without it the decorator returns them unchanged
and they run as Python (slowly, but the same numbers), so the code has one form.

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
run on a machine pays the compilation (seconds); later processes load it. numba takes that code
as fresh while the kernel's own file is unchanged; ``njit`` adds the files of the project modules
the kernel's module imports to that check (``dependency_stamp``), since a kernel freezes their
constants and inlines their kernels: an edit of any of them compiles it afresh.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import hashlib
import importlib.util
import math
import re
import sys
from pathlib import Path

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
    """Compile ``func`` with numba (no fastmath, cached), or return it unchanged without numba.
    Its cached machine code is kept only while its module and the project modules that module
    imports are unchanged (``dependency_stamp``)."""
    if _numba is None:
        return func
    kernel = _numba.njit(cache=True, fastmath=False, nogil=True)(func)
    _stamp_cache(kernel, func.__module__)
    return kernel


COMPILING_LINE = "--fast: compiling the kernels"
"""What ``announce_compiles`` prints (after the process's name) when a compile starts: a
supervisor waiting for the process to come up gives it ``sitl.supervisor.COMPILE_TIMEOUT_S``
from then instead of its start-up timeout."""

_ANNOUNCER = None  # announce_compiles' listener, one per process


def announce_compiles(prefix: str) -> None:
    """Print one line (``prefix``: the process's name) when this process first compiles a
    kernel rather than loading it from numba's cache: a machine's first run of the fast path
    (or the first after an edit of a kernel or of what it reads) compiles for tens of seconds
    before the flight starts, and says so instead of looking stuck. Nothing without numba, and
    nothing when every kernel comes from the cache. A second call only changes the prefix."""
    global _ANNOUNCER
    if _numba is None:
        return
    from numba.core import event

    class _FirstCompile(event.Listener):
        said = False  # (never unregistered: numba iterates over its listeners as it calls them)

        def __init__(self, name: str) -> None:
            self.name = name

        def on_start(self, ev) -> None:
            if self.said:
                return
            self.said = True
            print(f"{self.name}: {COMPILING_LINE} (the first run on this machine, "
                  "or the first since a kernel's source changed: tens of seconds; numba keeps "
                  "the machine code in __pycache__ for the next runs)", flush=True)

        def on_end(self, ev) -> None:
            pass

    if _ANNOUNCER is None:
        _ANNOUNCER = _FirstCompile(prefix)
        event.register("numba:compile", _ANNOUNCER)
    _ANNOUNCER.name = prefix


# --- the cache's freshness --------------------------------------------------------------------
# numba checks a cached kernel against its own source file only. A kernel reads other modules'
# constants as compile-time constants (eskf's H entries, codec's message ids) and inlines the
# kernels it calls from other files (quaternion_kernels'), so an edit of one of those left the
# machine code of the old one in the cache. Each kernel's cache stamp therefore also covers the
# project modules its module imports: the file of each one, and for one that defines kernels of
# its own, what it imports in turn.

PROJECT_PACKAGES = ("autopilot", "sitl_plant", "sitl", "gcs_tools")
"""The top-level packages whose modules count as a kernel's dependencies (with the kernel's
own top-level package)."""

_DEPENDENCY_STAMPS: dict[str, str] = {}
_IMPORT = re.compile(r"^[ \t]*(?:from[ \t]+(\.*[\w.]*)[ \t]+import[ \t]+(\([^)]*\)|[^\n#]*)"
                     r"|import[ \t]+([^\n#]+))", re.MULTILINE)
_IMPORTS: dict[str, frozenset[str]] = {}


def _imported_modules(module_name: str, path: str) -> frozenset[str]:
    """The dotted names of the modules ``path`` (module ``module_name``) imports anywhere in
    it, as written: ``import a.b`` -> a.b; ``from a import b`` -> a, and a.b (which may be a
    module). Read from the import statements' text (a parse of the whole file costs ten times
    as much at every process's start)."""
    found = _IMPORTS.get(path)
    if found is not None:
        return found
    package = module_name if Path(path).name == "__init__.py" else module_name.rpartition(".")[0]
    names: set[str] = set()
    for match in _IMPORT.finditer(Path(path).read_text(encoding="utf-8")):
        source, imported, plain = match.groups()
        if plain is not None:
            names.update(part.split()[0] for part in plain.split(",") if part.strip())
            continue
        level = len(source) - len(source.lstrip("."))
        base = source[level:]
        if level:
            anchor = package.rsplit(".", level - 1)[0] if level > 1 else package
            base = f"{anchor}.{base}" if base else anchor
        names.add(base)
        names.update(f"{base}.{part.split()[0]}" for part in imported.strip("()").split(",")
                     if part.strip())
    found = _IMPORTS[path] = frozenset(names)
    return found


def _module_file(name: str) -> str | None:
    """The source file of module ``name``, or None (not a module, or not a .py file)."""
    module = sys.modules.get(name)
    path = getattr(module, "__file__", None) if module is not None else None
    if path is None:
        try:
            spec = importlib.util.find_spec(name)
        except (ImportError, ValueError):
            return None
        path = spec.origin if spec is not None else None
    return path if path is not None and path.endswith(".py") else None


def dependency_files(module_name: str) -> list[str]:
    """The source files a kernel of module ``module_name`` depends on beyond its own: each
    project module it imports, and for one that defines kernels (its source says ``njit``) what
    that one imports in turn. Sorted, without ``module_name``'s own file."""
    own = _module_file(module_name)
    if own is None:
        return []
    packages = set(PROJECT_PACKAGES) | {module_name.partition(".")[0]}
    files: set[str] = set()
    todo = [(module_name, own)]
    seen = {module_name}
    while todo:
        name, path = todo.pop()
        for dep in sorted(_imported_modules(name, path)):
            if dep in seen or dep.partition(".")[0] not in packages:
                continue
            seen.add(dep)
            dep_path = _module_file(dep)
            if dep_path is None or dep_path == own:
                continue
            files.add(dep_path)
            if "njit" in Path(dep_path).read_text(encoding="utf-8"):
                todo.append((dep, dep_path))
    return sorted(files)


def dependency_stamp(module_name: str) -> str:
    """A digest of the names and contents of ``dependency_files(module_name)``, computed once
    per process (about 5 ms for every kernel module of the project)."""
    stamp = _DEPENDENCY_STAMPS.get(module_name)
    if stamp is None:
        digest = hashlib.sha256()
        for path in dependency_files(module_name):
            digest.update(Path(path).name.encode() + b"\0" + Path(path).read_bytes() + b"\0")
        stamp = _DEPENDENCY_STAMPS[module_name] = digest.hexdigest()
    return stamp


def _stamp_cache(kernel, module_name: str) -> None:
    """Make ``kernel``'s cache index carry ``dependency_stamp`` beside numba's own stamp of the
    kernel's file: numba then takes a cached kernel as stale when either changed, and compiles
    it afresh (tests/test_jit_cache.py edits a dependency and checks)."""
    cache_file = getattr(getattr(kernel, "_cache", None), "_cache_file", None)
    if cache_file is None or not hasattr(cache_file, "_source_stamp"):
        return  # caching off (NUMBA_DISABLE_CACHE...) or a numba whose cache we do not know
    try:
        stamp = dependency_stamp(module_name)
    except (OSError, UnicodeDecodeError):
        return
    cache_file._source_stamp = (cache_file._source_stamp, stamp)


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
