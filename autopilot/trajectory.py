"""Trajectories: time (s) -> PositionSetpoint. One interface, any number of shapes.

A trajectory is any object with ``setpoint(time_s) -> PositionSetpoint`` giving p_d, ṗ_d, p̈_d
(NED, m, m/s, m/s²) and ψ_d (rad). The autopilot can fly one onboard, and the ground-station
tools stream the same one as position targets.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from autopilot.control.types import PositionSetpoint
from autopilot.vec import Vec3, as_vec3


class Trajectory(Protocol):
    def setpoint(self, time_s: float) -> PositionSetpoint: ...


@dataclass(frozen=True)
class Lissajous:
    """The seed's curve, generalised:

        p_d(t) = origin + (a_x sin(ω_x t + φ_x), a_y sin(ω_y t + φ_y), v_z t)

    The seed: a = (0.5, 2.5) m, ω_x = ω_y = π/5 rad/s, φ = 0, v_z = +0.5 m/s (down in NED:
    SPEC erratum 6; −0.5 is the climbing variant), origin 0, ψ_d = 0.
    """

    amplitude_m: tuple[float, float] = (0.5, 2.5)
    angular_rate_rad_s: tuple[float, float] = (math.pi / 5.0, math.pi / 5.0)
    phase_rad: tuple[float, float] = (0.0, 0.0)
    z_rate_m_s: float = 0.5
    origin_m: Vec3 = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0

    def setpoint(self, time_s: float) -> PositionSetpoint:
        ax, ay = self.amplitude_m
        wx, wy = self.angular_rate_rad_s
        px, py = self.phase_rad
        sx, cx = math.sin(wx * time_s + px), math.cos(wx * time_s + px)
        sy, cy = math.sin(wy * time_s + py), math.cos(wy * time_s + py)
        o = self.origin_m
        return PositionSetpoint(
            position_m=(o[0] + ax * sx, o[1] + ay * sy, o[2] + self.z_rate_m_s * time_s),
            velocity_m_s=(ax * wx * cx, ay * wy * cy, self.z_rate_m_s),
            acceleration_m_s2=(-ax * wx * wx * sx, -ay * wy * wy * sy, 0.0),
            yaw_rad=self.yaw_rad,
        )


@dataclass(frozen=True)
class Hover:
    """Hold one point: p_d constant, ṗ_d = p̈_d = 0."""

    position_m: Vec3 = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0

    def setpoint(self, time_s: float) -> PositionSetpoint:
        return PositionSetpoint(position_m=self.position_m, yaw_rad=self.yaw_rad)


def from_config(config: dict) -> Trajectory:
    """Build a trajectory from a scenario's ``[trajectory]`` table (see scenario files)."""
    kind = config.get("kind", "lissajous")
    yaw = math.radians(float(config.get("yaw_deg", 0.0)))
    origin = as_vec3(config.get("origin_m", (0.0, 0.0, 0.0)), "trajectory.origin_m")
    if kind == "lissajous":
        return Lissajous(
            amplitude_m=tuple(float(a) for a in config.get("amplitude_m", (0.5, 2.5))),
            angular_rate_rad_s=tuple(float(w) for w in config.get(
                "angular_rate_rad_s", (math.pi / 5.0, math.pi / 5.0))),
            phase_rad=tuple(float(p) for p in config.get("phase_rad", (0.0, 0.0))),
            z_rate_m_s=float(config.get("z_rate_m_s", 0.5)),
            origin_m=origin,
            yaw_rad=yaw,
        )
    if kind == "hover":
        return Hover(position_m=origin, yaw_rad=yaw)
    raise ValueError(f"unknown trajectory kind {kind!r} (expected 'lissajous' or 'hover')")
