"""The compiled SMC cascade (autopilot/control/cascade_kernels.py) against the reference Cascade,
bit for bit: random states and setpoints (large errors that saturate the allocator and trip the
governor's modes), whole flights of the golden scenarios (the reference in-process loop, plant +
Cascade, with FastCascade fed the same (tick, state, setpoint) at every tick), and a PARAM_SET
(configure) in the middle of a flight.

Every comparison is ``==`` on the floats (``CascadeOutput`` dataclass equality: tuples of
floats, element by element) plus a bitwise check of the output floats (tells −0.0 from 0.0).
"""

from __future__ import annotations

import dataclasses
import math
import os
import random
import struct
import zlib

import numpy as np
import pytest

from autopilot.control import cascade_kernels as ck
from autopilot.control.cascade import Cascade, ControllerConfig
from autopilot.control.envelope import GovernorMode
from autopilot.control.types import AttitudeLaw, PositionSetpoint, VehicleState
from autopilot.quaternion import from_euler_zyx

FLIGHTS = ("seed", "quad_x", "seed_printed_law", "ground_truth", "seed_no_rate_ff", "calm",
           "ground", "seed_ground")
FLIGHT_S = float(os.environ.get("FAST_CASCADE_FLIGHT_S", "0"))
"""Simulated seconds of each flight here; 0 (the default): the scenario's whole duration (20 s:
2-3 s of wall time each on an idle core, 16 s for the eight). FAST_CASCADE_FLIGHT_S=3 shortens
them; ``ground`` then only waits for its estimator (rotors off, the cascade stepped on the
estimate all the same): it arms after about 10 s (the ESKF's 10 s GPS check)."""


def _bits(values) -> list[bytes]:
    out = []
    for v in values:
        if isinstance(v, tuple):
            out.extend(_bits(v))
        elif isinstance(v, (bool,)):
            out.append(bytes([v]))
        elif isinstance(v, float):
            out.append(struct.pack("<d", v))
    return out


def _fields(out) -> list:
    """Every float of a CascadeOutput, in a fixed order (for the bitwise comparison)."""
    vals = [out.rotor_thrust_N, out.thrust_N, out.torque_Nm, out.desired_attitude,
            out.position_updated, out.saturated,
            dataclasses.astuple(out.reference), dataclasses.astuple(out.position),
            dataclasses.astuple(out.attitude)]
    if out.setpoint is not None:
        vals.append(dataclasses.astuple(out.setpoint))
    return vals


def assert_same(want, got, where="") -> None:
    if want != got:
        diff = [f.name for f in dataclasses.fields(want)
                if getattr(want, f.name) != getattr(got, f.name)]
        raise AssertionError(f"{where}: fields differ: {diff}\nwant {want}\ngot  {got}")
    assert _bits(_fields(want)) == _bits(_fields(got)), f"{where}: signed zeros differ"


def assert_same_lean(want, lean, where="") -> None:
    """``FastCascade.step_lean``'s output reads as the reference's ``CascadeOutput``: every
    attribute equal, bit for bit, its attitude output built once."""
    for f in dataclasses.fields(want):
        assert getattr(lean, f.name) == getattr(want, f.name), f"{where}: {f.name} differs"
    assert lean.attitude is lean.attitude
    assert lean.attitude_error == want.attitude_error == want.attitude.error
    assert _bits(_fields(want)) == _bits(_fields(lean)), f"{where}: signed zeros differ"
    assert_same(want, lean.full(), where)


def _config(**changes) -> ControllerConfig:
    from sitl_plant.scenario import load_scenario
    base = load_scenario(changes.pop("scenario", "quad_x")).controller
    return dataclasses.replace(base, **changes)


def test_supports_names_the_kinds_it_does_not_compile():
    assert ck.supports(_config()) is None
    for kind in ("geometric", "px4", "smc_dob"):
        reason = ck.supports(_config(kind=kind))
        assert reason and kind in reason
        with pytest.raises(ValueError):
            ck.FastCascade(_config(kind=kind))


def test_wrap_is_pythons_float_modulo():
    rng = random.Random(3)
    values = [0.0, -0.0, math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 1e-300, -1e-300]
    values += [rng.uniform(-50.0, 50.0) for _ in range(2000)]
    from autopilot.control.envelope import _wrap
    for v in values:
        assert ck._wrap(v).hex() == _wrap(v).hex(), v


def _random_state(rng: random.Random, scale: float) -> VehicleState:
    q = from_euler_zyx(rng.uniform(-1.2, 1.2) * scale, rng.uniform(-1.2, 1.2) * scale,
                       rng.uniform(-math.pi, math.pi))
    return VehicleState(position_m=tuple(rng.gauss(0.0, 3.0 * scale) for _ in range(3)),
                        velocity_m_s=tuple(rng.gauss(0.0, 3.0 * scale) for _ in range(3)),
                        attitude=q,
                        body_rate_rad_s=tuple(rng.gauss(0.0, 2.0 * scale) for _ in range(3)))


