"""Stage 1 of the cascade: the position sliding-mode controller (the seed's "Step 1").

    e_p = p − p_d
    s1  = v − ṗ_d + k1 e_p
    F   = m [ g e3 − p̈_d + k1 (v − ṗ_d) + k2 s1 + ρ1 s1 / (‖s1‖ + ε1) ]

F (N, NED) is the force the rotors must produce *against* (m p̈ = m g e3 − F + δ_F), so the
desired body z axis (FRD, down) is F/‖F‖ and u1 = ‖F‖ (SPEC erratum 2: F is a force; the seed's
extra factor m in F = m R(Q_d) e3 u1 is dropped). With perfect attitude tracking this gives
ṡ1 = −k2 s1 − ρ1 s1/(‖s1‖ + ε1) + δ_F/m.

Discrete time (SPEC §4): near s1 = 0 the loop gain is k2 + ρ1/ε1, and a loop sampled at T is
free of chattering only while (k2 + ρ1/ε1) T < 2.
"""

from __future__ import annotations

from dataclasses import dataclass

from autopilot import vec
from autopilot.control.types import PositionSetpoint, VehicleState
from autopilot.frozen import slot_init
from autopilot.vec import Vec3


@slot_init
@dataclass(frozen=True, slots=True)
class PositionSMCOutput:
    """force_N : (3,) F in NED; sliding_m_s : (3,) s1; error_m : (3,) e_p."""

    force_N: Vec3
    sliding_m_s: Vec3
    error_m: Vec3


class PositionSMC:
    """Position SMC: (state, setpoint) -> F. Pure: no I/O, no clock of its own.

    Parameters
    ----------
    mass_kg, gravity_m_s2 : the model the controller assumes (m, g).
    k1 : 1/s, slope of the sliding surface. k2 : 1/s, linear reaching gain.
    rho1 : m/s², switching gain (ρ1 ≥ D_F/m makes δ_F matched). eps1 : m/s, boundary layer.
    """

    def __init__(self, mass_kg: float, gravity_m_s2: float, k1: float, k2: float,
                 rho1: float, eps1: float) -> None:
        for name, value in (("mass_kg", mass_kg), ("k1", k1), ("k2", k2), ("eps1", eps1)):
            if not value > 0.0:
                raise ValueError(f"{name} must be > 0, got {value}")
        if rho1 < 0.0:
            raise ValueError(f"rho1 must be >= 0, got {rho1}")
        self.mass_kg = mass_kg
        self.gravity_m_s2 = gravity_m_s2
        self.k1 = k1
        self.k2 = k2
        self.rho1 = rho1
        self.eps1 = eps1

    def loop_gain_times_period(self, period_s: float) -> float:
        """(k2 + ρ1/ε1) T: below 2 the sampled loop settles, above it it chatters (SPEC §4)."""
        return (self.k2 + self.rho1 / self.eps1) * period_s

    def update(self, state: VehicleState, setpoint: PositionSetpoint) -> PositionSMCOutput:
        error = vec.sub(state.position_m, setpoint.position_m)
        velocity_error = vec.sub(state.velocity_m_s, setpoint.velocity_m_s)
        k1 = self.k1
        s1 = (velocity_error[0] + k1 * error[0], velocity_error[1] + k1 * error[1],
              velocity_error[2] + k1 * error[2])
        switching = self.rho1 / (vec.norm(s1) + self.eps1)
        m = self.mass_kg
        a_d = setpoint.acceleration_m_s2
        k2 = self.k2
        force = (
            m * (-a_d[0] + k1 * velocity_error[0] + (k2 + switching) * s1[0]),
            m * (-a_d[1] + k1 * velocity_error[1] + (k2 + switching) * s1[1]),
            m * (self.gravity_m_s2 - a_d[2] + k1 * velocity_error[2] + (k2 + switching) * s1[2]),
        )
        return PositionSMCOutput(force_N=force, sliding_m_s=s1, error_m=error)
