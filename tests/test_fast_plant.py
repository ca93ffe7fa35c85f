"""The plant's compiled kernel (sitl_plant/dynamics_kernels.py) against the reference Plant:
every float of every step the same bits. Random commands and states; whole golden flights
replayed (the rotor commands the reference cascade sent in an in-process flight, into the
kernel); touchdowns, resting, lift-off and tip-over; the disturbances it takes and the ones it
refuses; ``sitl-plant --fast``'s refusal."""

import math

import numpy as np
import pytest

import sitl.runner
from autopilot import jit
from autopilot import quaternion as quat
from autopilot.airframe import load_vehicle
from sitl_plant import disturbances
from sitl_plant import dynamics_kernels as K
from sitl_plant.actuators import make_actuators
from sitl_plant.dynamics import Plant
from sitl_plant.plant import make_plant
from sitl_plant.scenario import load_scenario

VEHICLE = load_vehicle("seed_quad")
HOVER_N = VEHICLE.mass_kg * VEHICLE.gravity_m_s2
OFF = (0.0, 0.0, 0.0, 0.0)
GOLDEN = ("seed", "quad_x", "seed_printed_law", "ground_truth", "seed_no_rate_ff", "calm",
          "seed_ground", "ground")


def bits(st):
    """Every float of a PlantState as its hex (tells -0.0 from 0.0), the flags, the contact."""
    c = st.contact
    floats = (st.time_s, *st.position_m, *st.velocity_m_s, *st.attitude, *st.body_rate_rad_s,
              *st.specific_force_m_s2)
    contact = None if c is None else (c.time_s.hex(), c.speed_m_s.hex(), c.tilt_deg.hex(),
                                      c.tipped)
    return tuple(float(x).hex() for x in floats) + (st.on_ground, contact)


def floats(states):
    """(N, 18) float64: each PlantState's floats and on_ground, for a bytewise comparison."""
    return np.array([(st.time_s, *st.position_m, *st.velocity_m_s, *st.attitude,
                      *st.body_rate_rad_s, *st.specific_force_m_s2, st.on_ground)
                     for st in states], dtype=np.float64)


def assert_same_plants(ref, fast):
    assert bits(fast.state) == bits(ref.state)
    assert fast.tick == ref.tick and fast.tipped == ref.tipped
    assert fast.last_thrust_N.hex() == float(ref.last_thrust_N).hex()
    assert [v.hex() for v in fast.last_torque_Nm] == [float(v).hex() for v in ref.last_torque_Nm]
    assert [float(v).hex() for v in fast.actuators.rotor_thrust_N] == \
        [float(v).hex() for v in ref.actuators.rotor_thrust_N]
    assert fast.contacts == ref.contacts


def plant_pair(actuator="ideal", disturbance_config=None, ground_z_m=math.inf,
               tip_over_deg=45.0, start=None):
    def build():
        d = None if disturbance_config is None else disturbances.from_config(disturbance_config)
        p = Plant(VEHICLE, make_actuators(actuator, VEHICLE), 1000, d, ground_z_m, tip_over_deg)
        if start is not None:
            p.reset(*start)
        return p
    return build(), K.FastPlant(build())


SINUSOIDS = {"kind": "sinusoids", "scale": 0.7,
             "force_N": [[{"amplitude": 0.3, "angular_rate_rad_s": 2.0},
                          {"amplitude": -0.1, "angular_rate_rad_s": 5.0, "phase_rad": 1.0}],
                         [], [{"amplitude": 0.2, "angular_rate_rad_s": 3.0}]],
             "torque_Nm": [[], [{"amplitude": 0.05, "angular_rate_rad_s": 7.0,
                                 "phase_rad": 0.3}], []],
             "force_offset_N": [0.1, -0.0, 0.0], "torque_offset_Nm": [0.0, 0.01, -0.02]}
