"""The in-process runner: plant and cascade at their rates, no sockets.

One attitude period is ``physics_hz // attitude_hz`` physics steps with the rotor commands held;
the cascade runs its position stage on its own divider. Samples are taken once per attitude
step, just before the controller acts, so the same sampling serves every transport.

With sensors and the ``eskf`` estimator (``[sensors]``, ``[estimator]``), each tick the plant's
sensors sample the true state (``sitl_plant.sensors``), the samples pass through the codec at the
wire's precision (``autopilot.codec.wire_roundtrip_frame``: float32, degE7, mm, cm/s, as over
UDP), the estimator takes them and the cascade flies on its estimate. A flight that starts on
the ground waits, rotors off, until the estimator is ready (PX4 refuses to arm before).
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from array import array
from dataclasses import dataclass
from typing import Callable

import numpy as np

from autopilot.codec import wire_roundtrip_frame
from autopilot.control.cascade import Cascade, CascadeOutput
from autopilot.estimation.onboard import error_record, errors_from_records, make_estimator
from autopilot.trajectory import Trajectory
from sitl_plant.dynamics import PlantState
from sitl_plant.plant import make_plant
from sitl_plant.scenario import Scenario
from sitl_plant.sensors import SensorSuite

SAMPLE_FIELDS = ("time_s", "position_m", "target_m", "eta_e", "q_e", "thrust_N", "torque_Nm",
                 "attitude", "on_ground", "rotor_N")
ESTIMATE_FIELDS = ("est_position_m", "est_attitude", "est_error_position_m",
                   "est_error_attitude_rad", "nees_position", "nees_attitude")
"""Added when the controller flies on the estimate: est_position_m (N,3) NED, est_attitude
(N,4), est_error_position_m (N,3) true − estimate, est_error_attitude_rad (N,3) δθ (body side),
nees_position (N,), nees_attitude (N,) (``autopilot.estimation.onboard.estimation_error``,
computed once the flight is over from each step's ``error_record``: the same floats)."""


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

    def append_estimate(self, estimate, record) -> None:
        """The estimate flown this step and what its error against the truth needs
        (``error_record``: the error itself, ``estimation_error``'s floats, is computed by
        ``arrays``, off the flight)."""
        r = self._rows
        if "est_position_m" not in r:
            r["est_position_m"], r["est_attitude"] = [], []
            self._error_records = array("d")
        r["est_position_m"].append(estimate.position_m)
        r["est_attitude"].append(estimate.attitude)
        self._error_records.extend(record)

    def arrays(self) -> dict[str, np.ndarray]:
        out = {k: _column(v) for k, v in self._rows.items()}
        if "est_position_m" in out:
            errors = list(errors_from_records(self._error_records,
                                              zip(self._rows["est_position_m"],
                                                  self._rows["est_attitude"])))
            out["est_error_position_m"] = _column([e[0] for e in errors])
            out["est_error_attitude_rad"] = _column([e[1] for e in errors])
            out["nees_position"] = _column([e[2] for e in errors])
            out["nees_attitude"] = _column([e[3] for e in errors])
        return out


def _column(rows: list) -> np.ndarray:
    """``np.asarray(rows, dtype=float)`` for a list of floats or of equal-length tuples: the same
    array, built from one flat run of floats (half the time for 10^4 tuples)."""
    if not rows or not isinstance(rows[0], tuple):
        return np.asarray(rows, dtype=float)
    width = len(rows[0])
    return np.fromiter(itertools.chain.from_iterable(rows), dtype=float,
                       count=width * len(rows)).reshape(len(rows), width)


@dataclass
class RunResult:
    scenario: Scenario
    samples: dict[str, np.ndarray]
    wall_time_s: float
    transport: str = "inprocess"
    compiled: str = ""
    """Which path flew it: "" the reference; "loop": the whole flight compiled (``sitl.fast_runner``); "kernels":
    this loop with the plant, the cascade and the estimator's predict compiled (a flight on the
    estimator). The same samples, bit for bit, whichever."""


def run_inprocess(scenario: Scenario, trajectory: Trajectory | None = None,
                  progress: Callable[[float], None] | None = None,
                  fast: bool | str = False) -> RunResult:
    """Fly ``scenario`` (with its own trajectory unless one is given) and return the samples.

    progress : called with the simulated time every simulated second, if given.
    fast : False, this module's loop (the reference); True, the compiled path, the same samples
    bit for bit: the whole flight as one compiled loop on the true state (``sitl.fast_runner``),
    this loop with the plant, the cascade and the estimator's predict compiled on the estimator,
    ValueError with the reason when neither can fly the scenario (another controller kind, a
    ``python`` disturbance); ``"auto"``, the compiled path when it can, else the reference.
    """
    trajectory = trajectory or scenario.trajectory()
    if fast not in (False, True, "auto"):
        raise ValueError(f"fast must be False, True or 'auto', got {fast!r}")
    kernels = False
    if fast:
        from sitl import fast_runner
        reason = fast_runner.supports(scenario, trajectory)
        if reason is None:
            samples, wall = fast_runner.fly_compiled(scenario, trajectory, progress)
            return RunResult(scenario=scenario, samples=samples, wall_time_s=wall,
                             compiled="loop")
        # on the estimator: this loop, with the plant, the cascade and the predict compiled
        if scenario.airframe.estimator == "eskf":
            reason = fast_runner.supports_kernels(scenario)
            kernels = reason is None
        if not kernels and fast is True:
            raise ValueError(f"scenario {scenario.name}: {reason}")
    plant = make_plant(scenario, fast=True) if kernels else make_plant(scenario)
    if kernels:
        from autopilot.control.cascade_kernels import FastCascade
        cascade = FastCascade(scenario.controller)
    else:
        cascade = Cascade(scenario.controller)
    cascade.reset(plant.state.vehicle_state())
    attitude_hz = scenario.controller.attitude_hz
    substeps = scenario.physics_steps_per_attitude_step
    steps = round(scenario.duration_s * attitude_hz)
    divider = cascade.position_divider
    log = SampleLog()
    setpoint = trajectory.setpoint(0.0)
    sensors = SensorSuite.from_config(scenario.sensors_config, attitude_hz,
                                      gravity_m_s2=scenario.vehicle.gravity_m_s2, fast=kernels)
    if sensors is not None:
        sensors.reset(plant.state)
    estimator = make_estimator(scenario.airframe, fast=kernels)
    flying = estimator is None
    # the GPS receiver's own error at each fix it measures (gps_err_rms_after_5s_m)
    gps = None if sensors is None else sensors.sensors.get("gps")
    gps_error, gps_error_time, last_error = [], [], None
    dt_s = 1.0 / attitude_hz
    start = time.perf_counter()
    for tick in range(steps + 1):
        time_s = tick / attitude_hz
        state = plant.state
        exact = trajectory.setpoint(time_s)
        if tick % divider == 0:
            setpoint = exact
        if estimator is None:
            flown = state.vehicle_state()
        else:
            time_usec = tick * 1_000_000 // attitude_hz
            frame = wire_roundtrip_frame(sensors.sample(tick, state), time_usec, dt_s)
            if gps is not None and gps.error_m is not last_error:
                last_error = gps.error_m
                gps_error.append(last_error)
                gps_error_time.append(time_s)
            estimator.check_timeouts(time_usec)
            estimator.on_frame(frame)
            flown = estimator.vehicle_state()
            if not flying and estimator.converged:
                flying = True  # ready to arm: from here on it flies (as an armed vehicle)
                cascade.reset(flown)
        out = cascade.step(tick, flown, setpoint)
        if not flying:  # waiting for the estimator: the rotors get nothing, and the log says so
            out = dataclasses.replace(out, rotor_thrust_N=(0.0, 0.0, 0.0, 0.0))
        log.append(time_s, state, exact.position_m, out)
        if estimator is not None:
            log.append_estimate(flown, error_record(estimator, state))
        if tick == steps:
            break
        plant.advance(out.rotor_thrust_N, substeps)
        if progress is not None and tick % attitude_hz == 0:
            progress(time_s)
    wall = time.perf_counter() - start
    samples = log.arrays()
    if gps is not None:
        samples["gps_error_time_s"] = np.asarray(gps_error_time, dtype=float)
        samples["gps_error_m"] = np.asarray(gps_error, dtype=float).reshape(-1, 3)
    return RunResult(scenario=scenario, samples=samples, wall_time_s=wall,
                     compiled="kernels" if kernels else "")
