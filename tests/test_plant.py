"""The plant: dynamics, ground contact, actuator models and disturbance plug-ins."""

import inspect
import math

import numpy as np
import pytest

from autopilot import quaternion as quat
from autopilot.mixer import Mixer
from sitl_plant import disturbances
from sitl_plant.actuators import ACTUATOR_MODELS, IdealActuators, QuadXActuators, make_actuators
from sitl_plant.dynamics import Plant
from autopilot.airframe import load_vehicle

VEHICLE = load_vehicle("seed_quad")
MIXER = Mixer(VEHICLE.arm_length_m, VEHICLE.yaw_moment_coeff_m)
HOVER_N = VEHICLE.mass_kg * VEHICLE.gravity_m_s2


def make_plant(ground_z_m=math.inf, actuator="ideal", disturbance=None):
    plant = Plant(VEHICLE, make_actuators(actuator, VEHICLE), 1000, disturbance, ground_z_m)
    plant.reset((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), quat.IDENTITY, (0.0, 0.0, 0.0))
    return plant


def test_vehicle_file_holds_the_seed_numbers():
    assert VEHICLE.mass_kg == 3.0
    assert VEHICLE.gravity_m_s2 == 9.81
    assert VEHICLE.inertia_kg_m2 == (0.039, 0.039, 0.039)


def test_free_fall_and_hover_thrust():
    plant = make_plant()
    for _ in range(1000):
        plant.step((0.0, 0.0, 0.0, 0.0))
    assert plant.state.position_m[2] == pytest.approx(0.5 * 9.81, rel=1e-9)
    plant = make_plant()
    for _ in range(1000):
        plant.step(MIXER.mix(HOVER_N, (0.0, 0.0, 0.0)))
    assert np.allclose(plant.state.position_m, 0.0, atol=1e-12)


def test_constant_torque_spins_up_as_j_says_and_quaternion_stays_unit():
    plant = make_plant()
    tau = (0.039, 0.0, 0.0)  # 1 rad/s² about x
    for _ in range(2000):
        plant.step(MIXER.mix(HOVER_N, tau))
    assert plant.state.body_rate_rad_s[0] == pytest.approx(2.0, rel=1e-9)
    roll = quat.to_euler_zyx(plant.state.attitude)[0]
    assert roll == pytest.approx(2.0, rel=1e-6)  # ½ α t² = 2 rad
    assert math.isclose(sum(x * x for x in plant.state.attitude), 1.0, rel_tol=1e-14)


def test_ground_stops_a_falling_vehicle_and_reports_contact():
    plant = make_plant(ground_z_m=0.5)
    for _ in range(2000):
        plant.step((0.0, 0.0, 0.0, 0.0))
        assert plant.state.position_m[2] <= 0.5
    assert plant.state.on_ground
    assert plant.state.velocity_m_s == (0.0, 0.0, 0.0)


def test_vehicle_rests_on_ground_until_thrust_exceeds_weight():
    plant = Plant(VEHICLE, IdealActuators(VEHICLE), 1000, ground_z_m=0.0)
    plant.reset((1.0, 2.0, 0.0), (0.0, 0.0, 0.0), quat.IDENTITY, (0.0, 0.0, 0.0))
    assert plant.state.on_ground
    for _ in range(500):
        plant.step(MIXER.mix(0.9 * HOVER_N, (0.0, 0.0, 0.0)))
    assert plant.state.on_ground and plant.state.position_m == (1.0, 2.0, 0.0)
    for _ in range(500):
        plant.step(MIXER.mix(1.2 * HOVER_N, (0.0, 0.0, 0.0)))
    assert not plant.state.on_ground
    assert plant.state.position_m[2] < -0.1  # climbed (NED up is negative z)


def test_ideal_actuators_apply_the_commanded_wrench():
    act = IdealActuators(VEHICLE)
    u1, tau = act.step(MIXER.mix(31.0, (0.2, -0.3, 0.05)), 0.001)
    assert u1 == pytest.approx(31.0, abs=1e-12)
    assert np.allclose(tau, (0.2, -0.3, 0.05), atol=1e-12)


