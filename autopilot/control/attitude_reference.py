"""Between the two SMC stages: thrust and desired attitude from F, and Ω_d, Ω̇_d from Q_d.

``ThrustAttitudeExtraction`` (the end of the seed's Step 1):
    u1 = ‖F‖,  z_B,d = F/‖F‖ (body z, FRD: down),  x_C = (cos ψ_d, sin ψ_d, 0),
    y_B,d = z_B,d × x_C / ‖·‖,  x_B,d = y_B,d × z_B,d,  R_d = [x_B,d  y_B,d  z_B,d],  Q_d = q(R_d).

``DesiredRateEstimator``: how Ω_d and Ω̇_d are obtained (the seed only says "derived from Q_d").
Q_d depends on F and so on the measured state, so its analytic derivative needs the vehicle's
acceleration including the unknown disturbance, and Ω̇_d would need the trajectory's snap and
the derivative of the boundary-layer term. Instead, each new Q_d,k (one per position step T)
is differenced against the previous one:

    Ω_d,k  = log(Q_d,k−1⁻¹ ⊗ Q_d,k) / T     (desired body frame, the short rotation)
    Ω̇_d,k = (Ω_d,k − Ω_d,k−1) / T

and between position steps the attitude loop is given Q_d propagated with that rate,
Q_d(t) = Q_d,k ⊗ exp(Ω_d,k (t − t_k) / 2), so its setpoint is a smooth ramp rather than a
100 Hz staircase (a staircase puts a step into s2 every position period, which the attitude
loop's high gain turns into torque chatter). SPEC erratum 5 measures what Ω_d = 0 costs: 40×
the tracking error. ``feedforward=False`` gives that variant (Ω_d = Ω̇_d = 0, Q_d held).

On an estimated state Q_d carries the estimate's noise (through F), and the second difference
multiplies it by 1/T² (10⁴ at 100 Hz): J Ω̇_d becomes torque chatter of tens of N·m. With
``cutoff_hz`` > 0 both difference quotients pass a first-order low-pass of that cutoff (each
its own, α = 1 − exp(−2π f_c T)):

    Ω_d,k  = Ω_d,k−1 + α (log(Q_d,k−1⁻¹ ⊗ Q_d,k)/T − Ω_d,k−1)
    Ω̇_d,k = Ω̇_d,k−1 + α ((Ω_d,k − Ω_d,k−1)/T − Ω̇_d,k−1)

a feed-forward that lags by about 1/(2π f_c) per stage and no longer amplifies the noise;
the feedback loops are untouched (Q_d itself is not filtered). 0 (the default, and the seed's
scenarios) is the plain differencing above, bit for bit.
"""

from __future__ import annotations

import math

from autopilot import quaternion as quat
from autopilot import vec
from autopilot.control.types import AttitudeReference
from autopilot.quaternion import Quat
from autopilot.vec import Vec3

MIN_THRUST_N = 1e-6
"""Below this ‖F‖ the thrust direction is undefined: keep the previous desired attitude."""


class ThrustAttitudeExtraction:
    """F (N, NED) and ψ_d (rad) -> (u1 in N, Q_d scalar-last). Pure apart from sign continuity:
    it remembers the last Q_d only to return the representative closest to it (Q and −Q are the
    same attitude; a sign flip between steps would otherwise look like a full turn to Ω_d)."""

    def __init__(self) -> None:
        self._last: Quat = quat.IDENTITY

    def reset(self, attitude: Quat = quat.IDENTITY) -> None:
        self._last = attitude

    def update(self, force_N: Vec3, yaw_rad: float) -> tuple[float, Quat]:
        thrust = vec.norm(force_N)
        if thrust < MIN_THRUST_N:
            return thrust, self._last
        z_b = vec.scale(1.0 / thrust, force_N)
        x_c = (math.cos(yaw_rad), math.sin(yaw_rad), 0.0)
        y_b = vec.cross(z_b, x_c)
        n = vec.norm(y_b)
        if n < 1e-9:
            # Thrust axis along the heading (a 90° pitch): keep the previous body y axis.
            y_prev = quat.rotate(self._last, (0.0, 1.0, 0.0))
            y_b = vec.sub(y_prev, vec.scale(vec.dot(y_prev, z_b), z_b))
            n = vec.norm(y_b)
        y_b = vec.scale(1.0 / n, y_b)
        x_b = vec.cross(y_b, z_b)
        r_d = ((x_b[0], y_b[0], z_b[0]), (x_b[1], y_b[1], z_b[1]), (x_b[2], y_b[2], z_b[2]))
        q_d = quat.from_matrix(r_d)
        if quat.dot(q_d, self._last) < 0.0:
            q_d = quat.negate(q_d)
        self._last = q_d
        return thrust, q_d