def _random_setpoint(rng: random.Random, scale: float) -> PositionSetpoint:
    return PositionSetpoint(position_m=tuple(rng.gauss(0.0, 3.0 * scale) for _ in range(3)),
                            velocity_m_s=tuple(rng.gauss(0.0, 4.0 * scale) for _ in range(3)),
                            acceleration_m_s2=tuple(rng.gauss(0.0, 6.0 * scale)
                                                    for _ in range(3)),
                            yaw_rad=rng.uniform(-math.pi, math.pi))


CONFIGS = {
    "seed": dict(scenario="seed"),
    "printed": dict(scenario="seed", attitude_law=AttitudeLaw.PRINTED),
    "no_ff": dict(scenario="seed", rate_feedforward=False),
    "lowpass_reference": dict(scenario="seed", rate_ff_cutoff_hz=7.0,
                              rate_ff_source="reference"),
    "quad_x": dict(scenario="quad_x"),
    "quad_x_airmode": dict(scenario="quad_x", airmode=True, rate_ff_cutoff_hz=5.0),
    "quad_x_no_lead_reference": dict(scenario="quad_x", motor_lead_s=0.0,
                                     rate_ff_source="reference"),
    "ground_truth": dict(scenario="ground_truth"),
}


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_random_states_and_setpoints_are_bit_identical(name):
    """Jumps, saturating errors and smooth stretches, so the governor governs (the blend and
    the lock: the next test) and the allocator gives things up; ticks that skip and repeat."""
    config = _config(**CONFIGS[name])
    ref, fast = Cascade(config), ck.FastCascade(config)
    lean = ck.FastCascade(config)  # stepped with step_lean (the autopilot process's path)
    rng = random.Random(zlib.crc32(name.encode()))
    modes, saturated = set(), 0
    tick = 0
    for episode in range(12):
        scale = (0.05, 0.3, 1.0, 3.0)[episode % 4]
        state = _random_state(rng, scale)
        ref.reset(state)
        fast.reset(state)
        lean.reset(state)
        setpoint = _random_setpoint(rng, scale)
        for k in range(60):
            if k % 15 == 14:
                setpoint = _random_setpoint(rng, scale)       # a jump
            elif rng.random() < 0.7:                           # a smooth stream
                t = 0.01
                p, v, a = setpoint.position_m, setpoint.velocity_m_s, setpoint.acceleration_m_s2
                setpoint = PositionSetpoint(
                    position_m=tuple(p[i] + t * v[i] + 0.5 * t * t * a[i] for i in range(3)),
                    velocity_m_s=tuple(v[i] + t * a[i] for i in range(3)),
                    acceleration_m_s2=a, yaw_rad=setpoint.yaw_rad)
            if rng.random() < 0.3:
                state = _random_state(rng, scale)
            tick += rng.choice((1, 1, 1, 2, 5, 0))
            want = ref.step(tick, state, setpoint)
            got = fast.step(tick, state, setpoint)
            assert_same(want, got, f"{name} episode {episode} step {k}")
            lean_out = lean.step_lean(tick, state, setpoint)
            assert_same_lean(want, lean_out, f"{name} episode {episode} step {k}")
            if ref.governor is not None:
                modes.add(ref.governor.mode)
                assert fast.governor.mode is ref.governor.mode
            saturated += want.saturated
    if config.envelope is not None:
        assert GovernorMode.GOVERN in modes
        assert saturated > 0


def test_step_lean_takes_a_setpoint_of_arrays_or_lists_as_its_tuples():
    """``step_lean`` copies a setpoint of tuples in one concatenation and any other (numpy
    arrays, lists, a mix) field by field: the kernel flies the same numbers either way."""
    config = _config()
    rng = random.Random(11)
    tuples, others = ck.FastCascade(config), ck.FastCascade(config)
    state = _random_state(rng, 0.3)
    tuples.reset(state)
    others.reset(state)
    for tick in range(0, 200, 5):  # position ticks: each reads its setpoint
        sp = _random_setpoint(rng, 1.0)
        shaped = PositionSetpoint(np.array(sp.position_m), list(sp.velocity_m_s),
                                  np.array(sp.acceleration_m_s2), sp.yaw_rad)
        if tick % 10:
            shaped = PositionSetpoint(list(sp.position_m), sp.velocity_m_s,
                                      np.array(sp.acceleration_m_s2), sp.yaw_rad)
        a = tuples.step_lean(tick, state, sp)
        b = others.step_lean(tick, state, shaped)
        assert _bits(a.rotor_thrust_N) == _bits(b.rotor_thrust_N), tick
        assert _bits(tuples._sp.tolist()) == _bits(others._sp.tolist()), tick
        assert tuples._sp.tolist() == [*sp.position_m, *sp.velocity_m_s,
                                       *sp.acceleration_m_s2, sp.yaw_rad]


