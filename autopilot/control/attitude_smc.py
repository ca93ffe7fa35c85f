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
        err = self.error_quaternion(attitude, desired)
        eta = (err[0], err[1], err[2])
        q_e = err[3]
        omega = body_rate_rad_s
        j = self.inertia
        lam = self.lam
        # Ω_d expressed in the body frame: R̃ᵀ Ω_d
        rate_d_body = quat.rotate_inverse(err, desired_rate_rad_s)
        rate_error = vec.sub(omega, rate_d_body)
        # η̇_e = ½ (q_e I + η_e×) Ω̃
        eta_cross = vec.cross(eta, rate_error)
        eta_dot = (0.5 * (q_e * rate_error[0] + eta_cross[0]),
                   0.5 * (q_e * rate_error[1] + eta_cross[1]),
                   0.5 * (q_e * rate_error[2] + eta_cross[2]))
        s2 = (rate_error[0] + lam[0] * eta[0], rate_error[1] + lam[1] * eta[1],
              rate_error[2] + lam[2] * eta[2])
        if self.law is AttitudeLaw.CONSISTENT:
            accel_ff = quat.rotate_inverse(err, desired_accel_rad_s2)
            kq_term = (-self.k_q * eta[0], -self.k_q * eta[1], -self.k_q * eta[2])
        else:
            accel_ff = desired_accel_rad_s2
            kq_term = (self.k_q * j[0] * eta[0], self.k_q * j[1] * eta[1], self.k_q * j[2] * eta[2])
        gyro = vec.cross(omega, vec.mul(j, omega))
        transport = vec.cross(rate_error, rate_d_body)
        switching = self.rho2 / (vec.norm(s2) + self.eps2)
        k_om = self.k_omega
        # per axis i: gyro + J (ff − transport) − J Λ η̇_e − (K_Ω + switching) s2 + kq_term,
        # written out for speed (same operations, same order)
        torque = (
            gyro[0] + j[0] * (accel_ff[0] - transport[0]) - j[0] * lam[0] * eta_dot[0]
            - (k_om[0] + switching) * s2[0] + kq_term[0],
            gyro[1] + j[1] * (accel_ff[1] - transport[1]) - j[1] * lam[1] * eta_dot[1]
            - (k_om[1] + switching) * s2[1] + kq_term[1],
            gyro[2] + j[2] * (accel_ff[2] - transport[2]) - j[2] * lam[2] * eta_dot[2]
            - (k_om[2] + switching) * s2[2] + kq_term[2],
        )
        return AttitudeSMCOutput(torque_Nm=torque, sliding_rad_s=s2, error=err,  # type: ignore[arg-type]
                                 rate_error_rad_s=rate_error)