KINDS = {"none": {"kind": "none"}, "seed": {"kind": "seed", "scale": 1.3},
         "sinusoids": SINUSOIDS,
         "impulse": {"kind": "impulse", "start_s": 0.05, "duration_s": 0.1,
                     "torque_Nm": [0.5, -0.2, 0.1], "force_N": [1.0, 0.0, -2.0]},
         "impulse+seed": {"kind": "impulse", "start_s": 0.05, "duration_s": 0.1, "scale": 2.0,
                          "torque_Nm": [0.5, -0.2, 0.1], "plus": {"kind": "seed"}}}


@pytest.mark.parametrize("actuator", ["ideal", "quad_x"])
@pytest.mark.parametrize("kind", sorted(KINDS))
def test_random_commands_from_random_states_give_the_references_bits(actuator, kind):
    rng = np.random.default_rng(17)
    for trial in range(4):
        start = (tuple(rng.normal(0.0, 3.0, 3) - (0.0, 0.0, 20.0)), tuple(rng.normal(0.0, 2.0, 3)),
                 tuple(rng.normal(0.0, 1.0, 4)), tuple(rng.normal(0.0, 3.0, 3)),
                 int(rng.integers(0, 100_000)))
        ref, fast = plant_pair(actuator, KINDS[kind], start=start)
        assert_same_plants(ref, fast)
        for _ in range(150):  # within and beyond the rotors' range, negative included
            command = tuple(float(x) for x in HOVER_N / 4 + rng.normal(0.0, 12.0, 4))
            assert bits(fast.step(command)) == bits(ref.step(command))
        assert_same_plants(ref, fast)


class _Recorder:
    """The reference plant of an in-process flight, recording each step's command and state."""

    def __init__(self, plant):
        self.plant = plant
        self.commands, self.states = [], []

    def __getattr__(self, name):
        return getattr(self.plant, name)

    def step(self, command):
        st = self.plant.step(command)
        self.commands.append(tuple(command))
        self.states.append(st)
        return st

    def advance(self, command, steps):  # the runner's call: its steps one by one, recorded
        for _ in range(steps):
            st = self.step(command)
        return st


@pytest.mark.parametrize("name", GOLDEN)
def test_a_golden_flight_replayed_through_the_kernel_is_the_same_flight(name, monkeypatch):
    scenario = load_scenario(name)
    assert K.supports(scenario) is None
    recorders = []

    def recording_plant(sc):
        recorders.append(_Recorder(make_plant(sc)))
        return recorders[0]
    monkeypatch.setattr(sitl.runner, "make_plant", recording_plant)
    overrides = {"duration_s": 6.0} if name == "ground" else None  # the ESKF's flight is slow
    sitl.runner.run_inprocess(load_scenario(name, overrides))
    rec = recorders[0]
    assert len(rec.states) > 5000
    fast = make_plant(scenario, fast=True) if jit.AVAILABLE else K.FastPlant(make_plant(scenario))
    got = [fast.step(command) for command in rec.commands]
    a, b = floats(got), floats(rec.states)
    if a.tobytes() != b.tobytes() or [s.contact for s in got] != [s.contact for s in rec.states]:
        i = next(i for i in range(len(got)) if bits(got[i]) != bits(rec.states[i]))
        pytest.fail(f"{name}: step {i} differs:\n kernel    {got[i]}\n reference {rec.states[i]}")
    assert_same_plants(rec.plant, fast)
    if name in ("ground_truth", "seed_ground"):  # they take off from the ground, and land on it
        assert rec.plant.contacts
    # as sitl-plant --fast steps it: a whole attitude period at once (FastPlant.advance)
    held = make_plant(scenario, fast=True) if jit.AVAILABLE else K.FastPlant(make_plant(scenario))
    substeps = scenario.physics_steps_per_attitude_step
    ends = []
    for i in range(0, len(rec.commands), substeps):
        held.advance(rec.commands[i], substeps)
        ends.append(held.state)
    assert floats(ends).tobytes() == floats(rec.states[substeps - 1::substeps]).tobytes()
    assert held.contacts == rec.plant.contacts
    # the compiled loop over the same commands ends at the same bits
    params, state = K.plant_arrays(make_plant(scenario))
    K.plant_run(state, params, np.asarray(rec.commands, dtype=np.float64), 1)
    assert fast.arrays_state.tobytes() == state.tobytes()


