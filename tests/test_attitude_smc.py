"""The attitude SMC: its Lyapunov function, convergence from hard pairs, q/−q robustness."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from autopilot import quaternion as quat
from autopilot import vec
from autopilot.control.types import AttitudeLaw
from sitl_plant.actuators import IdealActuators
from sitl_plant.dynamics import Plant
from autopilot.airframe import load_vehicle
from tests.helpers import seed_attitude_smc

RNG = np.random.default_rng(7)


def rigid_body_rhs(smc, state, torque):
    """d/dt of (Q, Ω, Q_d, Ω_d) with Ω̇_d a given constant in ``state``."""
    q, omega, q_d, omega_d, omega_d_dot = state
    j = smc.inertia
    dq = quat.multiply(q, (*omega, 0.0))
    dq_d = quat.multiply(q_d, (*omega_d, 0.0))
    gyro = vec.cross(omega, vec.mul(j, omega))
    domega = tuple((torque[i] - gyro[i]) / j[i] for i in range(3))
    return (tuple(0.5 * x for x in dq), domega, tuple(0.5 * x for x in dq_d), omega_d_dot)


def advance(smc, state, torque, h, steps=20):
    """RK4 of the rigid body and the desired frame over ``h`` (negative h goes back)."""
    dt = h / steps
    for _ in range(steps):
        def shift(s, k, c):
            return tuple(tuple(a + c * b for a, b in zip(si, ki)) for si, ki in zip(s[:4], k)) + (s[4],)
        k1 = rigid_body_rhs(smc, state, torque)
        k2 = rigid_body_rhs(smc, shift(state, k1, dt / 2), torque)
        k3 = rigid_body_rhs(smc, shift(state, k2, dt / 2), torque)
        k4 = rigid_body_rhs(smc, shift(state, k3, dt), torque)
        state = tuple(
            tuple(a + dt / 6 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(si, *ks))
            for si, *ks in zip(state[:4], k1, k2, k3, k4)) + (state[4],)
    return state


def v2_rate_numeric(smc, state, torque, h=1e-5):
    forward = advance(smc, state, torque, h)
    backward = advance(smc, state, torque, -h)
    return (smc.lyapunov(*forward[:4]) - smc.lyapunov(*backward[:4])) / (2 * h)


def derived_v2_rate(smc, out):
    """V̇2 as derived for the consistent law with δ_τ = 0 (SPEC erratum 3)."""
    s2, eta = out.sliding_rad_s, out.error[:3]
    return (-vec.dot(s2, vec.mul(smc.k_omega, s2))
            - smc.rho2 * vec.dot(s2, s2) / (vec.norm(s2) + smc.eps2)
            - smc.k_q * vec.dot(eta, vec.mul(smc.lam, eta)))


def random_attitude_state():
    q = tuple(Rotation.random(random_state=RNG).as_quat())
    q_d = tuple(Rotation.random(random_state=RNG).as_quat())
    omega = tuple(RNG.normal(0.0, 2.0, 3))
    omega_d = tuple(RNG.normal(0.0, 1.0, 3))
    omega_d_dot = tuple(RNG.normal(0.0, 3.0, 3))
    return q, omega, q_d, omega_d, omega_d_dot


def test_consistent_law_makes_v2_decrease_as_derived():
    smc = seed_attitude_smc(AttitudeLaw.CONSISTENT)
    checked = 0
    while checked < 40:
        state = random_attitude_state()
        q, omega, q_d, omega_d, omega_d_dot = state
        if smc.error_quaternion(q, q_d)[3] < 0.2:
            continue  # keep away from q_e = 0, where the short-rotation choice switches
        out = smc.update(q, omega, q_d, omega_d, omega_d_dot)
        predicted = derived_v2_rate(smc, out)
        numeric = v2_rate_numeric(smc, state, out.torque_Nm)
        assert numeric < 0.0
        assert numeric == pytest.approx(predicted, rel=1e-5, abs=1e-7)
        checked += 1


def test_printed_law_breaks_the_derived_v2_rate():
    """The seed's printed law (+ k_q J η_e, unrotated Ω̇_d) does not give its own V̇2 bound."""
    smc = seed_attitude_smc(AttitudeLaw.PRINTED)
    mismatches = 0
    for _ in range(20):
        state = random_attitude_state()
        q, omega, q_d, omega_d, omega_d_dot = state
        if smc.error_quaternion(q, q_d)[3] < 0.2:
            continue
        out = smc.update(q, omega, q_d, omega_d, omega_d_dot)
        predicted = derived_v2_rate(smc, out)
        numeric = v2_rate_numeric(smc, state, out.torque_Nm)
        mismatches += abs(numeric - predicted) > 1e-3 * max(1.0, abs(predicted))
    assert mismatches >= 10


