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
from sitl_plant.vehicle import load_vehicle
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
