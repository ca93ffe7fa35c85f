"""The in-process runner's compiled path: the whole flight loop in one numba kernel.

``fly_compiled(scenario, trajectory)`` flies exactly what ``sitl.runner.run_inprocess`` flies
(the same loop: the trajectory's setpoint every attitude tick, the position stage's setpoint
held over its period, the cascade once per attitude step, the plant ``substeps`` physics steps
with the rotor commands held, one sample per attitude step taken before the controller acts),
with the plant, the cascade and the trajectory as compiled kernels:

- the plant: ``sitl_plant.dynamics_kernels`` (``plant_step``),
- the cascade: ``autopilot.control.cascade_kernels`` (``cascade_step``),
- the trajectory: ``autopilot.trajectory_kernels`` (``setpoint``).

The samples are bit for bit the reference's (tests/test_fast_path.py flies every golden
scenario on both paths and compares every array with ``np.array_equal``). ``supports`` names why
a scenario cannot take this path (sensors and an estimator, a controller kind other than the
SMC, a trajectory or disturbance without a kernel, numba not installed); ``run_inprocess(...,
fast=True)`` then raises with that reason, and ``fast="auto"`` flies the reference instead.

The loop runs in chunks of one simulated second, so ``progress`` is called as by the
reference, and Python is re-entered 1 in 500 attitude steps.
"""

from __future__ import annotations

import time

import numpy as np

from autopilot import jit
from autopilot import trajectory_kernels as tk
from autopilot.control import cascade_kernels as ck
from autopilot.control.cascade import Cascade
from sitl_plant import dynamics_kernels as pk
from sitl_plant.plant import make_plant

# the sample row, one per attitude step: the SampleLog fields, flattened
C_TIME = 0
C_POSITION = 1      # (3,)
C_TARGET = 4        # (3,)
C_ETA_E = 7         # (3,)
C_Q_E = 10
C_THRUST = 11
C_TORQUE = 12       # (3,)
C_ATTITUDE = 15     # (4,)
C_ON_GROUND = 19
C_ROTORS = 20       # (4,)
N_COLUMNS = 24

COLUMNS = {"time_s": (C_TIME, 0), "position_m": (C_POSITION, 3), "target_m": (C_TARGET, 3),
           "eta_e": (C_ETA_E, 3), "q_e": (C_Q_E, 0), "thrust_N": (C_THRUST, 0),
           "torque_Nm": (C_TORQUE, 3), "attitude": (C_ATTITUDE, 4),
           "on_ground": (C_ON_GROUND, 0), "rotor_N": (C_ROTORS, 4)}
"""SampleLog field -> (first column, width; 0 for a scalar column)."""


def supports_kernels(scenario) -> str | None:
    """None when the plant and the cascade of ``scenario`` both have kernels (``FastPlant``,
    ``FastCascade``; the estimator's predict always has one), else why not: what a flight on the
    estimator, which the compiled loop does not fly, needs to fly its parts compiled."""
    if not jit.AVAILABLE:
        return jit.MISSING_REASON
    return pk.supports(scenario) or ck.supports(scenario.controller)


def supports(scenario, trajectory=None) -> str | None:
    """None when the compiled loop can fly ``scenario`` (with ``trajectory``), else why not."""
    if not jit.AVAILABLE:
        return jit.MISSING_REASON
    if scenario.airframe.estimator == "eskf":
        return ("the compiled loop flies on the true state; a flight on the onboard estimator "
                "takes the reference path")
    for reason in (pk.supports(scenario), ck.supports(scenario.controller),
                   tk.supports(trajectory if trajectory is not None else scenario.trajectory())):
        if reason is not None:
            return reason
    return None


@jit.njit
def _vehicle_state(ps, vs):
    """The plant's true state as the cascade's (13,) vector: p (3), v (3), Q (4), Ω (3)."""
    for i in range(3):
        vs[i] = ps[pk.S_POS + i]
        vs[3 + i] = ps[pk.S_VEL + i]
        vs[10 + i] = ps[pk.S_RATE + i]
    for i in range(4):
        vs[6 + i] = ps[pk.S_ATT + i]


