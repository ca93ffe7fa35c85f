"""``autopilot.quaternion``'s formulas as numba kernels of floats, for the compiled paths (the
cascade, the ESKF, the plant and the IMU: ``autopilot.control.cascade_kernels``,
``autopilot.estimation.eskf_kernels``, ``sitl_plant.dynamics_kernels``,
``sitl_plant.sensor_kernels``).

Each is the reference function's operations in its order (``njit`` compiles without
fastmath: no fused multiply-add, the process's libm; ``autopilot.jit``), on scalars, returning
a tuple, so a kernel gives the reference's floats to the last bit. Quaternions are scalar-last
(x, y, z, w), as everywhere in this project.
"""

from __future__ import annotations

import math

from autopilot.jit import njit


@njit
def qmul(ax, ay, az, aw, bx, by, bz, bw):
    """``quaternion.multiply(a, b)``: the Hamilton product a ⊗ b."""
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


@njit
def rotate(x, y, z, w, v0, v1, v2):
    """``quaternion.rotate((x, y, z, w), v)``: R(q) v. ``rotate(-x, -y, -z, w, v)`` is
    ``quaternion.rotate_inverse``, R(q)ᵀ v."""
    tx = 2.0 * (y * v2 - z * v1)
    ty = 2.0 * (z * v0 - x * v2)
    tz = 2.0 * (x * v1 - y * v0)
    return (v0 + w * tx + (y * tz - z * ty),
            v1 + w * ty + (z * tx - x * tz),
            v2 + w * tz + (x * ty - y * tx))


@njit
def from_rotation_vector(p0, p1, p2):
    """``quaternion.from_rotation_vector((p0, p1, p2))``: exp(φ/2), the rotation by ‖φ‖ (rad)
    about φ/‖φ‖, with the reference's Taylor series below 1e-8 rad."""
    angle = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
    if angle < 1e-8:
        k = 0.5 - angle * angle / 48.0
        return (k * p0, k * p1, k * p2, 1.0 - angle * angle / 8.0)
    k = math.sin(0.5 * angle) / angle
    return (k * p0, k * p1, k * p2, math.cos(0.5 * angle))
