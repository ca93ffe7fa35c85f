"""The flight envelope around the SMC cascade: PX4's limits, applied where PX4 applies them.

Two pure stages, both at the position rate, both off in the seed's idealized world
(``ControllerConfig.envelope = None``):

``ReferenceGovernor`` (before the position SMC): the setpoint the SMC flies is always feasible.
A target stream that is itself feasible — within the velocity and acceleration limits, its
acceleration changing within the jerk limit and its heading within the yaw-rate limit, each
setpoint where the previous one's position, velocity and acceleration lead (to within
``STREAM_*_JUMP``: the few millimetres a late target's extrapolation leaves on a loaded link) —
passes through *unchanged* (the governor is "locked" onto it: the output is the target object
itself), so a smooth stream such as the seed's Lissajous is tracked exactly as without the
governor. Anything else (a position step, a velocity or acceleration over the limits, a target
the vehicle has fallen behind) is approached along a reference generated here: continuous in
position, velocity and acceleration, with

    |v_xy| ≤ MPC_XY_VEL_MAX,  −MPC_Z_VEL_MAX_UP ≤ v_z ≤ MPC_Z_VEL_MAX_DN   (NED: z down)
    |a_xy| ≤ MPC_ACC_HOR_MAX,  −MPC_ACC_UP_MAX ≤ a_z ≤ MPC_ACC_DOWN_MAX
    |j| ≤ MPC_JERK_MAX,  heading rate ≤ MPC_YAWRAUTO_MAX, its rate of change ≤ MPC_YAWRAUTO_ACC

(the velocity vector is scaled as a whole, so a diagonal step flies a straight line). The
reference is a third-order tracking filter with saturations, stepped from the previous step's
reference and target to this step's: a velocity demand toward the target (v_t plus a braking
profile min(K_P d, √(2 A_B d)) along the error, A_B half the smallest acceleration limit), an
acceleration demand a_t plus the velocity error times min(K_V, √(J/|Δv|)) (what the jerk limit
can still ramp to zero as the velocity arrives), a jerk j_t + K_A (a_dem − a_r) (j_t the
target's own, from its accelerations), each clipped to its limit and integrated exactly over
the step (constant jerk). In its linear region the three gains place a triple pole at
−``GOVERNOR_BANDWIDTH_RAD_S``. Once the reference has caught the target (within ``CAPTURE_*``)
its small offset fades out over ``BLEND_S`` on a minimum-jerk profile and the governor locks.
As PX4's trajectory generator (MPC_XY_ERR_MAX, MPC_Z_ERR_MAX), the reference waits for a
vehicle that cannot follow it (on the ground, pushed away): once the vehicle is more than half
those distances from the reference, its advance toward the target is scaled down linearly, to
a stop at them (the reference then comes to rest within its braking distance beyond).

``limit_force`` (after the position SMC): the force demand F (N, NED: the rotors push along
−F, so F points down for upward thrust) is held inside PX4's thrust envelope with PX4's
priority (``PositionControl::_velocityControl`` and ``ControlMath::limitTilt``): the vertical
component first, clamped to [MPC_THR_MIN, MPC_THR_MAX] × the rotors' total thrust, so thrust
never points below the horizontal plane; then the horizontal component is scaled down to what
the tilt limit (F_z tan MPC_TILTMAX_AIR) and the remaining thrust (√(F_max² − F_z²)) allow.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from autopilot.control.types import PositionSetpoint, VehicleState
from autopilot.vec import ZERO, Vec3

GOVERNOR_BANDWIDTH_RAD_S = 4.0
"""Triple pole of the governor's linear region: K_A = 3ω, K_V = ω, K_P = ω/3."""
CAPTURE_POSITION_M = 1e-3
CAPTURE_VELOCITY_M_S = 1e-2
CAPTURE_ACCELERATION_M_S2 = 1e-1
"""How close the reference must come to a feasible target before it hands over to it."""
CAPTURE_YAW_RAD = 1e-4
BLEND_S = 0.5
"""The hand-over: the reference's offset from the target fades out on a minimum-jerk profile
over this long, then the output is the target itself."""
STREAM_POSITION_JUMP_M = 2e-3
STREAM_VELOCITY_JUMP_M_S = 3e-2
"""A locked stream whose next setpoint lands further than this from where the previous one's
position, velocity and acceleration lead is a jump (a new target): the governor takes over."""
LIMIT_SLACK = 1e-9
"""Relative slack on the limits when judging a stream feasible (float32 targets sit on them)."""


