"""Control allocation for a quadrotor in the X configuration, PX4's motor order.

Rotor thrusts f (N, shape (4,)) and the body wrench w = (u1, τx, τy, τz) (N, N·m, FRD) are
related by w = M f with, for arm length l and a = l/√2, yaw-moment coefficient k (m):

    rotor   position (x fwd, y right)   spin (seen from above)   τz per newton
    1       (+a, +a) front right        CCW                      +k
    2       (−a, −a) rear left          CCW                      +k
    3       (+a, −a) front left         CW                       −k
    4       (−a, +a) rear right         CW                       −k

Thrust acts along −z of the body, so a rotor at (x, y) gives τ = (−y f, x f, ±k f).
The autopilot mixes (u1, τ) into four rotor commands with ``Mixer`` (unbounded: the seed's
idealized world) or ``Allocator`` (inside the rotors' range, PX4's desaturation); the plant's
actuator model turns rotor commands back into a wrench with the same matrix
(``allocation_matrix``).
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


def allocation_inverse(arm_length_m: float, yaw_moment_coeff_m: float) -> np.ndarray:
    """M⁻¹, shape (4, 4): (u1, τx, τy, τz) -> rotor thrusts, in closed form.

    For the X frame every rotor takes a quarter of u1, ±1/(4a) N per N·m of roll and of pitch
    (the sign of −y and of x of its position) and ±1/(4k) N per N·m of yaw (its spin). Closed form rather than
    ``np.linalg.inv`` so the mixer does not depend on the BLAS/LAPACK build (for this
    project's vehicles the two agree to the last bit: tests/test_mixer.py).
    """
    if not arm_length_m > 0.0 or not yaw_moment_coeff_m > 0.0:
        raise ValueError("arm_length_m and yaw_moment_coeff_m must be > 0")
    a = arm_length_m / math.sqrt(2.0)
    r = 1.0 / (4.0 * a)
    y = 1.0 / (4.0 * yaw_moment_coeff_m)
    return np.array([
        [0.25, -r, r, y],
        [0.25, r, -r, y],
        [0.25, r, r, -y],
        [0.25, -r, -r, -y],
    ])


class Mixer:
    """(u1, τ) -> rotor thrust commands (N), unbounded: the seed's idealized world, where the
    actuators apply any wrench (``Allocator`` keeps the commands inside the rotors' range)."""

    def __init__(self, arm_length_m: float, yaw_moment_coeff_m: float) -> None:
        inverse = allocation_inverse(arm_length_m, yaw_moment_coeff_m)
        self._rows = tuple(tuple(float(x) for x in row) for row in inverse)

    def mix(self, thrust_N: float, torque_Nm: Vec3) -> tuple[float, float, float, float]:
        tx, ty, tz = torque_Nm[0], torque_Nm[1], torque_Nm[2]
        r0, r1, r2, r3 = self._rows
        # M⁻¹ (u1, τ), row by row (written out for speed; same sums in the same order)
        return (r0[0] * thrust_N + r0[1] * tx + r0[2] * ty + r0[3] * tz,
                r1[0] * thrust_N + r1[1] * tx + r1[2] * ty + r1[3] * tz,
                r2[0] * thrust_N + r2[1] * tx + r2[2] * ty + r2[3] * tz,
                r3[0] * thrust_N + r3[1] * tx + r3[2] * ty + r3[3] * tz)


class Allocator:
    """(u1, τ) -> rotor thrusts (N), each inside [0, thrust_max_N], with PX4's priorities.

    PX4's sequential desaturation (``ControlAllocationSequentialDesaturation``) is the anchor:
    roll and pitch come first, then the collective thrust, and yaw is given up first.

    1. Roll and pitch: the rotors' differential part for (τx, τy); if its spread exceeds the
       rotor range, roll and pitch are scaled down together (their direction kept).
    2. Collective: u1/4 per rotor. Without airmode (PX4's default, MC_AIRMODE 0) the collective
       may only be *reduced* to unsaturate the top rotors; the roll and pitch part is then
       scaled down until the bottom rotors fit above 0, and the collective given back up to
       u1/4 where that made room. With ``airmode`` (MC_AIRMODE 1, roll/pitch) the collective
       is shifted either way as little as needed, so roll and pitch keep full authority at
       the price of thrust (also upward: the vehicle may climb while it corrects).
    3. Yaw: the largest fraction of τz that still fits without moving the above.

    lead_time_s : motor-lag compensation. The rotors follow their commands with a first-order
    lag of that time constant; the wrench asked for is led by it, w + lead (w − w_prev)/T (the
    inverse of the lag for a smooth demand), before the allocation. 0 turns it off.
    ``allocate`` returns the commands; ``saturated`` tells whether the last call gave
    anything up (roll/pitch, collective or yaw).
    """

    def __init__(self, arm_length_m: float, yaw_moment_coeff_m: float, thrust_max_N: float,
                 period_s: float, lead_time_s: float = 0.0, airmode: bool = False) -> None:
        if not thrust_max_N > 0.0 or not period_s > 0.0 or lead_time_s < 0.0:
            raise ValueError("thrust_max_N and period_s must be > 0, lead_time_s >= 0")
        inverse = allocation_inverse(arm_length_m, yaw_moment_coeff_m)
        self._rows = tuple(tuple(float(x) for x in row) for row in inverse)
        self.thrust_max_N = thrust_max_N
        self.lead = lead_time_s / period_s
        self.airmode = airmode
        self._previous: tuple[float, float, float, float] | None = None
        self.saturated = False

    def reset(self) -> None:
        self._previous = None

    def allocate(self, thrust_N: float, torque_Nm: Vec3) -> tuple[float, float, float, float]:
        u1, tx, ty, tz = thrust_N, torque_Nm[0], torque_Nm[1], torque_Nm[2]
        previous, self._previous = self._previous, (u1, tx, ty, tz)
        if self.lead and previous is not None:
            k = self.lead
            u1, tx, ty, tz = (u1 + k * (u1 - previous[0]), tx + k * (tx - previous[1]),
                              ty + k * (ty - previous[2]), tz + k * (tz - previous[3]))
        f_max = self.thrust_max_N
        rows = self._rows
        rp = [row[1] * tx + row[2] * ty for row in rows]
        yaw = [row[3] * tz for row in rows]
        exact = [row[0] * u1 + x + y for row, x, y in zip(rows, rp, yaw)]
        if min(exact) >= 0.0 and max(exact) <= f_max:   # inside the range: nothing to give up
            self.saturated = False
            return (exact[0], exact[1], exact[2], exact[3])
        saturated = False
        spread = max(rp) - min(rp)
        if spread > f_max:
            k = f_max / spread
            rp = [k * x for x in rp]
            saturated = True
        collective = 0.25 * u1
        if self.airmode:
            lo, hi = -min(rp), f_max - max(rp)
            if not lo <= collective <= hi:
                collective = min(hi, max(lo, collective))
                saturated = True
        else:
            collective = min(f_max, max(0.0, collective))
            top = f_max - max(rp)
            if collective > top:          # reduce the thrust for the top rotors
                collective = max(0.0, top)
                saturated = True
            bottom = -min(rp)
            if bottom > collective:       # then roll and pitch for the bottom ones
                k = collective / bottom
                rp = [k * x for x in rp]
                saturated = True
                collective = min(0.25 * u1, f_max - max(rp), f_max)
        base = [collective + x for x in rp]
        share = 1.0
        for b, y in zip(base, yaw):
            if y > 0.0 and b + y > f_max:
                share = min(share, (f_max - b) / y)
            elif y < 0.0 and b + y < 0.0:
                share = min(share, -b / y)
        if share < 1.0:
            saturated = True
        self.saturated = saturated
        f = [min(f_max, max(0.0, b + share * y)) for b, y in zip(base, yaw)]
        return (f[0], f[1], f[2], f[3])