def test_controller_output_is_blind_to_the_sign_of_q_and_q_d():
    smc = seed_attitude_smc()
    for _ in range(30):
        q, omega, q_d, omega_d, omega_d_dot = random_attitude_state()
        ref = smc.update(q, omega, q_d, omega_d, omega_d_dot).torque_Nm
        for qa, qb in ((quat.negate(q), q_d), (q, quat.negate(q_d)),
                       (quat.negate(q), quat.negate(q_d))):
            assert np.allclose(smc.update(qa, omega, qb, omega_d, omega_d_dot).torque_Nm, ref,
                               atol=1e-12)


EIGHT_ATTITUDES = [
    quat.IDENTITY,
    quat.from_euler_zyx(math.pi / 2, 0, 0),
    quat.from_euler_zyx(0, math.pi / 2 - 0.01, 0),
    quat.from_euler_zyx(0, 0, math.pi / 2),
    quat.from_euler_zyx(-math.pi / 2, 0, 0),
    quat.from_euler_zyx(0, 0, -math.pi / 2),
    quat.from_euler_zyx(0.4, -0.7, 2.6),
    quat.from_euler_zyx(-2.9, 0.3, 1.2),
]


def fly_attitude(start, target, flip_rng, duration_s=2.5):
    """Attitude loop at 500 Hz on the seed's rigid body (physics 1 kHz), the measured Q and
    the setpoint Q_d each negated at random steps. Returns (final q_e, path length in rad)."""
    smc = seed_attitude_smc()
    vehicle = load_vehicle("seed_quad")
    plant = Plant(vehicle, IdealActuators(vehicle), 1000)
    plant.reset((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), start, (0.0, 0.0, 0.0))
    from autopilot.mixer import Mixer
    mixer = Mixer(vehicle.arm_length_m, vehicle.yaw_moment_coeff_m)
    path = 0.0
    previous = plant.state.attitude
    for _ in range(int(duration_s * 500)):
        measured = plant.state.attitude
        desired = target
        if flip_rng.random() < 0.3:
            measured = quat.negate(measured)
        if flip_rng.random() < 0.3:
            desired = quat.negate(desired)
        out = smc.update(measured, plant.state.body_rate_rad_s, desired, vec.ZERO, vec.ZERO)
        rotors = mixer.mix(0.0, out.torque_Nm)
        plant.step(rotors)
        plant.step(rotors)
        path += quat.angle_between(previous, plant.state.attitude)
        previous = plant.state.attitude
    final_error = smc.error_quaternion(plant.state.attitude, target)
    return final_error[3], path


def test_attitude_converges_from_all_pairs_of_eight_without_unwinding():
    flip_rng = np.random.default_rng(42)
    for start in EIGHT_ATTITUDES:
        for target in EIGHT_ATTITUDES:
            q_e, path = fly_attitude(start, target, flip_rng)
            initial = quat.angle_between(start, target)
            assert q_e > 0.9999, (start, target, q_e)
            # The short way: never more than the initial angle plus a small overshoot,
            # never the 2π − θ of an unwinding controller.
            assert path <= 1.1 * initial + 0.05, (start, target, initial, path)


# --- q_e < 0: the error quaternion's other sign ---------------------------------------------------
# The seed's attitude gains, copied by hand: Lambda = 10 I, K_Omega = 15 I, rho2 = 15, k_q = 15;
# eps2 = 1 rad/s is this project's choice (README).
SEED_LAMBDA, SEED_K_OMEGA, SEED_RHO2, SEED_KQ, EPS2 = 10.0, 15.0, 15.0, 15.0, 1.0