def test_quad_x_clips_each_rotor_and_lags():
    act = QuadXActuators(VEHICLE)
    act.reset((0.0, 0.0, 0.0, 0.0))
    cmd = (100.0, -5.0, 10.0, 10.0)
    dt = 0.001
    act.step(cmd, dt)
    alpha = 1.0 - math.exp(-dt / VEHICLE.motor_time_constant_s)
    assert np.allclose(act.rotor_thrust_N, (alpha * VEHICLE.thrust_max_N, 0.0, alpha * 10, alpha * 10))
    for _ in range(200):
        act.step(cmd, dt)
    assert np.allclose(act.rotor_thrust_N, (VEHICLE.thrust_max_N, 0.0, 10.0, 10.0), atol=1e-6)


def test_every_actuator_model_keeps_the_interface():
    for name, cls in ACTUATOR_MODELS.items():
        model = cls(VEHICLE)
        assert model.name == name
        assert list(inspect.signature(model.step).parameters) == ["command_N", "dt_s"]
        model.reset((1.0, 1.0, 1.0, 1.0))
        u1, tau = model.step((2.0, 2.0, 2.0, 2.0), 0.001)
        assert isinstance(u1, float) and len(tau) == 3
    with pytest.raises(ValueError, match="unknown actuator model"):
        make_actuators("jet", VEHICLE)


def test_seed_disturbance_is_the_seed_formula_exactly():
    d = disturbances.SeedDisturbance()
    for t in (0.0, 1.3, 7.7, 19.9):
        force, torque = d.wrench(t)
        a, b = 0.1 * math.pi * t, 0.2 * math.pi * t
        assert force == (0.1 * math.sin(a), 0.2 * math.sin(a), 0.3 * math.sin(b))
        assert torque == (0.1 * math.sin(a), 0.2 * math.cos(a), 0.3 * math.sin(b))
    f2, t2 = disturbances.SeedDisturbance(2.0).wrench(1.3)
    f1, t1 = d.wrench(1.3)
    assert np.allclose(f2, 2 * np.array(f1)) and np.allclose(t2, 2 * np.array(t1))


def test_seed_disturbance_is_the_printed_products_bit_for_bit_at_every_scale():
    """The wrench's floats are those of k * 0.1 * sin(0.1 * pi * t) and its siblings, evaluated
    as written (left to right), for every scale and time: compared by repr, so -0.0 counts."""
    rng = np.random.default_rng(5)
    times = [0.0, -0.0, 1e-300, 0.001, 0.0015, 5.0, 10.0, 19.999] + list(rng.uniform(0, 60, 500))
    for k in (1.0, 0.5, 2.0, 3.7, 10.0, 0.0, -1.0, 1e-3):
        d = disturbances.SeedDisturbance(k)
        for t in times:
            t = float(t)
            want = ((k * 0.1 * math.sin(0.1 * math.pi * t), k * 0.2 * math.sin(0.1 * math.pi * t),
                     k * 0.3 * math.sin(0.2 * math.pi * t)),
                    (k * 0.1 * math.sin(0.1 * math.pi * t), k * 0.2 * math.cos(0.1 * math.pi * t),
                     k * 0.3 * math.sin(0.2 * math.pi * t)))
            assert repr(d.wrench(t)) == repr(want), (k, t)
        assert d.scale == k


def constant_push(t):
    return (0.5, 0.0, 0.0), (0.0, 0.0, 0.01)


def test_disturbance_plugins_from_config_keep_the_interface():
    configs = [
        {"kind": "none"},
        {"kind": "seed", "scale": 0.5},
        {"kind": "sinusoids", "force_N": [[{"amplitude": 1.0, "angular_rate_rad_s": 2.0}], [], []],
         "torque_Nm": [[], [], [{"amplitude": 0.1, "angular_rate_rad_s": 1.0, "phase_rad": 0.5}]]},
        {"kind": "python", "callable": "tests.test_plant:constant_push", "scale": 2.0},
    ]
    for config in configs:
        d = disturbances.from_config(config)
        force, torque = d.wrench(0.25)
        assert len(force) == 3 and len(torque) == 3
    sin = disturbances.from_config(configs[2])
    assert sin.wrench(0.25)[0][0] == pytest.approx(math.sin(0.5))
    assert sin.wrench(0.25)[1][2] == pytest.approx(0.1 * math.sin(0.75))
    assert disturbances.from_config(configs[3]).wrench(0.0) == ((1.0, 0.0, 0.0), (0.0, 0.0, 0.02))
    with pytest.raises(ValueError, match="unknown disturbance kind"):
        disturbances.from_config({"kind": "gale"})