@dataclass(frozen=True)
class EnvelopeLimits:
    """PX4's multicopter position-control limits (names as PX4's parameters; NED, z down).

    thrust_min, thrust_max : fractions of the rotors' total thrust (MPC_THR_MIN, MPC_THR_MAX).
    xy_err_max_m, z_err_max_m : how far the reference may lead the vehicle (MPC_XY_ERR_MAX,
    MPC_Z_ERR_MAX); 0 disables the wait on that axis.
    """

    xy_vel_max_m_s: float = 12.0          # MPC_XY_VEL_MAX
    z_vel_max_up_m_s: float = 3.0         # MPC_Z_VEL_MAX_UP
    z_vel_max_dn_m_s: float = 1.5         # MPC_Z_VEL_MAX_DN
    acc_hor_max_m_s2: float = 5.0         # MPC_ACC_HOR_MAX
    acc_up_max_m_s2: float = 4.0          # MPC_ACC_UP_MAX
    acc_down_max_m_s2: float = 3.0        # MPC_ACC_DOWN_MAX
    jerk_max_m_s3: float = 8.0            # MPC_JERK_MAX
    tilt_max_deg: float = 45.0            # MPC_TILTMAX_AIR
    thrust_min: float = 0.12              # MPC_THR_MIN
    thrust_max: float = 1.0               # MPC_THR_MAX
    xy_err_max_m: float = 2.0             # MPC_XY_ERR_MAX
    z_err_max_m: float = 1.0              # MPC_Z_ERR_MAX
    yaw_rate_max_deg_s: float = 60.0      # MPC_YAWRAUTO_MAX
    yaw_acc_max_deg_s2: float = 20.0      # MPC_YAWRAUTO_ACC

    def __post_init__(self) -> None:
        for name in ("xy_vel_max_m_s", "z_vel_max_up_m_s", "z_vel_max_dn_m_s",
                     "acc_hor_max_m_s2", "acc_up_max_m_s2", "acc_down_max_m_s2",
                     "jerk_max_m_s3", "yaw_rate_max_deg_s", "yaw_acc_max_deg_s2"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"envelope {name} must be > 0")
        if not 0.0 < self.tilt_max_deg < 90.0:
            raise ValueError("envelope tilt_max_deg must be in (0, 90)")
        if not 0.0 <= self.thrust_min < self.thrust_max <= 1.0:
            raise ValueError("envelope needs 0 <= thrust_min < thrust_max <= 1")
        if self.xy_err_max_m < 0.0 or self.z_err_max_m < 0.0:
            raise ValueError("envelope xy_err_max_m and z_err_max_m must be >= 0")


def _clip_velocity(v: Vec3, lim: EnvelopeLimits) -> Vec3:
    """v scaled as a whole (direction kept) into the velocity box."""
    k = 1.0
    h = math.hypot(v[0], v[1])
    if h > lim.xy_vel_max_m_s:
        k = lim.xy_vel_max_m_s / h
    vz_max = lim.z_vel_max_dn_m_s if v[2] > 0.0 else lim.z_vel_max_up_m_s
    if abs(v[2]) * k > vz_max:
        k = vz_max / abs(v[2])
    return v if k == 1.0 else (k * v[0], k * v[1], k * v[2])


def _clip_acceleration(a: Vec3, lim: EnvelopeLimits) -> Vec3:
    """a with its horizontal part scaled to MPC_ACC_HOR_MAX and its vertical part clamped."""
    h = math.hypot(a[0], a[1])
    ax, ay = a[0], a[1]
    if h > lim.acc_hor_max_m_s2:
        k = lim.acc_hor_max_m_s2 / h
        ax, ay = k * ax, k * ay
    az = min(lim.acc_down_max_m_s2, max(-lim.acc_up_max_m_s2, a[2]))
    return (ax, ay, az)


def _wrap(angle_rad: float) -> float:
    """The angle in [−π, π)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def within_limits(setpoint: PositionSetpoint, lim: EnvelopeLimits) -> bool:
    """The setpoint's velocity and acceleration lie inside the envelope (with LIMIT_SLACK)."""
    s = 1.0 + LIMIT_SLACK
    v, a = setpoint.velocity_m_s, setpoint.acceleration_m_s2
    return (math.hypot(v[0], v[1]) <= lim.xy_vel_max_m_s * s
            and -lim.z_vel_max_up_m_s * s <= v[2] <= lim.z_vel_max_dn_m_s * s
            and math.hypot(a[0], a[1]) <= lim.acc_hor_max_m_s2 * s
            and -lim.acc_up_max_m_s2 * s <= a[2] <= lim.acc_down_max_m_s2 * s)


