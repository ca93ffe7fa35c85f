"""The seed's 6-DOF quadrotor model, integrated at a fixed step.

    m p̈ = −R(Q) u1 e3 + m g e3 + δ_F          (NED; thrust along −z of the FRD body)
    Q̇  = ½ [q I + η×; −ηᵀ] Ω                   (Q = (η, q) scalar-last, body -> NED)
    J Ω̇ = τ − Ω×JΩ + δ_τ                       (FRD)

with R(Q) the consistent body-to-inertial matrix (SPEC erratum 1). Classical RK4 with the
inputs (u1, τ) held over the step and the disturbance evaluated at each stage's time; the
quaternion is renormalised after every step.

Ground: a horizontal plane at z = ground_z_m (NED, so the vehicle is airborne while z < it).
A vehicle that reaches the plane stops on it (inelastic, no sliding or tipping: v = Ω = 0) and
rests there, reported by ``on_ground``, until its thrust lifts it off. ``ground_z_m = inf``
(or any plane the flight never reaches, as in the seed's scenario) is free space.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot import quaternion as quat
from autopilot.control.types import VehicleState
from autopilot.quaternion import Quat
from autopilot.vec import Vec3
from sitl_plant.actuators import ActuatorModel
from sitl_plant.disturbances import Disturbance, NoDisturbance
from sitl_plant.vehicle import VehicleParams


@dataclass(frozen=True, slots=True)
class PlantState:
    """The plant's true state at ``time_s``. Frames as in ``VehicleState``.

    on_ground : resting on the ground plane. specific_force_m_s2 : (3,) FRD, the thrust's
    acceleration over the last step, (0, 0, −u1/m): what an accelerometer reads, less the
    disturbance force (not yet modelled in the IMU) and contact forces.
    """

    time_s: float
    position_m: Vec3
    velocity_m_s: Vec3
    attitude: Quat
    body_rate_rad_s: Vec3
    on_ground: bool = False
    specific_force_m_s2: Vec3 = (0.0, 0.0, 0.0)

    def vehicle_state(self) -> VehicleState:
        return VehicleState(self.position_m, self.velocity_m_s, self.attitude,
                            self.body_rate_rad_s)


class Plant:
    """Rigid body + actuator model + disturbance + ground, advanced by ``step(command)``.

    physics_hz : integration rate (whole hertz). The time is ``tick / physics_hz`` with an
    integer tick, so it never drifts.
    """

    def __init__(self, vehicle: VehicleParams, actuators: ActuatorModel, physics_hz: int,
                 disturbance: Disturbance | None = None, ground_z_m: float = math.inf) -> None:
        if not isinstance(physics_hz, int) or physics_hz <= 0:
            raise ValueError(f"physics_hz must be a positive whole number, got {physics_hz!r}")
        self.vehicle = vehicle
        self.actuators = actuators
        self.physics_hz = physics_hz
        self.dt_s = 1.0 / physics_hz
        self.disturbance = disturbance or NoDisturbance()
        self.ground_z_m = float(ground_z_m)
        self.tick = 0
        self.state = PlantState(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), quat.IDENTITY,
                                (0.0, 0.0, 0.0))
        self.last_thrust_N = 0.0
        self.last_torque_Nm: Vec3 = (0.0, 0.0, 0.0)

    def reset(self, position_m: Vec3, velocity_m_s: Vec3, attitude: Quat,
              body_rate_rad_s: Vec3, tick: int = 0) -> None:
        self.tick = tick
        on_ground = position_m[2] >= self.ground_z_m
        if on_ground:
            position_m = (position_m[0], position_m[1], self.ground_z_m)
            velocity_m_s = body_rate_rad_s = (0.0, 0.0, 0.0)
        self.state = PlantState(tick * self.dt_s, position_m, velocity_m_s,
                                quat.normalize(attitude), body_rate_rad_s, on_ground)
        self.actuators.reset((0.0, 0.0, 0.0, 0.0))

    def _derivative(self, t: float, s: tuple, u1: float, tau: Vec3):
        """d/dt of the 13-vector (p, v, Q, Ω) as a flat tuple."""
        vx, vy, vz = s[3], s[4], s[5]
        x, y, z, w = s[6], s[7], s[8], s[9]
        p, q, r = s[10], s[11], s[12]
        veh = self.vehicle
        m = veh.mass_kg
        jx, jy, jz = veh.inertia_kg_m2
        force, torque = self.disturbance.wrench(t)
        a = u1 / m
        # R(Q) e3: the body z axis in NED (third column of the consistent R)
        bz0 = 2.0 * (x * z + w * y)
        bz1 = 2.0 * (y * z - w * x)
        bz2 = w * w - x * x - y * y + z * z
        ax = -a * bz0 + force[0] / m
        ay = -a * bz1 + force[1] / m
        az = veh.gravity_m_s2 - a * bz2 + force[2] / m
        # Q̇ = ½ [q I + η×; −ηᵀ] Ω
        dx = 0.5 * (w * p + y * r - z * q)
        dy = 0.5 * (w * q + z * p - x * r)
        dz = 0.5 * (w * r + x * q - y * p)
        dw = -0.5 * (x * p + y * q + z * r)
        # J Ω̇ = τ − Ω × JΩ + δ_τ  (J diagonal)
        hx, hy, hz = jx * p, jy * q, jz * r
        dp = (tau[0] - (q * hz - r * hy) + torque[0]) / jx
        dq = (tau[1] - (r * hx - p * hz) + torque[1]) / jy
        dr = (tau[2] - (p * hy - q * hx) + torque[2]) / jz
        return (vx, vy, vz, ax, ay, az, dx, dy, dz, dw, dp, dq, dr)

    def _free_acceleration_down(self, u1: float, t: float) -> float:
        """NED z acceleration the vehicle would have with no ground (for lift-off)."""
        x, y, z, w = self.state.attitude
        force, _ = self.disturbance.wrench(t)
        m = self.vehicle.mass_kg
        return self.vehicle.gravity_m_s2 - u1 / m * (w * w - x * x - y * y + z * z) + force[2] / m

    def step(self, rotor_command_N) -> PlantState:
        """Advance one physics step with the rotor commands (N, (4,)) held over it."""
        dt = self.dt_s
        u1, tau = self.actuators.step(tuple(rotor_command_N), dt)
        self.last_thrust_N, self.last_torque_Nm = u1, tau
        st = self.state
        t0 = self.tick * dt
        self.tick += 1
        t1 = self.tick * dt
        specific = (0.0, 0.0, -u1 / self.vehicle.mass_kg)
        if st.on_ground and self._free_acceleration_down(u1, t0) >= 0.0:
            # Resting: the ground carries the weight; nothing moves.
            self.state = PlantState(t1, st.position_m, (0.0, 0.0, 0.0), st.attitude,
                                    (0.0, 0.0, 0.0), True, (0.0, 0.0, 0.0))
            return self.state
        s0 = st.position_m + st.velocity_m_s + st.attitude + st.body_rate_rad_s
        h = 0.5 * dt
        f = self._derivative
        k1 = f(t0, s0, u1, tau)
        k2 = f(t0 + h, tuple(a + h * b for a, b in zip(s0, k1)), u1, tau)
        k3 = f(t0 + h, tuple(a + h * b for a, b in zip(s0, k2)), u1, tau)
        k4 = f(t1, tuple(a + dt * b for a, b in zip(s0, k3)), u1, tau)
        c = dt / 6.0
        s1 = tuple(a + c * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                   for a, b1, b2, b3, b4 in zip(s0, k1, k2, k3, k4))
        position = s1[0:3]
        velocity = s1[3:6]
        attitude = quat.normalize(s1[6:10])
        rate = s1[10:13]
        on_ground = False
        if position[2] >= self.ground_z_m:
            position = (position[0], position[1], self.ground_z_m)
            velocity = rate = (0.0, 0.0, 0.0)
            on_ground = True
        self.state = PlantState(t1, position, velocity, attitude, rate, on_ground,  # type: ignore[arg-type]
                                specific)
        return self.state