def test_force_disturbance_acts_in_the_inertial_frame():
    d = disturbances.PythonDisturbance(lambda t: ((3.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    plant = Plant(VEHICLE, IdealActuators(VEHICLE), 1000, d)
    plant.reset((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), quat.from_euler_zyx(0, 0, math.pi / 2),
                (0.0, 0.0, 0.0))
    for _ in range(1000):
        plant.step(MIXER.mix(HOVER_N, (0.0, 0.0, 0.0)))
    assert plant.state.position_m[0] == pytest.approx(0.5, rel=1e-9)  # ½ (3 N / 3 kg) t², north


def _reference_step(plant, rotor_command_N):
    """Plant.step as first written: RK4 over the 13-tuple with ``_derivative`` at each stage
    (the disturbance called at every stage), then the ground. The unrolled step must give
    these very floats."""
    dt = plant.dt_s
    u1, tau = plant.actuators.step(tuple(rotor_command_N), dt)
    plant.last_thrust_N, plant.last_torque_Nm = u1, tau
    st = plant.state
    t0 = plant.tick * dt
    plant.tick += 1
    t1 = plant.tick * dt
    m, zero = plant.vehicle.mass_kg, (0.0, 0.0, 0.0)
    if st.on_ground:
        x, y, z, w = st.attitude
        force = plant.disturbance.wrench(t0)[0]
        down = plant.vehicle.gravity_m_s2 - u1 / m * (w * w - x * x - y * y + z * z) + force[2] / m
        if plant.tipped or down >= 0.0:  # resting: nothing moves
            plant.state = type(st)(t1, st.position_m, zero, st.attitude, zero, True, zero,
                                   st.contact)
            return plant.state
    s0 = st.position_m + st.velocity_m_s + st.attitude + st.body_rate_rad_s
    h = 0.5 * dt
    f = plant._derivative
    k1 = f(t0, s0, u1, tau)
    k2 = f(t0 + h, tuple(a + h * b for a, b in zip(s0, k1)), u1, tau)
    k3 = f(t0 + h, tuple(a + h * b for a, b in zip(s0, k2)), u1, tau)
    k4 = f(t1, tuple(a + dt * b for a, b in zip(s0, k3)), u1, tau)
    c = dt / 6.0
    s1 = tuple(a + c * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
               for a, b1, b2, b3, b4 in zip(s0, k1, k2, k3, k4))
    position, velocity, rate = s1[0:3], s1[3:6], s1[10:13]
    attitude, contact, on_ground = quat.normalize(s1[6:10]), st.contact, False
    if position[2] >= plant.ground_z_m:  # touchdown (recorded once), or still on the ground
        if not st.on_ground:
            contact, attitude = plant._touchdown(t1, velocity[2], attitude)
        position, velocity, rate, on_ground = (*position[:2], plant.ground_z_m), zero, zero, True
    plant.state = type(st)(t1, position, velocity, attitude, rate, on_ground, (0.0, 0.0, -u1 / m),
                           contact)
    return plant.state


class _CountingDisturbance:
    """Not pure (it counts its calls), so the plant must call it at every stage."""

    def __init__(self):
        self.calls = []

    def wrench(self, time_s):
        self.calls.append(time_s)
        k = 1.0 + 1e-3 * len(self.calls)
        return (0.1 * k, -0.2 * k, 0.3 * k), (0.01 * k, 0.02 * math.sin(time_s), -0.03 * k)


@pytest.mark.parametrize("actuator", ["ideal", "quad_x"])
@pytest.mark.parametrize("kind", ["seed", "sinusoids", "none", "counting"])
def test_unrolled_rk4_is_bit_identical_to_the_plain_form(actuator, kind):
    if kind == "counting":
        dist_a, dist_b = _CountingDisturbance(), _CountingDisturbance()
    else:
        config = {"kind": kind}
        if kind == "sinusoids":
            config.update(force_N=[[{"amplitude": 0.3, "angular_rate_rad_s": 2.0}], [], []],
                          torque_Nm=[[], [{"amplitude": 0.05, "angular_rate_rad_s": 7.0,
                                           "phase_rad": 0.3}], []])
        dist_a, dist_b = disturbances.from_config(config), disturbances.from_config(config)
    fast, ref = (make_plant(actuator=actuator, disturbance=d) for d in (dist_a, dist_b))
    for p in (fast, ref):
        p.reset((0.1, -0.2, -3.0), (0.5, 0.1, -0.2), quat.from_euler_zyx(0.3, -0.2, 1.0),
                (0.4, -0.3, 0.2))
    rng = np.random.default_rng(11)
    for _ in range(300):
        command = tuple(float(x) for x in HOVER_N / 4 + rng.normal(0.0, 1.0, 4))
        a, b = fast.step(command), _reference_step(ref, command)
        assert (a.position_m, a.velocity_m_s, a.attitude, a.body_rate_rad_s,
                a.specific_force_m_s2, a.time_s) == (b.position_m, b.velocity_m_s, b.attitude,
                                                     b.body_rate_rad_s, b.specific_force_m_s2,
                                                     b.time_s)
    if kind == "counting":
        assert dist_a.calls == dist_b.calls  # the same calls, in the same order


def test_ideal_actuators_compute_a_commands_wrench_once_and_never_a_stale_one():
    """The physics steps of one attitude step pass the same command tuple: its wrench is kept;
    another tuple, equal or not, or a list changed in place, is computed anew."""
    act = IdealActuators(VEHICLE)
    command = (3.0, 4.0, 5.0, 6.0)
    first = act.step(command, 0.001)
    assert first == act.wrench(command)
    assert act.step(command, 0.001) is first  # kept
    other = (6.0, 5.0, 4.0, 3.0)
    assert act.step(other, 0.001) == act.wrench(other) != first
    listed = [3.0, 4.0, 5.0, 6.0]
    assert act.step(listed, 0.001) == first
    listed[0] = 7.0
    assert act.step(listed, 0.001) == act.wrench((7.0, 4.0, 5.0, 6.0)) != first
    act.reset((0.0, 0.0, 0.0, 0.0))
    assert act.step(command, 0.001) == first and act.rotor_thrust_N == command


@pytest.mark.parametrize("actuator", ["ideal", "quad_x"])
@pytest.mark.parametrize("tilt_deg", [5.0, 60.0])
def test_advance_is_its_steps_one_by_one_through_touchdowns_rests_and_lift_offs(actuator,
                                                                               tilt_deg):
    """``advance(command, n)`` keeps the state between its steps in locals: it must end where
    ``n`` steps of the plain form end, to the bit, as the vehicle falls, touches down (tipping
    beyond the angle), rests and lifts off again, the seed's disturbance cached across them."""
    start = quat.from_euler_zyx(0.2, math.radians(tilt_deg), 0.0)
    seed_dist = {"kind": "seed"}
    together, alone = (make_plant(0.0, actuator, disturbances.from_config(seed_dist))
                       for _ in range(2))
    for p in (together, alone):
        p.reset((0.1, -0.2, -0.4), (0.3, 0.0, 0.5), start, (0.2, -0.1, 0.3))
    rng = np.random.default_rng(5)
    grounded = lifted = 0
    for k in range(600):
        scale = 0.2 if k < 150 else 1.6 if k % 200 < 60 else 0.9
        command = tuple(float(x) for x in HOVER_N / 4 * scale + rng.normal(0.0, 0.3, 4))
        steps = int(rng.integers(1, 4))
        a = together.advance(command, steps)
        for _ in range(steps):
            b = _reference_step(alone, command)
        assert a == b and a is together.state
        assert (together.tick, together.tipped, together.contacts, together.last_thrust_N,
                together.last_torque_Nm) == (alone.tick, alone.tipped, alone.contacts,
                                             alone.last_thrust_N, alone.last_torque_Nm)
        grounded += a.on_ground
        lifted += bool(together.contacts) and not a.on_ground
    assert together.contacts and grounded  # the flight reached the ground and rested there
    if tilt_deg < 45.0:  # an upright touchdown, then it took off again
        assert not together.contacts[0].tipped and lifted
    else:
        assert together.contacts[0].tipped and together.tipped