class GovernorMode(Enum):
    GOVERN = "govern"
    """The reference is generated here (a jump, an infeasible target, or not yet caught up)."""
    BLEND = "blend"
    """Caught up: the reference's small offset from the target fades out over BLEND_S."""
    LOCKED = "locked"
    """The output is the target itself."""


class ReferenceGovernor:
    """Target setpoints -> feasible reference setpoints, once per position period (module doc).

    ``update(state, target)`` returns ``target`` itself while locked onto a feasible stream,
    else the governed reference (a new PositionSetpoint with the governed heading). ``mode``
    (``locked``) tells which. ``reset(state)`` starts the reference at the vehicle's position,
    velocity and heading with zero acceleration (the cascade calls it whenever it starts
    flying). state : the vehicle's (NED), read for the reset and for the wait.
    """

    def __init__(self, limits: EnvelopeLimits, period_s: float,
                 bandwidth_rad_s: float = GOVERNOR_BANDWIDTH_RAD_S) -> None:
        if not period_s > 0.0 or not bandwidth_rad_s > 0.0:
            raise ValueError("period_s and bandwidth_rad_s must be > 0")
        self.limits = limits
        self.period_s = period_s
        self.k_a = 3.0 * bandwidth_rad_s
        self.k_v = bandwidth_rad_s
        self.k_p = bandwidth_rad_s / 3.0
        self.mode = GovernorMode.GOVERN
        self._blend_s = 0.0
        self._offset: tuple[Vec3, Vec3, Vec3, float] = (ZERO, ZERO, ZERO, 0.0)
        self._yaw = 0.0           # rad, the reference's heading
        self._yaw_rate = 0.0      # rad/s
        self._p: Vec3 = ZERO
        self._v: Vec3 = ZERO
        self._a: Vec3 = ZERO
        self._last_target: PositionSetpoint | None = None
        self._started = False

    def reset(self, state: VehicleState) -> None:
        self._p, self._v, self._a = state.position_m, state.velocity_m_s, ZERO
        x, y, z, w = state.attitude
        self._yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        self._yaw_rate = 0.0
        self.mode = GovernorMode.GOVERN
        self._last_target = None
        self._started = True

    @property
    def reference(self) -> tuple[Vec3, Vec3, Vec3]:
        """(p_r, v_r, a_r), NED: the governed reference's state."""
        return self._p, self._v, self._a

    def update(self, state: VehicleState, target: PositionSetpoint) -> PositionSetpoint:
        if not self._started:
            self.reset(state)
        lim = self.limits
        previous, self._last_target = self._last_target, target
        smooth = previous is not None and self._continues(previous, target)
        if within_limits(target, lim) and smooth and self.mode is not GovernorMode.GOVERN:
            if self.mode is GovernorMode.LOCKED:
                return self._hold(target, target.position_m, target.velocity_m_s,
                                  target.acceleration_m_s2, target.yaw_rad)
            self._blend_s += self.period_s
            if self._blend_s >= BLEND_S:
                self.mode = GovernorMode.LOCKED
                return self._hold(target, target.position_m, target.velocity_m_s,
                                  target.acceleration_m_s2, target.yaw_rad)
            u = 1.0 - self._blend_s / BLEND_S
            k = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)   # 1 -> 0, flat at both ends
            dp, dv, da, dyaw = self._offset
            tp, tv, ta = target.position_m, target.velocity_m_s, target.acceleration_m_s2
            return self._hold(target, (tp[0] + k * dp[0], tp[1] + k * dp[1], tp[2] + k * dp[2]),
                              (tv[0] + k * dv[0], tv[1] + k * dv[1], tv[2] + k * dv[2]),
                              (ta[0] + k * da[0], ta[1] + k * da[1], ta[2] + k * da[2]),
                              target.yaw_rad + k * dyaw)
        self.mode = GovernorMode.GOVERN
        jerk_ff = ZERO
        if smooth:
            a0, a1 = previous.acceleration_m_s2, target.acceleration_m_s2  # type: ignore[union-attr]
            jerk_ff = ((a1[0] - a0[0]) / self.period_s, (a1[1] - a0[1]) / self.period_s,
                       (a1[2] - a0[2]) / self.period_s)
        if previous is not None:
            # from the reference and the target at the previous step to this step's reference
            self._advance(state, previous, jerk_ff)
            self._advance_yaw(previous.yaw_rad)
        if within_limits(target, lim) and self._captured(target):
            self.mode = GovernorMode.BLEND
            self._blend_s = 0.0
            tp, tv, ta = target.position_m, target.velocity_m_s, target.acceleration_m_s2
            p, v, a = self._p, self._v, self._a
            self._offset = ((p[0] - tp[0], p[1] - tp[1], p[2] - tp[2]),
                            (v[0] - tv[0], v[1] - tv[1], v[2] - tv[2]),
                            (a[0] - ta[0], a[1] - ta[1], a[2] - ta[2]),
                            _wrap(self._yaw - target.yaw_rad))
        return PositionSetpoint(position_m=self._p, velocity_m_s=self._v,
                                acceleration_m_s2=self._a, yaw_rad=self._yaw)

    @property
    def locked(self) -> bool:
        """The output is the target itself (a feasible stream, passed through unchanged)."""
        return self.mode is GovernorMode.LOCKED

    # --- internals

    def _hold(self, target: PositionSetpoint, p: Vec3, v: Vec3, a: Vec3,
              yaw: float) -> PositionSetpoint:
        """Output (p, v, a, yaw) and remember it as the reference (where governing resumes)."""
        self._p, self._v, self._a = p, v, a
        previous_yaw, self._yaw = self._yaw, yaw
        self._yaw_rate = _wrap(yaw - previous_yaw) / self.period_s
        if self.mode is GovernorMode.LOCKED:
            return target
        return PositionSetpoint(position_m=p, velocity_m_s=v, acceleration_m_s2=a, yaw_rad=yaw)

    def _continues(self, previous: PositionSetpoint, target: PositionSetpoint) -> bool:
        """``target`` is where ``previous`` leads over one period (a smooth stream), and the
        acceleration changes no faster than the jerk limit."""
        t = self.period_s
        p0, v0, a0 = previous.position_m, previous.velocity_m_s, previous.acceleration_m_s2
        p1, v1, a1 = target.position_m, target.velocity_m_s, target.acceleration_m_s2
        jerk_sq = 0.0
        for i in range(3):
            j = (a1[i] - a0[i]) / t
            jerk_sq += j * j
            p_pred = p0[i] + t * (v0[i] + t * (0.5 * a0[i] + t * j / 6.0))
            v_pred = v0[i] + t * (a0[i] + 0.5 * t * j)
            if (abs(p1[i] - p_pred) > STREAM_POSITION_JUMP_M
                    or abs(v1[i] - v_pred) > STREAM_VELOCITY_JUMP_M_S):
                return False
        yaw_rate = abs(_wrap(target.yaw_rad - previous.yaw_rad)) / t
        return (jerk_sq <= (self.limits.jerk_max_m_s3 * (1.0 + LIMIT_SLACK)) ** 2
                and yaw_rate <= math.radians(self.limits.yaw_rate_max_deg_s) * (1.0 + LIMIT_SLACK))

    def _captured(self, target: PositionSetpoint) -> bool:
        p, v, a = self._p, self._v, self._a
        tp, tv, ta = target.position_m, target.velocity_m_s, target.acceleration_m_s2
        return (all(abs(p[i] - tp[i]) <= CAPTURE_POSITION_M for i in range(3))
                and all(abs(v[i] - tv[i]) <= CAPTURE_VELOCITY_M_S for i in range(3))
                and all(abs(a[i] - ta[i]) <= CAPTURE_ACCELERATION_M_S2 for i in range(3))
                and abs(_wrap(self._yaw - target.yaw_rad)) <= CAPTURE_YAW_RAD)

    def _advance_yaw(self, yaw_target_rad: float) -> None:
        """The heading toward the target's on a rate- and acceleration-limited profile
        (MPC_YAWRAUTO_MAX, MPC_YAWRAUTO_ACC), the short way round."""
        lim = self.limits
        t = self.period_s
        rate_max = math.radians(lim.yaw_rate_max_deg_s)
        acc_max = math.radians(lim.yaw_acc_max_deg_s2)
        e = _wrap(yaw_target_rad - self._yaw)
        speed = min(rate_max, self.k_v * abs(e), math.sqrt(acc_max * abs(e)))
        demand = math.copysign(speed, e)
        step = min(acc_max * t, max(-acc_max * t, demand - self._yaw_rate))
        self._yaw_rate += step
        self._yaw = _wrap(self._yaw + self._yaw_rate * t)

    def _wait_factor(self, state: VehicleState) -> float:
        """1 while the vehicle keeps within half of MPC_*_ERR_MAX of the reference, falling
        linearly to 0 at MPC_*_ERR_MAX (the reference waits for the vehicle)."""
        lim = self.limits
        p, q = self._p, state.position_m
        factor = 1.0
        if lim.xy_err_max_m > 0.0:
            gap = math.hypot(p[0] - q[0], p[1] - q[1])
            factor = min(factor, 2.0 * (1.0 - gap / lim.xy_err_max_m))
        if lim.z_err_max_m > 0.0:
            factor = min(factor, 2.0 * (1.0 - abs(p[2] - q[2]) / lim.z_err_max_m))
        return min(1.0, max(0.0, factor))

    def _advance(self, state: VehicleState, target: PositionSetpoint, jerk_ff: Vec3) -> None:
        lim = self.limits
        t = self.period_s
        p, v, a = self._p, self._v, self._a
        tp, tv, ta = target.position_m, target.velocity_m_s, target.acceleration_m_s2
        e = (tp[0] - p[0], tp[1] - p[1], tp[2] - p[2])
        d = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
        brake_acc = 0.5 * min(lim.acc_hor_max_m_s2, lim.acc_up_max_m_s2, lim.acc_down_max_m_s2)
        speed = min(self.k_p * d, math.sqrt(2.0 * brake_acc * d)) if d > 0.0 else 0.0
        wait = self._wait_factor(state)
        k = wait * speed / d if d > 0.0 else 0.0
        v_dem = _clip_velocity((wait * tv[0] + k * e[0], wait * tv[1] + k * e[1],
                                wait * tv[2] + k * e[2]), lim)
        ev = (v_dem[0] - v[0], v_dem[1] - v[1], v_dem[2] - v[2])
        dv = math.sqrt(ev[0] * ev[0] + ev[1] * ev[1] + ev[2] * ev[2])
        # the acceleration that the jerk limit can still ramp to zero as the velocity arrives
        gain = min(self.k_v * dv, math.sqrt(lim.jerk_max_m_s3 * dv)) / dv if dv > 0.0 else 0.0
        a_dem = _clip_acceleration((wait * ta[0] + gain * ev[0], wait * ta[1] + gain * ev[1],
                                    wait * ta[2] + gain * ev[2]), lim)
        j = (wait * jerk_ff[0] + self.k_a * (a_dem[0] - a[0]),
             wait * jerk_ff[1] + self.k_a * (a_dem[1] - a[1]),
             wait * jerk_ff[2] + self.k_a * (a_dem[2] - a[2]))
        jn = math.sqrt(j[0] * j[0] + j[1] * j[1] + j[2] * j[2])
        if jn > lim.jerk_max_m_s3:
            s = lim.jerk_max_m_s3 / jn
            j = (s * j[0], s * j[1], s * j[2])
        h2, h3 = 0.5 * t * t, t * t * t / 6.0
        self._p = (p[0] + t * v[0] + h2 * a[0] + h3 * j[0], p[1] + t * v[1] + h2 * a[1]
                   + h3 * j[1], p[2] + t * v[2] + h2 * a[2] + h3 * j[2])
        self._v = (v[0] + t * a[0] + h2 * j[0], v[1] + t * a[1] + h2 * j[1],
                   v[2] + t * a[2] + h2 * j[2])
        self._a = (a[0] + t * j[0], a[1] + t * j[1], a[2] + t * j[2])


def limit_force(force_N: Vec3, limits: EnvelopeLimits, total_thrust_max_N: float) -> Vec3:
    """F (N, NED, down for upward thrust) inside the thrust envelope, vertical first (module doc).

    total_thrust_max_N : the rotors' total thrust at full command (4 × thrust_max_N).
    """
    f_min = limits.thrust_min * total_thrust_max_N
    f_max = limits.thrust_max * total_thrust_max_N
    fz = min(f_max, max(f_min, force_N[2]))
    horizontal_max = min(fz * math.tan(math.radians(limits.tilt_max_deg)),
                         math.sqrt(max(0.0, f_max * f_max - fz * fz)))
    h = math.hypot(force_N[0], force_N[1])
    if h > horizontal_max:
        k = horizontal_max / h
        return (k * force_N[0], k * force_N[1], fz)
    if fz == force_N[2]:
        return force_N
    return (force_N[0], force_N[1], fz)