def test_the_governor_blends_locks_governs_and_locks_again_bit_identically():
    """Hover at the vehicle (captured: blend, lock), a jump (govern) flown by a vehicle that
    follows the governed setpoint exactly, caught again (blend, lock), then a smooth stream."""
    config = _config(scenario="quad_x")
    ref, fast = Cascade(config), ck.FastCascade(config)
    state = VehicleState()
    ref.reset(state)
    fast.reset(state)
    modes = []
    for tick in range(0, 4000):
        t = tick / 500.0
        if tick < 500:
            sp = PositionSetpoint()
        elif tick < 3000:
            sp = PositionSetpoint(position_m=(0.3, -0.2, -0.4), yaw_rad=0.3)
        else:
            u = t - 6.0
            sp = PositionSetpoint(position_m=(0.3 + 0.05 * u * u * u, -0.2, -0.4),
                                  velocity_m_s=(0.15 * u * u, 0.0, 0.0),
                                  acceleration_m_s2=(0.3 * u, 0.0, 0.0), yaw_rad=0.3)
        want, got = ref.step(tick, state, sp), fast.step(tick, state, sp)
        assert_same(want, got, f"tick {tick}")
        assert fast.governor.mode is ref.governor.mode
        if want.position_updated:
            modes.append(ref.governor.mode)
        flown = want.setpoint
        state = VehicleState(position_m=flown.position_m, velocity_m_s=flown.velocity_m_s,
                             attitude=from_euler_zyx(0.0, 0.0, flown.yaw_rad))
    runs = [m for i, m in enumerate(modes) if i == 0 or modes[i - 1] is not m]
    assert runs == [GovernorMode.BLEND, GovernorMode.LOCKED, GovernorMode.GOVERN,
                    GovernorMode.BLEND, GovernorMode.LOCKED], runs


def twin_flight(name: str, duration_s: float = FLIGHT_S, configure_at: int | None = None,
                new_config=None) -> tuple[int, int | None]:
    """sitl/runner.py's run_inprocess loop (plant, sensors and estimator when the scenario has
    them, Cascade) with a FastCascade beside the reference cascade, fed the same (tick, state,
    setpoint): every output equal at every tick. Returns the ticks flown."""
    from autopilot.codec import wire_roundtrip_frame
    from autopilot.estimation.onboard import make_estimator
    from sitl_plant.plant import make_plant
    from sitl_plant.scenario import load_scenario
    from sitl_plant.sensors import SensorSuite
    scenario = load_scenario(name)
    trajectory = scenario.trajectory()
    plant = make_plant(scenario)
    cascade = Cascade(scenario.controller)
    fast = ck.FastCascade(scenario.controller)
    cascade.reset(plant.state.vehicle_state())
    fast.reset(plant.state.vehicle_state())
    attitude_hz = scenario.controller.attitude_hz
    substeps = scenario.physics_steps_per_attitude_step
    steps = round((duration_s or scenario.duration_s) * attitude_hz)
    divider = cascade.position_divider
    assert fast.position_divider == divider
    setpoint = trajectory.setpoint(0.0)
    sensors = SensorSuite.from_config(scenario.sensors_config, attitude_hz,
                                      gravity_m_s2=scenario.vehicle.gravity_m_s2)
    if sensors is not None:
        sensors.reset(plant.state)
    estimator = make_estimator(scenario.airframe)
    flying = estimator is None
    armed = 0 if flying else None
    dt_s = 1.0 / attitude_hz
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
            estimator.check_timeouts(time_usec)
            estimator.on_frame(frame)
            flown = estimator.vehicle_state()
            if not flying and estimator.converged:
                flying = True
                armed = tick
                cascade.reset(flown)
                fast.reset(flown)
        if tick == configure_at:
            cascade.configure(new_config)
            fast.configure(new_config)
        out = cascade.step(tick, flown, setpoint)
        assert_same(out, fast.step(tick, flown, setpoint), f"{name} tick {tick}")
        if not flying:
            out = dataclasses.replace(out, rotor_thrust_N=(0.0, 0.0, 0.0, 0.0))
        if tick == steps:
            break
        rotors = out.rotor_thrust_N
        for _ in range(substeps):
            plant.step(rotors)
    return steps + 1, armed


@pytest.mark.parametrize("name", FLIGHTS)
def test_golden_flight_is_bit_identical(name):
    ticks, armed = twin_flight(name)
    assert ticks > 100
    if armed is None:   # ground: the ESKF's preflight checks (10 s of GPS) outlast FLIGHT_S
        assert name == "ground" and FLIGHT_S and FLIGHT_S < 12.0
    else:
        assert armed < ticks - 500


