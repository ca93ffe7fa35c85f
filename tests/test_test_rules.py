"""The suite's own rules: under CI=true a missing test dependency fails the run instead of
skipping (a broken MAVSDK or MAVProxy wheel must not turn CI green with those flights
untested); on a developer's machine it skips, as before.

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
