"""Control allocation for a quadrotor in the X configuration, PX4's motor order.

Rotor thrusts f (N, shape (4,)) and the body wrench w = (u1, τx, τy, τz) (N, N·m, FRD) are
related by w = M f with, for arm length l and a = l/√2, yaw-moment coefficient k (m):

    rotor   position (x fwd, y right)   spin (seen from above)   τz per newton
    1       (+a, +a) front right        CCW                      +k
    2       (−a, −a) rear left          CCW                      +k
    3       (+a, −a) front left         CW                       −k
    4       (−a, +a) rear right         CW                       −k

Thrust acts along −z of the body, so a rotor at (x, y) gives τ = (−y f, x f, ±k f).
The autopilot mixes (u1, τ) into four rotor commands with ``Mixer``; the plant's actuator
model turns rotor commands back into a wrench with the same matrix (``allocation_matrix``).
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.vec import Vec3

ROTOR_COUNT = 4


def allocation_matrix(arm_length_m: float, yaw_moment_coeff_m: float) -> np.ndarray:
    """M, shape (4, 4): rotor thrusts (N) -> (u1 N, τx, τy, τz N·m)."""
    if not arm_length_m > 0.0 or not yaw_moment_coeff_m > 0.0:
        raise ValueError("arm_length_m and yaw_moment_coeff_m must be > 0")
    a = arm_length_m / math.sqrt(2.0)
    k = yaw_moment_coeff_m
    return np.array([
        [1.0, 1.0, 1.0, 1.0],
        [-a, a, a, -a],
        [a, -a, a, -a],
        [k, k, -k, -k],
    ])


class Mixer:
    """(u1, τ) -> rotor thrust commands (N), unbounded: limits belong to the actuators."""

    def __init__(self, arm_length_m: float, yaw_moment_coeff_m: float) -> None:
        inverse = np.linalg.inv(allocation_matrix(arm_length_m, yaw_moment_coeff_m))
        self._rows = tuple(tuple(float(x) for x in row) for row in inverse)

    def mix(self, thrust_N: float, torque_Nm: Vec3) -> tuple[float, float, float, float]:
        tx, ty, tz = torque_Nm[0], torque_Nm[1], torque_Nm[2]
        r0, r1, r2, r3 = self._rows
        # M⁻¹ (u1, τ), row by row (written out for speed; same sums in the same order)
        return (r0[0] * thrust_N + r0[1] * tx + r0[2] * ty + r0[3] * tz,
                r1[0] * thrust_N + r1[1] * tx + r1[2] * ty + r1[3] * tz,
                r2[0] * thrust_N + r2[1] * tx + r2[2] * ty + r2[3] * tz,
                r3[0] * thrust_N + r3[1] * tx + r3[2] * ty + r3[3] * tz)
