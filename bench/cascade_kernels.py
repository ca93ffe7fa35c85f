"""µs per cascade step: the reference ``Cascade.step``, ``FastCascade.step`` (the drop-in, with
its Python wrapping) and the bare ``cascade_step`` kernel in a compiled loop, on the inputs of a
recorded flight; and the kernels' cold compile time (their numba cache deleted first).

    .venv/bin/python bench/cascade_kernels.py [--scenarios seed quad_x] [--seconds 4] [--cold]
"""

from __future__ import annotations

import argparse
import glob
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from autopilot.control import cascade_kernels as ck  # noqa: E402
from autopilot.control.cascade import Cascade  # noqa: E402
from autopilot.jit import njit  # noqa: E402


def record(name: str, seconds: float):
    """(scenario, [(tick, VehicleState, PositionSetpoint)]) of the reference in-process loop."""
    from sitl_plant.plant import make_plant
    from sitl_plant.scenario import load_scenario
    scenario = load_scenario(name)
    trajectory = scenario.trajectory()
    plant = make_plant(scenario)
    cascade = Cascade(scenario.controller)
    cascade.reset(plant.state.vehicle_state())
    hz = scenario.controller.attitude_hz
    steps = round(seconds * hz)
    setpoint = trajectory.setpoint(0.0)
    inputs = []
    for tick in range(steps):
        exact = trajectory.setpoint(tick / hz)
        if tick % cascade.position_divider == 0:
            setpoint = exact
        flown = plant.state.vehicle_state()
        inputs.append((tick, flown, setpoint))
        out = cascade.step(tick, flown, setpoint)
        for _ in range(scenario.physics_steps_per_attitude_step):
            plant.step(out.rotor_thrust_N)
    return scenario, inputs


@njit
def _loop(cstate, cparams, ticks, vss, sps, out, repeat):
    for _ in range(repeat):
        for k in range(ticks.shape[0]):
            ck.cascade_step(cstate, cparams, ticks[k], vss[k], sps[k], out)


def per_step_us(cascade_factory, scenario, inputs, repeat: int = 3) -> float:
    best = float("inf")
    for _ in range(repeat):
        cascade = cascade_factory(scenario.controller)
        cascade.reset(inputs[0][1])
        start = time.perf_counter()
        for tick, state, setpoint in inputs:
            cascade.step(tick, state, setpoint)
        best = min(best, time.perf_counter() - start)
    return best / len(inputs) * 1e6


def kernel_us(scenario, inputs, repeat: int = 20) -> float:
    ticks = np.array([t for t, _, _ in inputs], dtype=np.int64)
    vss = np.array([ck.vehicle_state_array(s) for _, s, _ in inputs])
    sps = np.array([ck.setpoint_array(p) for _, _, p in inputs])
    out = np.zeros(ck.N_OUT)
    best = float("inf")
    for _ in range(3):
        cparams, cstate = ck.cascade_arrays(scenario.controller)
        ck.cascade_reset(cstate, cparams, vss[0])
        _loop(cstate, cparams, ticks[:1], vss[:1], sps[:1], out, 1)  # compiled before timing
        start = time.perf_counter()
        _loop(cstate, cparams, ticks, vss, sps, out, repeat)
        best = min(best, time.perf_counter() - start)
    return best / (repeat * len(inputs)) * 1e6


COLD = """
import time
t0 = time.perf_counter()
from autopilot.control.cascade_kernels import FastCascade
from autopilot.control.types import VehicleState, PositionSetpoint
from sitl_plant.scenario import load_scenario
t1 = time.perf_counter()
for name in ("seed", "quad_x"):
    c = FastCascade(load_scenario(name).controller)
    c.reset(VehicleState())
    c.step(0, VehicleState(), PositionSetpoint())
t2 = time.perf_counter()
print(f"{t1 - t0:.2f} {t2 - t1:.2f}")
"""


def cold_compile_s() -> tuple[float, float, float]:
    """(import s, first steps s) with the kernels' cache deleted, then the same from the cache."""
    cache = ROOT / "autopilot" / "control" / "__pycache__"
    for f in glob.glob(str(cache / "cascade_kernels*.nb[ic]")):
        os.remove(f)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cold = subprocess.run([sys.executable, "-c", COLD], capture_output=True, text=True,
                          check=True, env=env, cwd=ROOT).stdout.split()
    warm = subprocess.run([sys.executable, "-c", COLD], capture_output=True, text=True,
                          check=True, env=env, cwd=ROOT).stdout.split()
    return float(cold[0]), float(cold[1]), float(warm[1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=["seed", "quad_x"])
    parser.add_argument("--seconds", type=float, default=4.0)
    parser.add_argument("--cold", action="store_true", help="also the cold compile time")
    args = parser.parse_args()
    print(f"{'scenario':<18}{'reference µs':>14}{'FastCascade µs':>16}{'kernel µs':>11}"
          f"{'ref/kernel':>12}")
    for name in args.scenarios:
        scenario, inputs = record(name, args.seconds)
        ref = per_step_us(Cascade, scenario, inputs)
        fast = per_step_us(ck.FastCascade, scenario, inputs)
        bare = kernel_us(scenario, inputs)
        print(f"{name:<18}{ref:>14.2f}{fast:>16.2f}{bare:>11.3f}{ref / bare:>12.0f}")
    if args.cold:
        imp, first, warm = cold_compile_s()
        print(f"cold compile: import {imp:.2f} s, first steps (seed + quad_x) {first:.2f} s; "
              f"from the cache: {warm:.2f} s")


if __name__ == "__main__":
    main()