@jit.njit
def _fly(ps, pparams, cs, cparams, tparams, first_tick, end_tick, steps, substeps, divider,
         attitude_hz, held, rows):
    """Attitude ticks [first_tick, end_tick) of a flight of ``steps`` + 1 ticks; ``held`` is
    the position stage's setpoint (10,), carried between chunks; rows[tick] gets the sample."""
    vs = np.empty(13)
    exact = np.empty(tk.N_SETPOINT)
    out = np.empty(ck.N_OUT)
    for tick in range(first_tick, end_tick):
        time_s = tick / attitude_hz
        tk.setpoint(tparams, time_s, exact)
        if tick % divider == 0:
            for i in range(tk.N_SETPOINT):
                held[i] = exact[i]
        _vehicle_state(ps, vs)
        ck.cascade_step(cs, cparams, tick, vs, held, out)
        row = rows[tick]
        row[C_TIME] = time_s
        for i in range(3):
            row[C_POSITION + i] = ps[pk.S_POS + i]
            row[C_TARGET + i] = exact[tk.SP_POSITION + i]
            row[C_ETA_E + i] = out[ck.O_ERROR + i]
            row[C_TORQUE + i] = out[ck.O_TORQUE + i]
        row[C_Q_E] = out[ck.O_ERROR + 3]
        row[C_THRUST] = out[ck.O_THRUST]
        for i in range(4):
            row[C_ATTITUDE + i] = ps[pk.S_ATT + i]
            row[C_ROTORS + i] = out[ck.O_ROTORS + i]
        row[C_ON_GROUND] = ps[pk.S_ON_GROUND]
        if tick == steps:
            break
        c0 = out[ck.O_ROTORS]
        c1 = out[ck.O_ROTORS + 1]
        c2 = out[ck.O_ROTORS + 2]
        c3 = out[ck.O_ROTORS + 3]
        for _ in range(substeps):
            pk.plant_step(ps, pparams, c0, c1, c2, c3)


def fly_compiled(scenario, trajectory=None, progress=None) -> tuple[dict[str, np.ndarray], float]:
    """(samples, wall_time_s) of ``scenario``'s flight on the compiled path: the samples as
    ``SampleLog.arrays()`` gives them (fields and shapes), the wall time of the flight loop
    alone (as the reference's: setup, compilation and the loading of cached machine code are
    not in it). ValueError with the reason when ``supports`` refuses the scenario."""
    reason = supports(scenario, trajectory)
    if reason is not None:
        raise ValueError(reason)
    trajectory = trajectory if trajectory is not None else scenario.trajectory()
    plant = make_plant(scenario)
    pparams, ps = pk.plant_arrays(plant)
    cparams, cs = ck.cascade_arrays(scenario.controller)
    vs = np.empty(13)
    _vehicle_state(ps, vs)
    ck.cascade_reset(cs, cparams, vs)
    tparams = tk.trajectory_params(trajectory)
    attitude_hz = scenario.controller.attitude_hz
    substeps = scenario.physics_steps_per_attitude_step
    steps = round(scenario.duration_s * attitude_hz)
    divider = Cascade(scenario.controller).position_divider
    rows = np.zeros((steps + 1, N_COLUMNS))
    held = np.empty(tk.N_SETPOINT)
    tk.setpoint(tparams, 0.0, held)  # the reference's setpoint before the first tick
    # compile, or load the cached machine code, before the clock starts (an empty chunk)
    _fly(ps, pparams, cs, cparams, tparams, 0, 0, steps, substeps, divider, attitude_hz, held,
         rows)
    chunk = attitude_hz  # one simulated second: progress as the reference reports it
    start = time.perf_counter()
    for first in range(0, steps + 1, chunk):
        end = min(first + chunk, steps + 1)
        _fly(ps, pparams, cs, cparams, tparams, first, end, steps, substeps, divider,
             attitude_hz, held, rows)
        if progress is not None and first < steps:
            progress(first / attitude_hz)
    wall_s = time.perf_counter() - start
    samples = {}
    for name, (col, width) in COLUMNS.items():
        samples[name] = rows[:, col].copy() if width == 0 else rows[:, col:col + width].copy()
    return samples, wall_s


def warm_up() -> float:
    """Compile every kernel of the fast path (or load its cached machine code) and return the
    wall time it took (s). A cold machine pays this once (numba's cache in ``__pycache__``);
    the test suite calls it once before its workers start (tests/conftest.py), so they load
    the machine code instead of each compiling it."""
    from sitl_plant.scenario import load_scenario
    start = time.perf_counter()
    if not jit.AVAILABLE:
        return 0.0
    for name in ("seed", "quad_x"):
        scenario = load_scenario(name, {"duration_s": 0.01})
        fly_compiled(scenario)
        plant = pk.make_fast_plant(scenario)
        plant.advance((1.0, 1.0, 1.0, 1.0), 2)
        pk.plant_run(plant.arrays_state.copy(), plant.arrays_params,
                     np.ones((1, 4)), 1)
    # the drop-ins and the estimator's predict: a flight on sensors with its kernels
    from sitl.runner import run_inprocess
    run_inprocess(load_scenario("seed_gps", {"duration_s": 0.05}), fast=True)
    # the lockstep pair's message kernels (sitl-plant --fast, autopilot --fast): their
    # constructors call them once
    from autopilot.codec import Codec
    from autopilot.codec_kernels import SensorDecodeKernel, StateDatagramKernel, StateDecodeKernel
    StateDatagramKernel(Codec(1, 1), range(16))
    StateDecodeKernel()
    SensorDecodeKernel()
    return time.perf_counter() - start
