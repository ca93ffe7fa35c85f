"""The package layout: three programs and what runs them, imports one way.

``sitl`` (what runs them) may import the other three; ``autopilot`` imports none of them;
``sitl_plant`` uses the autopilot's link layer and description (``autopilot.*``) but not the
ground station or ``sitl``; ``gcs_tools`` uses the autopilot's link layer only. Every import is
checked, the ones inside functions too.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("autopilot", "sitl_plant", "gcs_tools", "sitl")
FORBIDDEN = {
    "autopilot": {"sitl_plant", "gcs_tools", "sitl"},
    "sitl_plant": {"gcs_tools", "sitl"},
    "gcs_tools": {"sitl_plant", "sitl"},
    "sitl": set(),
}


def imported_packages(path: Path) -> set[tuple[str, int]]:
    """(top-level package, line) of every absolute import in ``path``."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found |= {(a.name.split(".")[0], node.lineno) for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add((node.module.split(".")[0], node.lineno))
    return found


def test_the_checker_sees_imports_inside_functions(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("import os\n\ndef f():\n    from sitl.runner import run_inprocess\n")
    assert ("sitl", 4) in imported_packages(f)


@pytest.mark.parametrize("package", PACKAGES)
def test_imports_run_one_way(package):
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for name, line in imported_packages(path):
            if name in FORBIDDEN[package]:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
    assert not bad, "\n".join(bad)


def test_the_autopilot_reads_its_description_without_the_plant():
    """The autopilot's own reader gives it the vehicle model, gains and estimator, and loading it
    (and the process module) pulls in nothing of sitl_plant, gcs_tools or sitl."""
    code = ("import sys; import autopilot.process as p; from autopilot.airframe import load_airframe;"
            "a = load_airframe('ground'); "
            "print(a.controller.mass_kg, a.estimator, a.link_thrust_scale_N); "
            "print(sorted({m.split('.')[0] for m in sys.modules} & "
            "{'sitl_plant', 'gcs_tools', 'sitl'}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                         check=True).stdout.split("\n")
    mass, kind, scale = out[0].split()
    assert float(mass) > 0 and kind == "eskf" and float(scale) > 0
    assert out[1] == "[]"


def test_the_plant_and_the_autopilot_read_one_file_the_same_way():
    from autopilot.airframe import load_airframe
    from sitl_plant.scenario import load_scenario
    overrides = {"vehicle": {"thrust_max_N": 20.0}, "controller": {"k1": 3.0}}
    airframe = load_airframe("quad_x", overrides)
    scenario = load_scenario("quad_x", overrides)
    assert scenario.airframe == airframe
    assert scenario.controller.k1 == 3.0
    # the plant builds the weaker rotor; the controller keeps the file's model; the link's
    # commands are fractions of the rotor flown
    assert scenario.vehicle.thrust_max_N == 20.0 == airframe.link_thrust_scale_N
    assert airframe.controller.rotor_thrust_max_N == airframe.model_vehicle.thrust_max_N != 20.0