def test_upright_touchdown_rest_and_lift_off_are_the_references():
    vertical = {"kind": "sinusoids",  # a vertical force only: it stays upright
                "force_N": [[], [], [{"amplitude": 2.0, "angular_rate_rad_s": 3.0}]]}
    ref, fast = plant_pair(ground_z_m=0.0, disturbance_config=vertical,
                           start=((1.0, -2.0, -0.5), (0.3, 0.0, 0.0),
                                  quat.from_euler_zyx(0.2, -0.1, 0.4), (0.0, 0.0, 0.0)))
    script = [OFF] * 400 + [(HOVER_N / 4 * 0.9,) * 4] * 50 + [(HOVER_N / 4 * 1.3,) * 4] * 300
    script += [OFF] * 800 + [(HOVER_N / 4 * 1.02,) * 4] * 200
    for command in script:
        assert bits(fast.step(command)) == bits(ref.step(command))
    assert len(ref.contacts) == 2 and not ref.tipped
    assert_same_plants(ref, fast)


@pytest.mark.parametrize("roll_deg, pitch_deg, tip_over_deg", [
    (60.0, 0.0, 45.0), (0.0, -100.0, 45.0), (150.0, 20.0, 45.0), (30.0, 10.0, 20.0),
    (180.0, 0.0, 45.0), (0.0, 0.0, 45.0)])
def test_a_tilted_touchdown_topples_as_the_reference(roll_deg, pitch_deg, tip_over_deg):
    att = quat.from_euler_zyx(math.radians(roll_deg), math.radians(pitch_deg), 0.7)
    ref, fast = plant_pair("quad_x", ground_z_m=0.0, tip_over_deg=tip_over_deg,
                           start=((0.0, 0.0, -0.3), (0.0, 0.5, 0.0), att, (0.1, 0.0, -0.2)))
    for command in [OFF] * 400 + [(25.0,) * 4] * 100:  # toppled: it never lifts off
        assert bits(fast.step(command)) == bits(ref.step(command))
    assert len(ref.contacts) == 1
    assert_same_plants(ref, fast)


def test_an_impulse_flips_the_vehicle_onto_its_back_as_the_reference():
    ref, fast = plant_pair(ground_z_m=0.0, disturbance_config={
        "kind": "impulse", "start_s": 0.1, "duration_s": 0.1, "torque_Nm": [6.0, 0.0, 0.0],
        "plus": {"kind": "seed"}}, start=((0.0, 0.0, -2.0), (0.0, 0.0, 0.0), quat.IDENTITY,
                                          (0.0, 0.0, 0.0)))
    for _ in range(1500):
        assert bits(fast.step((HOVER_N / 4,) * 4)) == bits(ref.step((HOVER_N / 4,) * 4))
    assert ref.tipped and ref.contacts
    assert_same_plants(ref, fast)


def test_reset_on_the_ground_tilted_lies_toppled_and_reset_again_as_the_reference():
    att = quat.from_euler_zyx(math.radians(70.0), 0.0, 0.3)
    ref, fast = plant_pair("quad_x", ground_z_m=0.0)
    for p in (ref, fast):
        p.reset((0.5, 0.5, 0.2), (1.0, 0.0, 0.0), att, (0.0, 1.0, 0.0), tick=40)
    assert_same_plants(ref, fast)
    assert fast.tipped and fast.state.on_ground
    for _ in range(50):
        assert bits(fast.step((20.0,) * 4)) == bits(ref.step((20.0,) * 4))
    for p in (ref, fast):
        p.reset((0.0, 0.0, -1.0), (0.0, 0.0, 0.0), quat.IDENTITY, (0.0, 0.0, 0.0))
    assert_same_plants(ref, fast)
    for _ in range(600):
        assert bits(fast.step(OFF)) == bits(ref.step(OFF))
    assert_same_plants(ref, fast)


