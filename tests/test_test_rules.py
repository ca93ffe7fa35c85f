"""The suite's own rules: under CI=true a missing test dependency fails the run instead of
skipping (a broken MAVSDK or MAVProxy wheel must not turn CI green with those flights
untested); on a developer's machine it skips, as before. And the processes the suite starts run
numpy's BLAS on one thread (``tests/conftest.py``: ``SINGLE_THREADED_BLAS``).

The check runs pytest as a subprocess on ``tests/test_mavsdk.py`` with a stand-in ``mavsdk``
package first on the path whose import fails, as a broken wheel's would.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
TIMEOUT_S = 120.0


def collect_mavsdk_module(tmp_path, ci: bool) -> subprocess.CompletedProcess:
    broken = tmp_path / "broken"
    (broken / "mavsdk").mkdir(parents=True)
    (broken / "mavsdk" / "__init__.py").write_text(
        'raise ImportError("a broken wheel (stand-in for the test)")\n')
    env = {k: v for k, v in os.environ.items() if k not in ("CI", "PYTEST_ADDOPTS")}
    env["PYTHONPATH"] = os.pathsep.join([str(broken), str(REPO)])
    if ci:
        env["CI"] = "true"
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           "-p", "no:xdist", "--collect-only", "tests/test_mavsdk.py"],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=TIMEOUT_S)


def test_under_ci_a_missing_test_dependency_fails_the_run(tmp_path):
    out = collect_mavsdk_module(tmp_path, ci=True)
    assert out.returncode not in (0, 5), out.stdout + out.stderr  # 5: nothing collected
    assert "CI=true and a test dependency is missing" in out.stdout, out.stdout
    assert "broken wheel" in out.stdout


def test_outside_ci_a_missing_test_dependency_skips(tmp_path):
    out = collect_mavsdk_module(tmp_path, ci=False)
    assert out.returncode in (0, 5), out.stdout + out.stderr
    assert "SKIPPED" in out.stdout and "error" not in out.stdout.lower(), out.stdout


BLAS_THREADS = """
import os
import numpy
print(os.environ.get("OPENBLAS_NUM_THREADS"), len(os.listdir("/proc/self/task")))
"""


def test_a_process_the_suite_starts_imports_numpy_without_a_blas_worker():
    """Unpinned, with the environment the suite gives its children: OPENBLAS_NUM_THREADS=1 and
    one thread after ``import numpy`` (without it, OpenBLAS starts a spinning worker per other
    CPU the process may use)."""
    out = subprocess.run([sys.executable, "-c", BLAS_THREADS], capture_output=True, text=True,
                         timeout=TIMEOUT_S, check=True)
    assert out.stdout.split() == ["1", "1"], out.stdout + out.stderr
