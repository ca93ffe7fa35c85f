"""Unit quaternions in the seed's convention: Q = (q1, q2, q3, q) = (η, q), scalar LAST.

Hamilton product. A quaternion Q describes the attitude of a frame B relative to a frame I
(body FRD relative to inertial NED in this project): ``rotation_matrix(Q)`` maps vectors
expressed in B to I, and the kinematics are

    Q̇ = ½ Q ⊗ (Ω, 0) = ½ [q I + η×; −ηᵀ] Ω,    Ω the body rate expressed in B,

exactly the seed's. This is also the order and meaning of ``scipy.spatial.transform.Rotation``
(``from_quat``/``as_quat`` are scalar-last, active rotations). MAVLink carries (w, x, y, z):
that conversion lives in the link codec and nowhere else.

Erratum 1 of SPEC.md: under these kinematics the body-to-inertial matrix is
R = (q² − ηᵀη) I + 2ηηᵀ + 2q η×. The seed prints −2q η×, the transpose; it is kept here as
``rotation_matrix_printed`` only so that the tests can show which one the kinematics obey.

All functions take and return plain tuples of floats: quaternions shape (4,), vectors (3,),
matrices as three rows of three.
"""

from __future__ import annotations

import math

from autopilot.vec import Vec3

Quat = tuple[float, float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]

IDENTITY: Quat = (0.0, 0.0, 0.0, 1.0)


def multiply(a: Quat, b: Quat) -> Quat:
    """Hamilton product a ⊗ b, both scalar-last."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def conjugate(a: Quat) -> Quat:
    """Conjugate (the inverse of a unit quaternion)."""
    return (-a[0], -a[1], -a[2], a[3])


def normalize(a: Quat) -> Quat:
    n = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2] + a[3] * a[3])
    if not n > 0.0 or not math.isfinite(n):
        raise ValueError(f"cannot normalise quaternion {a}")
    return (a[0] / n, a[1] / n, a[2] / n, a[3] / n)


def negate(a: Quat) -> Quat:
    return (-a[0], -a[1], -a[2], -a[3])


def dot(a: Quat, b: Quat) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]


def positive_scalar(a: Quat) -> Quat:
    """The representative of ±a with a non-negative scalar part (the short rotation)."""
    return a if a[3] >= 0.0 else (-a[0], -a[1], -a[2], -a[3])


def rotation_matrix(a: Quat) -> Mat3:
    """R(Q), body to inertial: R = (q² − ηᵀη) I + 2ηηᵀ + 2q η× (the consistent form)."""
    x, y, z, w = a
    return (
        (w * w + x * x - y * y - z * z, 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)),
        (2.0 * (x * y + w * z), w * w - x * x + y * y - z * z, 2.0 * (y * z - w * x)),
        (2.0 * (x * z - w * y), 2.0 * (y * z + w * x), w * w - x * x - y * y + z * z),
    )


def rotation_matrix_printed(a: Quat) -> Mat3:
    """The seed's printed R = (q² − ηᵀη) I + 2ηηᵀ − 2q η×: the transpose of ``rotation_matrix``."""
    r = rotation_matrix(a)
    return ((r[0][0], r[1][0], r[2][0]), (r[0][1], r[1][1], r[2][1]), (r[0][2], r[1][2], r[2][2]))


def rotate(a: Quat, v: Vec3) -> Vec3:
    """R(Q) v: a vector expressed in the body frame, re-expressed in the inertial frame."""
    x, y, z, w = a
    return _rotate(x, y, z, w, v[0], v[1], v[2])


def rotate_inverse(a: Quat, v: Vec3) -> Vec3:
    """R(Q)ᵀ v: a vector expressed in the inertial frame, re-expressed in the body frame."""
    # rotate(conjugate(a), v) without the intermediate tuple (same operations)
    return _rotate(-a[0], -a[1], -a[2], a[3], v[0], v[1], v[2])


def _rotate(x: float, y: float, z: float, w: float, v0: float, v1: float, v2: float) -> Vec3:
    # v + 2w (η × v) + 2 η × (η × v)
    tx = 2.0 * (y * v2 - z * v1)
    ty = 2.0 * (z * v0 - x * v2)
    tz = 2.0 * (x * v1 - y * v0)
    return (
        v0 + w * tx + (y * tz - z * ty),
        v1 + w * ty + (z * tx - x * tz),
        v2 + w * tz + (x * ty - y * tx),
    )


def from_matrix(m: Mat3) -> Quat:
    """Unit quaternion of a proper rotation matrix (Shepperd's method), scalar non-negative."""
    trace = m[0][0] + m[1][1] + m[2][2]
    if trace > 0.0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = ((m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s, 0.25 * s)
    elif m[0][0] > m[1][1] and m[0][0] > m[2][2]:
        s = 2.0 * math.sqrt(1.0 + m[0][0] - m[1][1] - m[2][2])
        q = (0.25 * s, (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s, (m[2][1] - m[1][2]) / s)
    elif m[1][1] > m[2][2]:
        s = 2.0 * math.sqrt(1.0 + m[1][1] - m[0][0] - m[2][2])
        q = ((m[0][1] + m[1][0]) / s, 0.25 * s, (m[1][2] + m[2][1]) / s, (m[0][2] - m[2][0]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m[2][2] - m[0][0] - m[1][1])
        q = ((m[0][2] + m[2][0]) / s, (m[1][2] + m[2][1]) / s, 0.25 * s, (m[1][0] - m[0][1]) / s)
    return positive_scalar(normalize(q))


def from_rotation_vector(phi: Vec3) -> Quat:
    """exp(φ/2): the rotation by angle ‖φ‖ (rad) about the axis φ/‖φ‖."""
    angle = math.sqrt(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2])
    if angle < 1e-8:
        # Taylor series: sin(θ/2)/θ ≈ 1/2 − θ²/48, cos(θ/2) ≈ 1 − θ²/8
        k = 0.5 - angle * angle / 48.0
        return (k * phi[0], k * phi[1], k * phi[2], 1.0 - angle * angle / 8.0)
    k = math.sin(0.5 * angle) / angle
    return (k * phi[0], k * phi[1], k * phi[2], math.cos(0.5 * angle))


def to_rotation_vector(a: Quat) -> Vec3:
    """log: the rotation vector φ (rad) of the short rotation ±a, ‖φ‖ ≤ π."""
    x, y, z, w = positive_scalar(a)
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return (2.0 * x, 2.0 * y, 2.0 * z)
    k = 2.0 * math.atan2(s, w) / s
    return (k * x, k * y, k * z)


def from_euler_zyx(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Quat:
    """Attitude from aerospace Euler angles (yaw about z, then pitch about y, then roll about x)."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def to_euler_zyx(a: Quat) -> Vec3:
    """(roll, pitch, yaw) in rad of an attitude, the inverse of ``from_euler_zyx``."""
    x, y, z, w = a
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (roll, pitch, yaw)


def angle_between(a: Quat, b: Quat) -> float:
    """The angle (rad, in [0, π]) of the short rotation taking attitude a to attitude b."""
    return 2.0 * math.acos(min(1.0, abs(dot(a, b))))
