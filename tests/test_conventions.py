"""Frames and quaternion conventions: the seed's kinematics decide R(Q) (SPEC erratum 1)."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from autopilot import quaternion as quat

RNG = np.random.default_rng(20261212)


def random_quaternions(n):
    return [tuple(q) for q in Rotation.random(n, random_state=RNG).as_quat()]


def integrate_kinematics(q0, omega_body, duration_s):
    """The seed's Q̇ = ½ [q I + η×; −ηᵀ] Ω, integrated to tight tolerance, constant Ω."""
    def rhs(_t, y):
        x, yv, z, w = y
        p, q, r = omega_body
        eta = np.array([x, yv, z])
        skew = np.array([[0, -z, yv], [z, 0, -x], [-yv, x, 0]])
        deta = 0.5 * (w * np.eye(3) + skew) @ np.array([p, q, r])
        dw = -0.5 * eta @ np.array([p, q, r])
        return [*deta, dw]
    sol = solve_ivp(rhs, (0.0, duration_s), q0, rtol=1e-12, atol=1e-12)
    return tuple(sol.y[:, -1] / np.linalg.norm(sol.y[:, -1]))


def test_rotation_matrix_matches_scipy_scalar_last():
    for q in random_quaternions(50):
        expected = Rotation.from_quat(q).as_matrix()  # scipy: (x, y, z, w), active
        assert np.allclose(quat.rotation_matrix(q), expected, atol=1e-12)


def test_kinematics_obey_consistent_R_not_the_printed_one():
    """Integrate the seed's kinematics for a constant body rate: a vector fixed in the body,
    seen in the inertial frame, must move as R(Q(t)) says. Only the consistent R does so."""
    omega = (0.3, -0.7, 1.1)
    q0 = quat.from_euler_zyx(0.2, -0.1, 0.4)
    q1 = integrate_kinematics(q0, omega, 1.5)
    # Closed form: Q(t) = Q0 ⊗ exp(Ω t / 2) for constant body rate
    expected = quat.multiply(q0, quat.from_rotation_vector(tuple(1.5 * w for w in omega)))
    assert np.allclose(q1, expected, atol=1e-9)
    # The body x axis in the inertial frame, by finite rotation of the body rate
    r_true = Rotation.from_quat(q0).as_matrix() @ Rotation.from_rotvec(1.5 * np.array(omega)).as_matrix()
    assert np.allclose(quat.rotation_matrix(q1), r_true, atol=1e-8)
    assert not np.allclose(quat.rotation_matrix_printed(q1), r_true, atol=1e-3)
    assert np.allclose(np.array(quat.rotation_matrix_printed(q1)).T, r_true, atol=1e-8)


def test_hamilton_product_matches_scipy_composition():
    for a, b in zip(random_quaternions(20), random_quaternions(20)):
        expected = (Rotation.from_quat(a) * Rotation.from_quat(b)).as_quat()
        got = quat.multiply(a, b)
        assert abs(abs(np.dot(got, expected)) - 1.0) < 1e-12


def test_rotate_matches_matrix_and_inverse():
    v = (0.3, -1.2, 2.5)
    for q in random_quaternions(20):
        assert np.allclose(quat.rotate(q, v), np.array(quat.rotation_matrix(q)) @ v, atol=1e-12)
        assert np.allclose(quat.rotate_inverse(q, quat.rotate(q, v)), v, atol=1e-12)


def test_from_matrix_inverts_rotation_matrix_including_near_180_degrees():
    cases = random_quaternions(50) + [quat.from_rotation_vector((math.pi - 1e-9, 0, 0)),
                                      quat.from_rotation_vector((0, math.pi, 0)),
                                      quat.from_rotation_vector((0, 0, -math.pi + 1e-6))]
    for q in cases:
        back = quat.from_matrix(quat.rotation_matrix(q))
        assert back[3] >= 0.0
        assert abs(abs(quat.dot(back, q)) - 1.0) < 1e-9


def test_euler_zyx_matches_scipy_and_round_trips():
    for roll, pitch, yaw in [(0.1, -0.2, 0.3), (-1.0, 0.5, 2.5), (0.0, 0.0, -3.0)]:
        q = quat.from_euler_zyx(roll, pitch, yaw)
        expected = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()
        assert abs(abs(np.dot(q, expected)) - 1.0) < 1e-12
        assert np.allclose(quat.to_euler_zyx(q), (roll, pitch, yaw), atol=1e-12)


def test_rotation_vector_log_exp_round_trip_short_way():
    for q in random_quaternions(30):
        phi = quat.to_rotation_vector(q)
        assert np.linalg.norm(phi) <= math.pi + 1e-12
        assert abs(abs(quat.dot(quat.from_rotation_vector(phi), q)) - 1.0) < 1e-12
        # −Q is the same attitude: same rotation vector
        assert np.allclose(quat.to_rotation_vector(quat.negate(q)), phi, atol=1e-12)


def test_seed_initial_attitude_is_at_least_20_degrees():
    q = quat.from_euler_zyx(*np.radians([10.0, -10.0, 20.0]))
    angle = math.degrees(quat.angle_between(q, quat.IDENTITY))
    assert angle == pytest.approx(25.15, abs=0.01)
