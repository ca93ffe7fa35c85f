"""The in-process runner: plant and cascade at their rates, no sockets.

One attitude period is ``physics_hz // attitude_hz`` physics steps with the rotor commands held;
the cascade runs its position stage on its own divider. Samples are taken once per attitude
step, just before the controller acts, so the same sampling serves every transport.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from autopilot.control.cascade import Cascade, CascadeOutput
from autopilot.trajectory import Trajectory
from sitl_plant.actuators import make_actuators
from sitl_plant.dynamics import Plant, PlantState
from sitl_plant.scenario import Scenario

SAMPLE_FIELDS = ("time_s", "position_m", "target_m", "eta_e", "q_e", "thrust_N", "torque_Nm",
                 "attitude", "on_ground", "rotor_N")


class SampleLog:
    """Samples of a run, one per attitude step, appended as plain floats and turned into
    arrays at the end. Arrays: time_s (N,), position_m (N,3) NED, target_m (N,3) p_d(t) NED,
    eta_e (N,3), q_e (N,), thrust_N (N,) u1, torque_Nm (N,3) τ, attitude (N,4), on_ground (N,),
    rotor_N (N,4) the rotor commands sent (PX4's order)."""

    def __init__(self) -> None:
        self._rows: dict[str, list] = {k: [] for k in SAMPLE_FIELDS}

    def append(self, time_s: float, plant: PlantState, target_m, out: CascadeOutput) -> None:
        r = self._rows
        r["time_s"].append(time_s)
        r["position_m"].append(plant.position_m)
        r["target_m"].append(target_m)
        err = out.attitude.error
        r["eta_e"].append(err[:3])
        r["q_e"].append(err[3])
        r["thrust_N"].append(out.thrust_N)
        r["torque_Nm"].append(out.torque_Nm)
        r["attitude"].append(plant.attitude)
        r["on_ground"].append(plant.on_ground)
        r["rotor_N"].append(out.rotor_thrust_N)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v, dtype=float) for k, v in self._rows.items()}


@dataclass
class RunResult:
    scenario: Scenario
    samples: dict[str, np.ndarray]
    wall_time_s: float
    transport: str = "inprocess"


def make_plant(scenario: Scenario) -> Plant:
    plant = Plant(scenario.vehicle, make_actuators(scenario.actuator, scenario.vehicle),
                  scenario.physics_hz, scenario.disturbance(), scenario.ground_z_m,
                  scenario.tip_over_deg)
    init = scenario.initial
    plant.reset(init.position_m, init.velocity_m_s, init.attitude, init.body_rate_rad_s)
    return plant


def run_inprocess(scenario: Scenario, trajectory: Trajectory | None = None,
                  progress: Callable[[float], None] | None = None) -> RunResult:
    """Fly ``scenario`` (with its own trajectory unless one is given) and return the samples.

    progress : called with the simulated time every simulated second, if given.
    """
    trajectory = trajectory or scenario.trajectory()
    plant = make_plant(scenario)
    cascade = Cascade(scenario.controller)
    cascade.reset(plant.state.vehicle_state())
    attitude_hz = scenario.controller.attitude_hz
    substeps = scenario.physics_steps_per_attitude_step
    steps = round(scenario.duration_s * attitude_hz)
    divider = cascade.position_divider
    log = SampleLog()
    setpoint = trajectory.setpoint(0.0)
    start = time.perf_counter()
    for tick in range(steps + 1):
        time_s = tick / attitude_hz
        state = plant.state
        exact = trajectory.setpoint(time_s)
        if tick % divider == 0:
            setpoint = exact
        out = cascade.step(tick, state.vehicle_state(), setpoint)
        log.append(time_s, state, exact.position_m, out)
        if tick == steps:
            break
        rotors = out.rotor_thrust_N
        for _ in range(substeps):
            plant.step(rotors)
        if progress is not None and tick % attitude_hz == 0:
            progress(time_s)
    wall = time.perf_counter() - start
    return RunResult(scenario=scenario, samples=log.arrays(), wall_time_s=wall)
