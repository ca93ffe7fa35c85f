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


@dataclass(frozen=True)
class SmoothStart:
    """``trajectory`` entered from rest: its clock τ(t) speeds up from 0 to 1 over
    ``ramp_s`` on a quintic, so the setpoint starts at rest with zero acceleration and jerk
    and is continuous in all three (a vehicle holding ``trajectory.setpoint(0)`` joins it
    without a step). For t ≥ ramp_s, τ = t − ramp_s / 2: the same curve, half a ramp late.

        τ'(t) = 10u³ − 15u⁴ + 6u⁵,  τ(t) = ramp_s (2.5u⁴ − 3u⁵ + u⁶),  u = t / ramp_s
        p = p_c(τ), v = v_c(τ) τ', a = a_c(τ) τ'² + v_c(τ) τ''   (t < 0: the start, at rest)
    """

    trajectory: Trajectory
    ramp_s: float = 2.0

    def clock(self, time_s: float) -> tuple[float, float, float]:
        """(τ, τ', τ'') at ``time_s``."""
        r = self.ramp_s
        if time_s <= 0.0:
            return 0.0, 0.0, 0.0
        if time_s >= r:
            return time_s - 0.5 * r, 1.0, 0.0
        u = time_s / r
        tau = r * u ** 4 * (2.5 - 3.0 * u + u * u)
        rate = u ** 3 * (10.0 - 15.0 * u + 6.0 * u * u)
        accel = 30.0 * u * u * (1.0 - u) ** 2 / r
        return tau, rate, accel

    def setpoint(self, time_s: float) -> PositionSetpoint:
        tau, rate, accel = self.clock(time_s)
        sp = self.trajectory.setpoint(tau)
        v, a = sp.velocity_m_s, sp.acceleration_m_s2
        return PositionSetpoint(
            position_m=sp.position_m,
            velocity_m_s=(v[0] * rate, v[1] * rate, v[2] * rate),
            acceleration_m_s2=tuple(ai * rate * rate + vi * accel  # type: ignore[arg-type]
                                    for ai, vi in zip(a, v)),
            yaw_rad=sp.yaw_rad)


class Brake:
    """A smooth way from a setpoint in motion to one at rest (or at a final velocity): what
    holding modes fly when entered in flight, so the setpoint stays continuous in position,
    velocity, acceleration and jerk across a mode change. A step in any of them reaches the
    attitude loop: position and velocity steps step the force (a jump in Q_d), acceleration
    steps step the tilt rate, jerk steps the tilt acceleration — and the differenced Ω̇_d turns
    each jump into a torque spike.

    Per axis, with E = exp(−t/T), Δv = v0 − v_f and w(t) = Δv + b t + c t²:
        v(t) = v_f + E w(t)            v(0) = v0, v̇(0) = a0, v̈(0) = 0, v -> v_f
        b = a0 + Δv / T,  c = (2 b / T − Δv / T²) / 2
        p(t) = p0 + v_f t + Δv T (1 − E) + b T² (1 − E (1 + t/T))
                 + c T³ (2 − E (2 + 2 t/T + t²/T²))
    frames NED, metres, seconds; T = ``time_constant_s``. The incoming jerk is taken as zero (a held
    or slowly varying acceleration).
    """

    def __init__(self, t0_s: float, setpoint: PositionSetpoint, time_constant_s: float) -> None:
        self.t0_s = t0_s
        self.p0 = setpoint.position_m
        self.v0 = setpoint.velocity_m_s
        self.a0 = setpoint.acceleration_m_s2
        self.yaw_rad = setpoint.yaw_rad
        self.tc = time_constant_s

    def setpoint(self, now_s: float, final_velocity_m_s: Vec3 = (0.0, 0.0, 0.0)) -> PositionSetpoint:
        t = max(0.0, now_s - self.t0_s)
        T = self.tc
        x = t / T
        e = math.exp(-x)
        p, v, a = [], [], []
        for p0, v0, a0, vf in zip(self.p0, self.v0, self.a0, final_velocity_m_s):
            dv = v0 - vf
            b = a0 + dv / T
            c = (2.0 * b / T - dv / (T * T)) / 2.0
            w = dv + b * t + c * t * t
            v.append(vf + e * w)
            a.append(e * (b + 2.0 * c * t - w / T))
            p.append(p0 + vf * t + dv * T * (1.0 - e) + b * T * T * (1.0 - e * (1.0 + x))
                     + c * T ** 3 * (2.0 - e * (2.0 + 2.0 * x + x * x)))
        return PositionSetpoint(tuple(p), tuple(v), tuple(a), self.yaw_rad)  # type: ignore[arg-type]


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