def test_near_the_ground_random_commands_give_the_references_bits():
    """Many touchdowns and lift-offs: a vehicle hopping at random thrust just above z = 0."""
    rng = np.random.default_rng(5)
    ref, fast = plant_pair("quad_x", {"kind": "seed"}, ground_z_m=0.0, tip_over_deg=60.0,
                           start=((0.0, 0.0, -0.05), (0.0, 0.0, 0.0),
                                  quat.from_euler_zyx(0.1, 0.05, 0.0), (0.0, 0.0, 0.0)))
    for _ in range(3000):
        collective = 1.0 + rng.normal(0.0, 0.5)
        command = tuple(float(x) for x in HOVER_N / 4 * (collective + rng.normal(0.0, 0.01, 4)))
        assert bits(fast.step(command)) == bits(ref.step(command))
    assert len(ref.contacts) > 2
    assert_same_plants(ref, fast)


def test_a_nan_quaternion_raises_as_the_reference():
    ref, fast = plant_pair(start=((0.0, 0.0, -5.0), (0.0, 0.0, 0.0), quat.IDENTITY,
                                  (0.0, 0.0, 0.0)))
    nan = (math.nan,) * 4
    with pytest.raises(ValueError, match="normalise"):
        ref.step(nan)
    with pytest.raises(ValueError, match="normalise"):
        fast.step(nan)


def test_what_the_kernel_refuses_it_says_why():
    assert K.supports(load_scenario("seed", {"disturbance": {
        "kind": "python", "callable": "math:sin"}})) is not None
    nested = {"kind": "impulse", "start_s": 1.0, "duration_s": 1.0,
              "plus": {"kind": "impulse", "start_s": 0.0, "duration_s": 1.0}}
    reason = K.supports(load_scenario("seed", {"disturbance": nested}))
    assert "impulse" in reason
    with pytest.raises(ValueError, match="impulse"):
        make_plant(load_scenario("seed", {"disturbance": nested}), fast=True)
    for name in GOLDEN:
        assert K.supports(load_scenario(name)) is None, name


def test_sitl_plant_fast_refuses_an_unsupported_scenario(tmp_path, capsys):
    from sitl_plant.process import main
    f = tmp_path / "python_disturbance.toml"
    f.write_text('base = "seed"\n[disturbance]\nkind = "python"\ncallable = "math:sin"\n')
    assert main(["--fast", "--scenario", str(f), "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert "--fast" in err and "python disturbance" in err


def test_without_numba_the_fast_plant_is_refused_with_the_reason(monkeypatch, capsys):
    from sitl_plant.process import main
    monkeypatch.setattr(jit, "AVAILABLE", False)
    monkeypatch.setattr(K, "AVAILABLE", False)
    with pytest.raises(RuntimeError, match="numba"):
        make_plant(load_scenario("seed"), fast=True)
    assert main(["--fast", "--scenario", "seed", "--port", "0"]) == 2
    assert "numba" in capsys.readouterr().err


def test_quad_x_clamps_non_finite_and_signed_zero_commands_as_the_reference():
    """CPython's min/max keep the first of equals and never pick a NaN here; the kernel's
    comparisons must agree (a NaN command is clamped to thrust_min_N, -0.0 to 0.0)."""
    ref, fast = plant_pair("quad_x", {"kind": "seed"}, start=(
        (0.0, 0.0, -10.0), (0.0, 0.0, 0.0), quat.IDENTITY, (0.0, 0.0, 0.0)))
    odd = [math.nan, math.inf, -math.inf, -0.0, 0.0, 1e308, -1e-320, 7.5]
    rng = np.random.default_rng(3)
    for _ in range(200):
        command = tuple(odd[i] for i in rng.integers(0, len(odd), 4))
        assert bits(fast.step(command)) == bits(ref.step(command))
    assert_same_plants(ref, fast)