@pytest.mark.parametrize("name", ("seed", "quad_x"))
def test_configure_in_the_middle_of_a_flight(name):
    from sitl_plant.scenario import load_scenario
    config = load_scenario(name).controller
    limits = config.envelope
    new = dataclasses.replace(
        config, k1=config.k1 * 1.25, k2=config.k2 * 0.8, rho2_Nm=config.rho2_Nm * 1.5,
        k_q_Nm=config.k_q_Nm * 0.7, rate_ff_cutoff_hz=12.0, rate_ff_source="reference",
        attitude_law=AttitudeLaw.PRINTED, airmode=not config.airmode,
        envelope=None if limits is None else dataclasses.replace(limits, tilt_max_deg=20.0,
                                                                 jerk_max_m_s3=4.0))
    assert twin_flight(name, duration_s=1.5, configure_at=301, new_config=new)[0] > 700


def test_configure_refuses_what_the_reference_refuses():
    config = _config(scenario="quad_x")
    fast = ck.FastCascade(config)
    with pytest.raises(ValueError, match="mass_kg"):
        fast.configure(dataclasses.replace(config, mass_kg=config.mass_kg * 2))
    with pytest.raises(ValueError, match="envelope"):
        fast.configure(dataclasses.replace(config, envelope=None))
    with pytest.raises(ValueError, match="geometric"):
        fast.configure(dataclasses.replace(config, kind="geometric"))


def test_the_bare_kernel_matches_the_drop_in():
    """cascade_arrays / cascade_reset / cascade_step as the compiled flight loop calls them."""
    import numpy as np
    config = _config(scenario="quad_x")
    params, cstate = ck.cascade_arrays(config)
    assert params.shape == (ck.N_PARAMS,) and cstate.shape == (ck.N_STATE,)
    ref = Cascade(config)
    state = VehicleState(attitude=from_euler_zyx(0.1, -0.2, 0.3))
    ref.reset(state)
    ck.cascade_reset(cstate, params, ck.vehicle_state_array(state))
    out = np.zeros(ck.N_OUT)
    sp = PositionSetpoint(position_m=(1.0, -2.0, -3.0), yaw_rad=0.5)
    for tick in range(50):
        want = ref.step(tick, state, sp)
        ck.cascade_step(cstate, params, tick, ck.vehicle_state_array(state),
                        ck.setpoint_array(sp), out)
        assert out[ck.O_ROTORS:ck.O_ROTORS + 4].tolist() == list(want.rotor_thrust_N)
        assert out[ck.O_ERROR:ck.O_ERROR + 4].tolist() == list(want.attitude.error)
        assert out[ck.O_DESIRED:ck.O_DESIRED + 4].tolist() == list(want.desired_attitude)
        assert out[ck.O_POSITION_UPDATED] == float(want.position_updated)
        assert out[ck.O_SATURATED] == float(want.saturated)


def test_a_nan_setpoint_raises_as_the_reference_does():
    """A setpoint not set (NaN) gives no attitude: both raise ValueError (quat.normalize)."""
    config = _config(scenario="seed")
    ref, fast = Cascade(config), ck.FastCascade(config)
    ref.reset(VehicleState())
    fast.reset(VehicleState())
    bad = PositionSetpoint(position_m=(math.nan, 0.0, 0.0))
    with pytest.raises(ValueError):
        ref.step(0, VehicleState(), bad)
    with pytest.raises(ValueError):
        fast.step(0, VehicleState(), bad)


def test_python_min_max_semantics_on_signed_zeros_and_nan():
    for a in (0.0, -0.0, 1.0, math.nan):
        for b in (0.0, -0.0, -1.0, math.nan):
            assert repr(ck._min(a, b)) == repr(min(a, b)) and repr(ck._max(a, b)) == repr(max(a, b))


def test_a_state_of_arrays_is_read_as_the_reference_reads_it():
    """(Without an envelope: the reference's governor would hand the arrays on in its output.)"""
    import numpy as np
    config = _config(scenario="seed")
    ref, fast = Cascade(config), ck.FastCascade(config)
    state = VehicleState(position_m=np.array([0.1, 0.2, -0.3]),
                         velocity_m_s=np.array([0.0, 1.0, 0.0]),
                         attitude=np.array(from_euler_zyx(0.1, 0.0, 0.2)),
                         body_rate_rad_s=np.array([0.1, 0.0, 0.0]))
    ref.reset(state)
    fast.reset(state)
    for tick in range(12):
        sp = PositionSetpoint(position_m=(1.0, 0.0, -1.0))
        assert_same(ref.step(tick, state, sp), fast.step(tick, state, sp), f"tick {tick}")