def test_a_negative_scalar_error_is_flown_the_short_way_analytically():
    """Q_d⁻¹ ⊗ Q = (n sin 100°, cos 100°), a 200° turn about n whose scalar part is negative,
    is the 160° turn about −n: the controller takes η_e = −n sin 80°, q_e = cos 80° > 0, and at
    rest (Ω = Ω_d = Ω̇_d = 0) its torque is the closed form −(K_Ω + ρ2/(‖s2‖+ε2)) s2 − k_q η_e
    with s2 = Λ η_e: it turns the vehicle back by 160°, not on by 200°."""
    smc = seed_attitude_smc()
    n = vec.scale(1.0 / math.sqrt(14.0), (1.0, -2.0, 3.0))
    half = math.radians(100.0)
    desired = quat.from_euler_zyx(0.3, -0.2, 1.1)
    raw = (*vec.scale(math.sin(half), n), math.cos(half))
    attitude = quat.multiply(desired, raw)
    assert quat.multiply(quat.conjugate(desired), attitude)[3] < 0.0   # the q_e < 0 path
    out = smc.update(attitude, vec.ZERO, desired, vec.ZERO, vec.ZERO)
    eta = vec.scale(-math.sin(math.radians(80.0)), n)
    assert out.error[3] == pytest.approx(math.cos(math.radians(80.0)), abs=1e-12)
    assert np.allclose(out.error[:3], eta, atol=1e-12)
    s2 = vec.scale(SEED_LAMBDA, eta)
    gain = SEED_K_OMEGA + SEED_RHO2 / (vec.norm(s2) + EPS2)
    expected = tuple(-gain * s - SEED_KQ * e for s, e in zip(s2, eta))
    assert np.allclose(out.torque_Nm, expected, rtol=1e-12, atol=1e-12)
    assert vec.dot(out.torque_Nm, n) > 0.0  # towards +n: back the short way (−200° = +160°)


def _fly_seed(seconds: float, antipodal: bool):
    """The seed in process for ``seconds`` (its runner's loop); with ``antipodal`` the plant
    starts at −Q(0), the same attitude, while the cascade is started from +Q(0), so every
    step's Q_d⁻¹ ⊗ Q has a negative scalar part. Returns (positions, attitudes, raw q_e)."""
    from autopilot.control.cascade import Cascade
    from sitl_plant.plant import make_plant
    from sitl_plant.scenario import load_scenario
    scenario = load_scenario("seed")
    plant = make_plant(scenario)
    cascade = Cascade(scenario.controller)
    cascade.reset(plant.state.vehicle_state())
    if antipodal:
        st = plant.state
        plant.reset(st.position_m, st.velocity_m_s, quat.negate(st.attitude), st.body_rate_rad_s)
    trajectory = scenario.trajectory()
    divider = cascade.position_divider
    substeps = scenario.physics_steps_per_attitude_step
    positions, attitudes, raw_q_e = [], [], []
    setpoint = trajectory.setpoint(0.0)
    for tick in range(round(seconds * scenario.controller.attitude_hz)):
        state = plant.state.vehicle_state()
        if tick % divider == 0:
            setpoint = trajectory.setpoint(tick / scenario.controller.attitude_hz)
        out = cascade.step(tick, state, setpoint)
        raw_q_e.append(quat.multiply(quat.conjugate(out.desired_attitude), state.attitude)[3])
        positions.append(plant.state.position_m)
        attitudes.append(plant.state.attitude)
        for _ in range(substeps):
            plant.step(out.rotor_thrust_N)
    return np.array(positions), np.array(attitudes), np.array(raw_q_e)


def test_the_seed_flown_from_the_antipodal_quaternion_is_the_same_flight_bit_for_bit():
    """Q and −Q are one attitude. Started from −Q(0) (the sign a sensor or a link may hand
    over), the seed flies through the q_e < 0 path at every step, and the flight is the normal
    one exactly: the same positions to the last bit, the attitude exactly negated. The
    antipodal start the golden flights (all from +Q(0)) never fly."""
    p, q, raw = _fly_seed(3.0, antipodal=False)
    p_anti, q_anti, raw_anti = _fly_seed(3.0, antipodal=True)
    assert np.all(raw > 0.0) and np.all(raw_anti < 0.0)
    assert np.array_equal(p_anti.view(np.uint8), p.view(np.uint8))
    assert np.array_equal(q_anti.view(np.uint8), (-q).view(np.uint8))


