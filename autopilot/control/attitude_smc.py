"""Stage 2 of the cascade: the attitude sliding-mode controller (the seed's "Step 2").

Error quaternion Q̃ = (η_e, q_e) = Q_d⁻¹ ⊗ Q, taken with q_e ≥ 0 (the short rotation, so the
controller never unwinds a full turn and is blind to the sign of Q and of Q_d). R̃ = R(Q̃) maps
the body frame to the desired body frame, so the desired rate seen in the body frame is R̃ᵀ Ω_d
(the seed writes R(Q̃) Ω_d with its printed R, which is this same matrix: SPEC erratum 1).

    Ω̃  = Ω − R̃ᵀ Ω_d
    η̇_e = ½ (q_e I + η_e×) Ω̃
    s2  = Ω̃ + Λ η_e
    V2  = ½ s2ᵀ J s2 + 2 k_q (1 − q_e),   V̇2 = s2ᵀ J ṡ2 + k_q η_eᵀ Ω̃

The consistent law (default; SPEC errata 3 and 4)

    τ = Ω×JΩ + J (R̃ᵀ Ω̇_d − Ω̃× R̃ᵀ Ω_d) − J Λ η̇_e − K_Ω s2 − ρ2 s2/(‖s2‖+ε2) − k_q η_e

gives V̇2 = −s2ᵀ K_Ω s2 − ρ2 ‖s2‖²/(‖s2‖+ε2) + s2ᵀ δ_τ − k_q η_eᵀ Λ η_e. The printed law
uses Ω̇_d unrotated and + k_q J η_e in place of − k_q η_e.

Discrete time (SPEC §4): the loop gain near s2 = 0 is (K_Ω + ρ2/ε2)/J; sampled at T the loop
is free of chattering only while (K_Ω + ρ2/ε2) T / J < 2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot import quaternion as quat
from autopilot import vec
from autopilot.control.types import AttitudeLaw
from autopilot.frozen import slot_init
from autopilot.quaternion import Quat
from autopilot.vec import Vec3


@slot_init
@dataclass(frozen=True, slots=True)
class AttitudeSMCOutput:
    """torque_Nm : (3,) τ, FRD. sliding_rad_s : (3,) s2. error : (4,) Q̃ with q_e ≥ 0.
    rate_error_rad_s : (3,) Ω̃, FRD."""

    torque_Nm: Vec3
    sliding_rad_s: Vec3
    error: Quat
    rate_error_rad_s: Vec3


class AttitudeSMC:
    """Attitude SMC: (Q, Ω, Q_d, Ω_d, Ω̇_d) -> τ. Pure and stateless between calls.

    Parameters
    ----------
    inertia_kg_m2 : (3,) diagonal of J. lambda_1_s : (3,) diagonal of Λ (1/s).
    k_omega_Nms : (3,) diagonal of K_Ω (N·m·s). rho2_Nm : ρ2 (N·m). eps2_rad_s : ε2 (rad/s).
    k_q_Nm : k_q (N·m). law : which form of the torque law.
    """

    def __init__(self, inertia_kg_m2: Vec3, lambda_1_s: Vec3, k_omega_Nms: Vec3, rho2_Nm: float,
                 eps2_rad_s: float, k_q_Nm: float, law: AttitudeLaw = AttitudeLaw.CONSISTENT) -> None:
        for name, values in (("inertia_kg_m2", inertia_kg_m2), ("lambda_1_s", lambda_1_s),
                             ("k_omega_Nms", k_omega_Nms)):
            if len(values) != 3 or not all(v > 0.0 for v in values):
                raise ValueError(f"{name} must be three positive numbers, got {values}")
        if not eps2_rad_s > 0.0:
            raise ValueError(f"eps2_rad_s must be > 0, got {eps2_rad_s}")
        if rho2_Nm < 0.0 or k_q_Nm < 0.0:
            raise ValueError("rho2_Nm and k_q_Nm must be >= 0")
        self.inertia = vec.as_vec3(inertia_kg_m2)
        self.lam = vec.as_vec3(lambda_1_s)
        self.k_omega = vec.as_vec3(k_omega_Nms)
        self.rho2 = float(rho2_Nm)
        self.eps2 = float(eps2_rad_s)
        self.k_q = float(k_q_Nm)
        self.law = AttitudeLaw(law)

    def loop_gain_times_period(self, period_s: float) -> float:
        """max_i (K_Ω,i + ρ2/ε2) T / J_i: below 2 the sampled loop settles (SPEC §4)."""
        return max((k + self.rho2 / self.eps2) * period_s / j
                   for k, j in zip(self.k_omega, self.inertia))

    @staticmethod
    def error_quaternion(attitude: Quat, desired: Quat) -> Quat:
        """Q̃ = Q_d⁻¹ ⊗ Q with q_e ≥ 0."""
        return quat.positive_scalar(quat.multiply(quat.conjugate(desired), attitude))

    def lyapunov(self, attitude: Quat, body_rate: Vec3, desired: Quat, desired_rate: Vec3) -> float:
        """V2 = ½ s2ᵀ J s2 + 2 k_q (1 − q_e), the seed's Lyapunov function (J·m²·... in N·m)."""
        err = self.error_quaternion(attitude, desired)
        rate_error = vec.sub(body_rate, quat.rotate_inverse(err, desired_rate))
        s2 = vec.add(rate_error, vec.mul(self.lam, err[:3]))
        return 0.5 * vec.dot(s2, vec.mul(self.inertia, s2)) + 2.0 * self.k_q * (1.0 - err[3])

    def update(self, attitude: Quat, body_rate_rad_s: Vec3, desired: Quat,
               desired_rate_rad_s: Vec3, desired_accel_rad_s2: Vec3) -> AttitudeSMCOutput:
        """τ for the attitude ``attitude`` (body FRD -> NED, scalar-last), the body rate
        ``body_rate_rad_s`` (FRD, rad/s) and the desired attitude, rate and angular
        acceleration (the reference's Q_d, Ω_d and Ω̇_d, in the desired body frame).

        The law of the module doc, written out for speed (it runs at every attitude step): the
        same operations in the same order as with ``error_quaternion``, ``quat.rotate_inverse``
        and the ``vec`` helpers, so the floats are theirs (tests/test_attitude_smc.py holds it
        to that plain form, bit for bit)."""
        # Q̃ = Q_d⁻¹ ⊗ Q (quat.multiply(quat.conjugate(desired), attitude)), taken with q_e ≥ 0
        cx, cy, cz, cw = -desired[0], -desired[1], -desired[2], desired[3]
        bx, by, bz, bw = attitude
        ex = cw * bx + cx * bw + cy * bz - cz * by
        ey = cw * by - cx * bz + cy * bw + cz * bx
        ez = cw * bz + cx * by - cy * bx + cz * bw
        q_e = cw * bw - cx * bx - cy * by - cz * bz
        if not q_e >= 0.0:  # quat.positive_scalar
            ex, ey, ez, q_e = -ex, -ey, -ez, -q_e
        # R̃ᵀ v is quat.rotate_inverse(Q̃, v): v + q_e t + η' × t with t = 2 η' × v, η' = −η_e
        nx, ny, nz = -ex, -ey, -ez
        # Ω_d in the body frame, R̃ᵀ Ω_d
        v0, v1, v2 = desired_rate_rad_s
        tx, ty, tz = 2.0 * (ny * v2 - nz * v1), 2.0 * (nz * v0 - nx * v2), 2.0 * (nx * v1 - ny * v0)
        d0 = v0 + q_e * tx + (ny * tz - nz * ty)
        d1 = v1 + q_e * ty + (nz * tx - nx * tz)
        d2 = v2 + q_e * tz + (nx * ty - ny * tx)
        # Ω̃ = Ω − R̃ᵀ Ω_d
        w0, w1, w2 = body_rate_rad_s
        r0, r1, r2 = w0 - d0, w1 - d1, w2 - d2
        # η̇_e = ½ (q_e Ω̃ + η_e × Ω̃)
        eta_dot0 = 0.5 * (q_e * r0 + (ey * r2 - ez * r1))
        eta_dot1 = 0.5 * (q_e * r1 + (ez * r0 - ex * r2))
        eta_dot2 = 0.5 * (q_e * r2 + (ex * r1 - ey * r0))
        # s2 = Ω̃ + Λ η_e
        l0, l1, l2 = self.lam
        s0, s1, s2 = r0 + l0 * ex, r1 + l1 * ey, r2 + l2 * ez
        j0, j1, j2 = self.inertia
        k_q = self.k_q
        if self.law is AttitudeLaw.CONSISTENT:
            # the feedforward R̃ᵀ Ω̇_d, and − k_q η_e
            v0, v1, v2 = desired_accel_rad_s2
            tx, ty, tz = (2.0 * (ny * v2 - nz * v1), 2.0 * (nz * v0 - nx * v2),
                          2.0 * (nx * v1 - ny * v0))
            f0 = v0 + q_e * tx + (ny * tz - nz * ty)
            f1 = v1 + q_e * ty + (nz * tx - nx * tz)
            f2 = v2 + q_e * tz + (nx * ty - ny * tx)
            kq0, kq1, kq2 = -k_q * ex, -k_q * ey, -k_q * ez
        else:  # printed: Ω̇_d unrotated, and + k_q J η_e
            f0, f1, f2 = desired_accel_rad_s2
            kq0, kq1, kq2 = k_q * j0 * ex, k_q * j1 * ey, k_q * j2 * ez
        # Ω × JΩ (the gyroscopic term) and the transport term Ω̃ × R̃ᵀ Ω_d
        h0, h1, h2 = j0 * w0, j1 * w1, j2 * w2
        g0, g1, g2 = w1 * h2 - w2 * h1, w2 * h0 - w0 * h2, w0 * h1 - w1 * h0
        p0, p1, p2 = r1 * d2 - r2 * d1, r2 * d0 - r0 * d2, r0 * d1 - r1 * d0
        switching = self.rho2 / (math.sqrt(s0 * s0 + s1 * s1 + s2 * s2) + self.eps2)
        o0, o1, o2 = self.k_omega
        # per axis i: gyro + J (ff − transport) − J Λ η̇_e − (K_Ω + switching) s2 + kq_term
        torque = (g0 + j0 * (f0 - p0) - j0 * l0 * eta_dot0 - (o0 + switching) * s0 + kq0,
                  g1 + j1 * (f1 - p1) - j1 * l1 * eta_dot1 - (o1 + switching) * s1 + kq1,
                  g2 + j2 * (f2 - p2) - j2 * l2 * eta_dot2 - (o2 + switching) * s2 + kq2)
        # positional (torque_Nm, sliding_rad_s, error, rate_error_rad_s): a class called with
        # keywords builds a dict of them first
        return AttitudeSMCOutput(torque, (s0, s1, s2), (ex, ey, ez, q_e), (r0, r1, r2))
