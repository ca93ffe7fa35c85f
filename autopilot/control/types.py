"""The values that pass between the plant, the trajectory and the stages of the cascade.

Frames: positions and velocities in the inertial NED frame (metres, metres per second), body
rates and torques in the body FRD frame, attitudes as scalar-last quaternions body -> NED.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from autopilot.frozen import slot_init
from autopilot.quaternion import IDENTITY, Quat
from autopilot.vec import ZERO, Vec3


@slot_init
@dataclass(frozen=True, slots=True)
class VehicleState:
    """Rigid-body state as the controller sees it.

    position_m, velocity_m_s : (3,) NED
    attitude : (4,) quaternion (x, y, z, w), body FRD -> NED
    body_rate_rad_s : (3,) FRD
    """

    position_m: Vec3 = ZERO
    velocity_m_s: Vec3 = ZERO
    attitude: Quat = IDENTITY
    body_rate_rad_s: Vec3 = ZERO


@slot_init
@dataclass(frozen=True, slots=True)
class PositionSetpoint:
    """A point of a trajectory: p_d and its first two derivatives (NED), and the desired yaw.

    position_m : (3,) NED, velocity_m_s : (3,), acceleration_m_s2 : (3,), yaw_rad : heading
    about NED z (0 = north).
    """

    position_m: Vec3 = ZERO
    velocity_m_s: Vec3 = ZERO
    acceleration_m_s2: Vec3 = ZERO
    yaw_rad: float = 0.0


@slot_init
@dataclass(frozen=True, slots=True)
class AttitudeReference:
    """What the outer loop hands the attitude loop.

    attitude : (4,) desired Q_d (x, y, z, w), desired body -> NED, valid at time_s
    body_rate_rad_s : (3,) Ω_d in the desired body frame
    body_accel_rad_s2 : (3,) Ω̇_d in the desired body frame
    thrust_N : u1, the total thrust magnitude along −z of the body
    time_s : the time the reference was computed (simulation time)
    """

    attitude: Quat = IDENTITY
    body_rate_rad_s: Vec3 = ZERO
    body_accel_rad_s2: Vec3 = ZERO
    thrust_N: float = 0.0
    time_s: float = 0.0


class AttitudeLaw(str, Enum):
    """Which form of the seed's attitude torque law the attitude SMC uses (SPEC errata 3, 4)."""

    CONSISTENT = "consistent"
    """τ ... − k_q η_e, and the feed-forward R(Q̃)ᵀ Ω̇_d: V2 provably non-increasing."""

    PRINTED = "printed"
    """τ ... + k_q J η_e, and Ω̇_d unrotated: the formula exactly as the seed prints it."""
