"""numba's cache and the files a kernel depends on (autopilot.jit's ``dependency_stamp``).

numba checks a cached kernel against the kernel's own source file only. A kernel that reads a
constant of another module, or calls a kernel of another file, kept the old machine code when
only that other file changed. These tests edit such a dependency between two processes and
check that the second one computes with the new value.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from autopilot import jit

pytestmark = pytest.mark.skipif(not jit.AVAILABLE, reason=jit.MISSING_REASON)

ROOT = Path(__file__).resolve().parent.parent
CALL_TIMEOUT_S = 120.0


KERNEL = textwrap.dedent("""
    from autopilot.jit import njit
    from jitdep import consts
    from jitdep.helpers import shift

    _SCALE = consts.SCALE


    @njit
    def f(x):
        return shift(x * _SCALE)
    """)


def _consts(scale: float) -> str:
    return f"SCALE = {scale!r}\n"


def _helpers(offset: float) -> str:
    return textwrap.dedent(f"""
        from autopilot.jit import njit


        @njit
        def shift(x):
            return x + {offset!r}
        """)


def _package(tmp_path: Path, scale: float, offset: float) -> Path:
    """A package of a constant's module, a kernel module of its own, and a kernel module
    (``kern.f``) that reads the constant and calls the other kernel. Only the dependencies are
    edited afterwards (``_write``): the kernel's own file keeps its bytes and its mtime, so
    numba's own stamp of it (a content hash here, the mtime in older numba) stays fresh."""
    pkg = tmp_path / "jitdep"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "consts.py").write_text(_consts(scale))
    (pkg / "helpers.py").write_text(_helpers(offset))
    (pkg / "kern.py").write_text(KERNEL)
    return pkg


def _run(tmp_path: Path) -> tuple[float, int]:
    """f(1.0) in a fresh process, and how many times it was compiled there (0: from the
    cache). The process announces its compiles (``jit.announce_compiles``): checked to say
    so exactly when it compiled."""
    code = ("from autopilot import jit; jit.announce_compiles('probe'); "
            "import jitdep.kern as k; v = k.f(1.0); "
            "print(v, len(k.f.stats.cache_misses))")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path), str(ROOT)]))
    env.pop("NUMBA_DISABLE_CACHE", None)
    lines = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                           text=True, timeout=CALL_TIMEOUT_S, check=True).stdout.splitlines()
    value, misses = lines[-1].split()
    notices = [line for line in lines[:-1] if line.startswith("probe: --fast: compiling")]
    assert len(notices) == (1 if int(misses) else 0), lines
    assert len(lines) == 1 + len(notices), lines
    return float(value), int(misses)


def test_an_edited_constant_or_called_kernel_in_another_file_is_compiled_afresh(tmp_path):
    pkg = _package(tmp_path, 2.0, 0.5)
    kernel_stat = (pkg / "kern.py").stat()
    assert _run(tmp_path) == (2.5, 1)         # compiled, and cached
    assert _run(tmp_path) == (2.5, 0)         # loaded from the cache
    (pkg / "consts.py").write_text(_consts(3.0))      # the constant's module edited
    assert _run(tmp_path) == (3.5, 1)
    (pkg / "helpers.py").write_text(_helpers(0.25))   # the called kernel's module edited
    assert _run(tmp_path) == (3.25, 1)
    assert _run(tmp_path) == (3.25, 0)
    assert (pkg / "kern.py").stat().st_mtime_ns == kernel_stat.st_mtime_ns  # never touched


def test_the_project_kernels_depend_on_the_modules_whose_constants_they_freeze():
    import autopilot.estimation.eskf_kernels  # noqa: F401 - imported for its module
    import sitl_plant.sensor_kernels  # noqa: F401
    files = {Path(p).relative_to(ROOT).as_posix()
             for p in jit.dependency_files("autopilot.estimation.eskf_kernels")}
    assert {"autopilot/estimation/eskf.py", "autopilot/quaternion_kernels.py",
            "autopilot/jit.py"} <= files
    assert "autopilot/estimation/eskf_kernels.py" not in files  # numba's own stamp covers it
    # the kernels a kernel calls from another file, and what those depend on in turn
    assert {Path(p).relative_to(ROOT).as_posix()
            for p in jit.dependency_files("sitl_plant.sensor_kernels")} == {
        "autopilot/jit.py", "autopilot/quaternion_kernels.py"}