class DesiredRateEstimator:
    """Q_d samples at the position rate -> AttitudeReference with Ω_d, Ω̇_d (see module doc).

    The difference quotients divide by the time between the two samples (T in steady running).
    feedforward : False for Ω_d = Ω̇_d = 0 and Q_d held (SPEC erratum 5).
    """

    def __init__(self, feedforward: bool = True, cutoff_hz: float = 0.0) -> None:
        self.feedforward = feedforward
        self.cutoff_hz = float(cutoff_hz)
        self._previous: AttitudeReference | None = None
        self._have_rate = False

    def reset(self) -> None:
        self._previous = None
        self._have_rate = False

    def update(self, time_s: float, attitude: Quat, thrust_N: float) -> AttitudeReference:
        previous = self._previous
        rate: Vec3 = vec.ZERO
        accel: Vec3 = vec.ZERO
        if self.feedforward and previous is not None and time_s > previous.time_s:
            dt = time_s - previous.time_s
            inv_dt = 1.0 / dt
            step = quat.multiply(quat.conjugate(previous.attitude), attitude)
            rate = vec.scale(inv_dt, quat.to_rotation_vector(step))
            if self.cutoff_hz > 0.0:
                alpha = 1.0 - math.exp(-2.0 * math.pi * self.cutoff_hz * dt)
                last_rate = previous.body_rate_rad_s if self._have_rate else rate
                rate = vec.add(last_rate, vec.scale(alpha, vec.sub(rate, last_rate)))
                if self._have_rate:
                    raw = vec.scale(inv_dt, vec.sub(rate, previous.body_rate_rad_s))
                    accel = vec.add(previous.body_accel_rad_s2,
                                    vec.scale(alpha, vec.sub(raw, previous.body_accel_rad_s2)))
            elif self._have_rate:
                accel = vec.scale(inv_dt, vec.sub(rate, previous.body_rate_rad_s))
            self._have_rate = True
        reference = AttitudeReference(attitude=attitude, body_rate_rad_s=rate,
                                      body_accel_rad_s2=accel, thrust_N=thrust_N, time_s=time_s)
        self._previous = reference
        return reference


def propagate(reference: AttitudeReference, time_s: float) -> Quat:
    """Q_d at ``time_s``: the reference's attitude advanced with its constant Ω_d."""
    dt = time_s - reference.time_s
    rate = reference.body_rate_rad_s
    if dt == 0.0 or rate == vec.ZERO:
        return reference.attitude
    # quat.multiply(Q_d, quat.from_rotation_vector(vec.scale(dt, Ω_d))), written out (it runs
    # at every attitude step): the same operations in the same order
    p0, p1, p2 = dt * rate[0], dt * rate[1], dt * rate[2]
    angle = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
    if angle < 1e-8:  # from_rotation_vector's Taylor series
        k = 0.5 - angle * angle / 48.0
        bw = 1.0 - angle * angle / 8.0
    else:
        k = math.sin(0.5 * angle) / angle
        bw = math.cos(0.5 * angle)
    bx, by, bz = k * p0, k * p1, k * p2
    ax, ay, az, aw = reference.attitude
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)