def _plain_update(smc, attitude, body_rate, desired, desired_rate, desired_accel):
    """``AttitudeSMC.update`` as first written, with the quaternion and vector helpers: the
    written-out update must give these very floats."""
    err = smc.error_quaternion(attitude, desired)
    eta, q_e = err[:3], err[3]
    j, lam = smc.inertia, smc.lam
    rate_d_body = quat.rotate_inverse(err, desired_rate)
    rate_error = vec.sub(body_rate, rate_d_body)
    eta_cross = vec.cross(eta, rate_error)
    eta_dot = tuple(0.5 * (q_e * rate_error[i] + eta_cross[i]) for i in range(3))
    s2 = tuple(rate_error[i] + lam[i] * eta[i] for i in range(3))
    if smc.law is AttitudeLaw.CONSISTENT:
        accel_ff = quat.rotate_inverse(err, desired_accel)
        kq_term = tuple(-smc.k_q * eta[i] for i in range(3))
    else:
        accel_ff = desired_accel
        kq_term = tuple(smc.k_q * j[i] * eta[i] for i in range(3))
    gyro = vec.cross(body_rate, vec.mul(j, body_rate))
    transport = vec.cross(rate_error, rate_d_body)
    switching = smc.rho2 / (vec.norm(s2) + smc.eps2)
    torque = tuple(gyro[i] + j[i] * (accel_ff[i] - transport[i]) - j[i] * lam[i] * eta_dot[i]
                   - (smc.k_omega[i] + switching) * s2[i] + kq_term[i] for i in range(3))
    return torque, s2, err, rate_error


@pytest.mark.parametrize("law", list(AttitudeLaw))
def test_written_out_update_is_bit_identical_to_the_plain_form(law):
    smc = seed_attitude_smc(law)
    cases = [random_attitude_state() for _ in range(2000)]
    # and the edges: q_e = ±0 and negative before the short-rotation choice, zero rates
    q = quat.from_euler_zyx(0.3, -0.2, 1.1)
    cases += [(q, (0.0, 0.0, 0.0), q, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
              (q, (0.1, -0.2, 0.3), quat.negate(q), (0.0, 0.4, 0.0), (1.0, 0.0, -1.0)),
              (quat.IDENTITY, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.5, 0.0, 0.0),
               (0.0, 0.0, 0.0)),
              (quat.IDENTITY, (0.0, 0.0, 0.0), (-1.0, 0.0, 0.0, -0.0), (0.0, 0.0, 0.0),
               (0.0, 0.0, 0.0))]
    for case in cases:
        out = smc.update(*case)
        got = (out.torque_Nm, out.sliding_rad_s, out.error, out.rate_error_rad_s)
        want = _plain_update(smc, *case)
        # repr: the same floats to the last bit, -0.0 told from 0.0
        assert repr(got) == repr(tuple(tuple(v) for v in want)), case


def test_written_out_propagate_is_bit_identical_to_the_plain_form():
    """``propagate`` (Q_d advanced with Ω_d between position steps) against the helpers it
    writes out, on both branches of the rotation vector (the Taylor series below 1e-8 rad)."""
    from autopilot.control.attitude_reference import propagate
    from autopilot.control.types import AttitudeReference
    checked = 0
    for scale in (1.0, 1e-3, 1e-7, 1e-9):
        for _ in range(500):
            q_d = tuple(Rotation.random(random_state=RNG).as_quat())
            rate = tuple(RNG.normal(0.0, 2.0, 3) * scale)
            ref = AttitudeReference(attitude=q_d, body_rate_rad_s=rate, time_s=0.25)
            for time_s in (0.25, 0.252, 0.258):
                dt = time_s - ref.time_s
                want = (q_d if dt == 0.0 else
                        quat.multiply(q_d, quat.from_rotation_vector(vec.scale(dt, rate))))
                assert repr(propagate(ref, time_s)) == repr(want)
                checked += 1
    assert checked == 6000
