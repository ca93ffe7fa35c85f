"""The seed's 6-DOF quadrotor model, integrated at a fixed step.

    m p̈ = −R(Q) u1 e3 + m g e3 + δ_F          (NED; thrust along −z of the FRD body)
    Q̇  = ½ [q I + η×; −ηᵀ] Ω                   (Q = (η, q) scalar-last, body -> NED)
    J Ω̇ = τ − Ω×JΩ + δ_τ                       (FRD)

with R(Q) the consistent body-to-inertial matrix (SPEC erratum 1). Classical RK4 with the
inputs (u1, τ) held over the step and the disturbance evaluated at each stage's time; the
quaternion is renormalised after every step.

Ground: a horizontal plane at z = ground_z_m (NED, so the vehicle is airborne while z < it),
a contact the vehicle can rest on, lift off from and tip over on. ``ground_z_m = inf`` (or any
plane the flight never reaches, as in the seed's scenario) is free space.

- Touchdown: the step that ends with the centre of mass at or below the plane. The vehicle
  stops there (inelastic, no bounce or sliding: z = ground_z_m, v = Ω = 0), and the contact is
  recorded (``Contact``: time, downward speed at contact, tilt from level, tipped or not) in
  ``Plant.contacts`` and as ``PlantState.contact`` (the latest one, carried on).
- Upright (tilt at most ``tip_over_deg``): it rests at the attitude it touched down with,
  reported by ``on_ground``, until its thrust lifts it off (the net vertical force points up).
- Tipped (tilt beyond ``tip_over_deg``): a vehicle whose centre of mass is h above the plane of
  its feet, the feet at l from the centre, topples once the tilt exceeds atan(l/h); the default
  45 deg is a vehicle as tall (h) as it is wide (l), and ``plant.tip_over_deg`` in a scenario sets
  it (0 < tip_over_deg <= 90). The model: it falls to the nearest resting attitude, on its side
  (body z horizontal, tilt 90 deg) when tilted less than 135 deg, upside down (180 deg) beyond,
  turning about the horizontal axis it was tilted about (heading and tilt direction kept), and
  stays there until the run ends: its thrust points along or into the ground, so it never lifts
  off (``Plant.tipped``; the motors' force is taken by the ground, friction holds it). A vehicle
  that starts on the ground tilted beyond the angle (``reset``) lies tipped from the start (not
  counted as a touchdown).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot import quaternion as quat
from autopilot.control.types import VehicleState
from autopilot.frozen import slot_init
from autopilot.quaternion import Quat
from autopilot.vec import Vec3
from sitl_plant.actuators import ActuatorModel
from sitl_plant.disturbances import Disturbance, NoDisturbance
from autopilot.airframe import VehicleParams


TIP_OVER_DEG_DEFAULT = 45.0
"""atan(l / h) for a vehicle whose centre of mass is as high above its feet as they are wide."""


@dataclass(frozen=True, slots=True)
class Contact:
    """A touchdown. time_s : the step's end; speed_m_s : the downward (NED z) speed at contact;
    tilt_deg : the angle between body z and the vertical at contact; tipped : beyond the
    tip-over angle, so it toppled and lies on its side or upside down."""

    time_s: float
    speed_m_s: float
    tilt_deg: float
    tipped: bool


@slot_init
@dataclass(frozen=True, slots=True)
class PlantState:
    """The plant's true state at ``time_s``. Frames as in ``VehicleState``.

    on_ground : resting on the ground plane. specific_force_m_s2 : (3,) FRD, the thrust's
    acceleration over the last step, (0, 0, −u1/m): what an accelerometer reads, less the
    disturbance force (not yet modelled in the IMU) and contact forces. contact : the latest
    touchdown so far (None before the first).
    """

    time_s: float
    position_m: Vec3
    velocity_m_s: Vec3
    attitude: Quat
    body_rate_rad_s: Vec3
    on_ground: bool = False
    specific_force_m_s2: Vec3 = (0.0, 0.0, 0.0)
    contact: Contact | None = None

    def vehicle_state(self) -> VehicleState:
        return VehicleState(self.position_m, self.velocity_m_s, self.attitude,
                            self.body_rate_rad_s)


class Plant:
    """Rigid body + actuator model + disturbance + ground, advanced by ``step(command)``.

    physics_hz : integration rate (whole hertz). The time is ``tick / physics_hz`` with an
    integer tick, so it never drifts. tip_over_deg : the tilt beyond which a vehicle on the
    ground topples (see the module doc). contacts : every touchdown, in order; tipped : it lies
    toppled (for good).
    """

    def __init__(self, vehicle: VehicleParams, actuators: ActuatorModel, physics_hz: int,
                 disturbance: Disturbance | None = None, ground_z_m: float = math.inf,
                 tip_over_deg: float = TIP_OVER_DEG_DEFAULT) -> None:
        if not isinstance(physics_hz, int) or physics_hz <= 0:
            raise ValueError(f"physics_hz must be a positive whole number, got {physics_hz!r}")
        if not 0.0 < tip_over_deg <= 90.0:
            raise ValueError(f"tip_over_deg must be in (0, 90], got {tip_over_deg!r}")
        self.tip_over_deg = float(tip_over_deg)
        self._cos_tip = math.cos(math.radians(self.tip_over_deg))
        self.contacts: list[Contact] = []
        self.tipped = False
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
        self._wrench_t = math.nan  # the time of the cached wrench (see ``_wrench``)
        self._wrench_of = None
        self._wrench_value = None

    def reset(self, position_m: Vec3, velocity_m_s: Vec3, attitude: Quat,
              body_rate_rad_s: Vec3, tick: int = 0) -> None:
        self.tick = tick
        self.contacts = []
        self.tipped = False
        attitude = quat.normalize(attitude)
        on_ground = position_m[2] >= self.ground_z_m
        if on_ground:
            position_m = (position_m[0], position_m[1], self.ground_z_m)
            velocity_m_s = body_rate_rad_s = (0.0, 0.0, 0.0)
            if _cos_tilt(attitude) < self._cos_tip:
                attitude = _resting_attitude(attitude)
                self.tipped = True
        self.state = PlantState(tick * self.dt_s, position_m, velocity_m_s,
                                attitude, body_rate_rad_s, on_ground)
        self.actuators.reset((0.0, 0.0, 0.0, 0.0))

    def _derivative(self, t: float, s: tuple, u1: float, tau: Vec3):
        """d/dt of the 13-vector (p, v, Q, Ω) as a flat tuple: the plain form of what ``step``
        computes unrolled (tests/test_plant.py holds the two to the same bits)."""
        veh = self.vehicle
        jx, jy, jz = veh.inertia_kg_m2
        return _rates(s[3], s[4], s[5], s[6], s[7], s[8], s[9], s[10], s[11], s[12], u1, tau,
                      self.disturbance.wrench(t), veh.mass_kg, veh.gravity_m_s2, jx, jy, jz)

    def _free_acceleration_down(self, u1: float, t: float, attitude: Quat) -> float:
        """NED z acceleration the vehicle at ``attitude`` would have with no ground (for
        lift-off)."""
        x, y, z, w = attitude
        force, _ = self._wrench(t)
        m = self.vehicle.mass_kg
        return self.vehicle.gravity_m_s2 - u1 / m * (w * w - x * x - y * y + z * z) + force[2] / m

    def _wrench(self, t: float):
        """The disturbance at ``t``, from the cache when it holds ``t`` (see ``advance``)."""
        dist = self.disturbance
        if getattr(dist, "pure", False) and t == self._wrench_t and dist is self._wrench_of:
            return self._wrench_value
        return dist.wrench(t)

    def step(self, rotor_command_N) -> PlantState:
        """Advance one physics step with the rotor commands (N, (4,)) held over it."""
        return self.advance(rotor_command_N, 1)

    def advance(self, rotor_command_N, steps: int) -> PlantState:
        """Advance ``steps`` physics steps (the steps of one attitude period) with the rotor
        commands (N, (4,)) held over them; the state after the last.

        Classical RK4, unrolled for speed: the same operations in the same order as
        ``a + h * k`` over the 13-vector with ``_derivative`` (see ``_rates``) at each stage,
        so the floats are those of the plain form. Stage positions are not formed: the
        derivative does not read them. The steps' constants are read once and the state
        between steps stays in locals: one PlantState is built, after the last (the one that
        ``steps`` steps of the plain form end with, to the bit: tests/test_plant.py). The
        ValueError of a quaternion that cannot be normalised leaves ``state`` as it was at
        the call.
        """
        command = tuple(rotor_command_N)
        dt = self.dt_s
        actuators = self.actuators
        veh = self.vehicle
        m = veh.mass_kg
        g = veh.gravity_m_s2
        jx, jy, jz = veh.inertia_kg_m2
        h = 0.5 * dt
        c = dt / 6.0
        dist = self.disturbance
        pure = getattr(dist, "pure", False)
        ground_z = self.ground_z_m
        rates = _rates
        st = self.state
        position, velocity, attitude, rate = (st.position_m, st.velocity_m_s, st.attitude,
                                              st.body_rate_rad_s)
        on_ground, specific, contact = st.on_ground, st.specific_force_m_s2, st.contact
        t1 = st.time_s
        for _ in range(steps):
            u1, tau = actuators.step(command, dt)
            self.last_thrust_N, self.last_torque_Nm = u1, tau
            t0 = self.tick * dt
            self.tick += 1
            t1 = self.tick * dt
            if on_ground and (self.tipped or self._free_acceleration_down(u1, t0, attitude)
                              >= 0.0):
                # Resting (or lying toppled): the ground carries the weight; nothing moves.
                velocity = rate = specific = (0.0, 0.0, 0.0)
                continue
            specific = (0.0, 0.0, -u1 / m)
            px, py, pz = position
            vx, vy, vz = velocity
            x, y, z, w = attitude
            p, q, r = rate
            tm = t0 + h
            if pure:
                # A function of time alone: once per distinct time. k2 and k3 share t0 + h, and
                # this step's t1 is the next step's t0 (both tick * dt), so it is kept.
                w0 = self._wrench(t0)
                w2 = w3 = dist.wrench(tm)
                w1 = dist.wrench(t1)
                self._wrench_t, self._wrench_of, self._wrench_value = t1, dist, w1
            else:  # one call per stage, in the stages' order
                w0, w2, w3, w1 = dist.wrench(t0), dist.wrench(tm), dist.wrench(tm), dist.wrench(t1)
            # k = (v, a, Q̇, Ω̇): the position rate of each stage is that stage's velocity
            a1 = rates(vx, vy, vz, x, y, z, w, p, q, r, u1, tau, w0, m, g, jx, jy, jz)
            v1x, v1y, v1z, a1x, a1y, a1z, d1x, d1y, d1z, d1w, d1p, d1q, d1r = a1
            a2 = rates(vx + h * a1x, vy + h * a1y, vz + h * a1z,
                       x + h * d1x, y + h * d1y, z + h * d1z, w + h * d1w,
                       p + h * d1p, q + h * d1q, r + h * d1r, u1, tau, w2, m,
                       g, jx, jy, jz)
            v2x, v2y, v2z, a2x, a2y, a2z, d2x, d2y, d2z, d2w, d2p, d2q, d2r = a2
            a3 = rates(vx + h * a2x, vy + h * a2y, vz + h * a2z,
                       x + h * d2x, y + h * d2y, z + h * d2z, w + h * d2w,
                       p + h * d2p, q + h * d2q, r + h * d2r, u1, tau, w3, m,
                       g, jx, jy, jz)
            v3x, v3y, v3z, a3x, a3y, a3z, d3x, d3y, d3z, d3w, d3p, d3q, d3r = a3
            a4 = rates(vx + dt * a3x, vy + dt * a3y, vz + dt * a3z,
                       x + dt * d3x, y + dt * d3y, z + dt * d3z, w + dt * d3w,
                       p + dt * d3p, q + dt * d3q, r + dt * d3r, u1, tau, w1, m,
                       g, jx, jy, jz)
            v4x, v4y, v4z, a4x, a4y, a4z, d4x, d4y, d4z, d4w, d4p, d4q, d4r = a4
            position = (px + c * (v1x + 2.0 * v2x + 2.0 * v3x + v4x),
                        py + c * (v1y + 2.0 * v2y + 2.0 * v3y + v4y),
                        pz + c * (v1z + 2.0 * v2z + 2.0 * v3z + v4z))
            velocity = (vx + c * (a1x + 2.0 * a2x + 2.0 * a3x + a4x),
                        vy + c * (a1y + 2.0 * a2y + 2.0 * a3y + a4y),
                        vz + c * (a1z + 2.0 * a2z + 2.0 * a3z + a4z))
            x = x + c * (d1x + 2.0 * d2x + 2.0 * d3x + d4x)
            y = y + c * (d1y + 2.0 * d2y + 2.0 * d3y + d4y)
            z = z + c * (d1z + 2.0 * d2z + 2.0 * d3z + d4z)
            w = w + c * (d1w + 2.0 * d2w + 2.0 * d3w + d4w)
            rate = (p + c * (d1p + 2.0 * d2p + 2.0 * d3p + d4p),
                    q + c * (d1q + 2.0 * d2q + 2.0 * d3q + d4q),
                    r + c * (d1r + 2.0 * d2r + 2.0 * d3r + d4r))
            # quat.normalize, inlined (same sum, same divisions)
            n = math.sqrt(x * x + y * y + z * z + w * w)
            if not n > 0.0 or not math.isfinite(n):
                quat.normalize((x, y, z, w))  # raises its ValueError
            attitude = (x / n, y / n, z / n, w / n)
            if position[2] >= ground_z:
                if not on_ground:
                    contact, attitude = self._touchdown(t1, velocity[2], attitude)
                position = (position[0], position[1], ground_z)
                velocity = rate = (0.0, 0.0, 0.0)
                on_ground = True
            else:
                on_ground = False
        self.state = PlantState(t1, position, velocity, attitude, rate, on_ground, specific,
                                contact)
        return self.state

    def _touchdown(self, time_s: float, speed_m_s: float, attitude: Quat):
        """Record a touchdown at ``attitude``; topple it when tilted beyond the tip-over angle.
        Returns the Contact and the attitude it rests at."""
        cos_tilt = _cos_tilt(attitude)
        tipped = cos_tilt < self._cos_tip
        contact = Contact(time_s, speed_m_s, math.degrees(math.acos(max(-1.0, min(1.0, cos_tilt)))),
                          tipped)
        self.contacts.append(contact)
        if tipped:
            self.tipped = True
            attitude = _resting_attitude(attitude)
        return contact, attitude


def _cos_tilt(attitude: Quat) -> float:
    """cos of the angle between the body z axis and the NED vertical (1 level, -1 inverted)."""
    x, y, z, w = attitude
    return w * w - x * x - y * y + z * z


def _resting_attitude(attitude: Quat) -> Quat:
    """Where a toppled vehicle comes to rest: tilted to 90 deg (on its side) when it is tilted
    less than 135 deg, else to 180 deg (upside down), turned about the horizontal axis it is
    tilted about, so heading and tilt direction stay."""
    x, y, z, w = attitude
    bz = (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), w * w - x * x - y * y + z * z)
    tilt = math.acos(max(-1.0, min(1.0, bz[2])))
    rest = math.pi / 2 if tilt < 0.75 * math.pi else math.pi
    axis = (-bz[1], bz[0], 0.0)  # down x bz: the horizontal axis that tilts down onto bz
    norm = math.hypot(axis[0], axis[1])
    if norm < 1e-12:  # level (cannot topple) or exactly upside down (already at rest)
        return attitude
    turn = rest - tilt
    k = turn / norm
    return quat.normalize(quat.multiply(quat.from_rotation_vector((axis[0] * k, axis[1] * k,
                                                                   0.0)), attitude))


def _rates(vx, vy, vz, x, y, z, w, p, q, r, u1, tau, wrench, m, g, jx, jy, jz):
    """d/dt of (p, v, Q, Ω) at velocity v, attitude Q = (x, y, z, w) and rate Ω = (p, q, r),
    with thrust u1, torque tau (3,) and the disturbance's wrench (force (3,), torque (3,));
    mass m, gravity g, J = diag(jx, jy, jz). Returns the flat 13-tuple (v, p̈, Q̇, Ω̇).

    Called with plain positional arguments only: a call with ``*`` (the wrench unpacked into
    force and torque, as this took them before) is CPython's generic call, which builds an
    argument tuple, where a plain call of a Python function is specialised: 0.05–0.1 µs of
    ~0.9 a call in a timeit, about 1 µs of an attitude period's eight calls in
    ``bench/plant_kernel.py`` (docs/performance.md, "After ccc70e2")."""
    force, torque = wrench
    a = u1 / m
    # R(Q) e3: the body z axis in NED (third column of the consistent R)
    bz0 = 2.0 * (x * z + w * y)
    bz1 = 2.0 * (y * z - w * x)
    bz2 = w * w - x * x - y * y + z * z
    ax = -a * bz0 + force[0] / m
    ay = -a * bz1 + force[1] / m
    az = g - a * bz2 + force[2] / m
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
