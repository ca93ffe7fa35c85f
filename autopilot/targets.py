"""Position targets from a ground station, turned into a setpoint at any simulation time.

A target (SET_POSITION_TARGET_LOCAL_NED, decoded by the codec with NaN for every field its
type_mask ignores) is held and, between targets, extrapolated with its own velocity and
acceleration: p(t) = p + v Δt + ½ a Δt², v(t) = v + a Δt, for Δt = t − stamp. When the next
target is already known (a stream sent ahead of the vehicle's clock, as ``gcs lissajous`` does),
the acceleration is instead interpolated linearly to the next target's (constant jerk) and
integrated: continuous in acceleration, so the 100 Hz position loop sees no 50 Hz steps in p̈_d
(a held acceleration jumps at every new target, and the differenced Ω̇_d turns each jump into
a torque spike). Either way a 20–50 Hz stream tracks as an onboard trajectory would. Missing parts follow PX4's "NaN is not set":
no velocity or acceleration means zero feed-forward; no position means the held position
moves with the commanded velocity; no yaw keeps the last yaw.

Stamps: a target whose ``time_boot_ms`` lies within ``STAMP_WINDOW_S`` of the vehicle's clock is
taken as valid at that time (a stamp ahead of the clock waits in a queue until it is due),
which makes a stream computed from the vehicle's own clock independent of when the operating
system delivers it. Any other stamp (a client with a clock of its own) counts as "now".
The queue is kept in stamp order whatever order the targets arrive in, the latest one received
for a time replacing an earlier one for it (a duplicate changes nothing; a new stream on the
same grid replaces an old one's queued targets time for time), and a target older than the one
being flown is dropped: a reordered, duplicated or late datagram changes nothing.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from autopilot.control.types import PositionSetpoint
from autopilot.frozen import slot_init
from autopilot.trajectory import Brake
from autopilot.vec import Vec3

STAMP_WINDOW_S = 1.0
EXTRAPOLATION_MAX_S = 1.0
"""Beyond this age a target is no longer carried: the setpoint brakes to rest from there."""
STALE_BRAKE_TIME_S = 0.5
QUEUE_MAX = 64


def _finite3(v: Vec3) -> bool:
    return math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2])


@slot_init
@dataclass(frozen=True, slots=True)
class Target:
    """A target valid at ``stamp_s`` (simulation time), NaN fields filled in."""

    stamp_s: float
    setpoint: PositionSetpoint


class TargetTracker:
    """Holds the active target and answers ``setpoint(time_s)``. Pure: no I/O, no clock."""

    def __init__(self) -> None:
        self.active: Target | None = None
        self._queue: deque[Target] = deque(maxlen=QUEUE_MAX)
        self.received = 0
        # the queue's head as last judged by ``setpoint`` (every step), and whether its position,
        # velocity and acceleration are all finite (constant jerk towards it)
        self._judged: Target | None = None
        self._judged_whole = False

    def hold(self, position_m: Vec3, yaw_rad: float, time_s: float) -> None:
        """Make "stay at this point" the active target (e.g. at start, before any stream)."""
        self.active = Target(time_s, PositionSetpoint(position_m=position_m, yaw_rad=yaw_rad))
        self._queue.clear()

    def accept(self, setpoint: PositionSetpoint, stamp_ms: int | None, now_s: float) -> None:
        """Take a decoded target (NaN = not set). ``stamp_ms`` is its time_boot_ms."""
        stamp_s = now_s
        if stamp_ms is not None and abs(stamp_ms / 1000.0 - now_s) <= STAMP_WINDOW_S:
            stamp_s = stamp_ms / 1000.0
        self.received += 1
        target = Target(stamp_s, setpoint)
        if stamp_s > now_s:
            queue = self._queue
            if not queue or stamp_s > queue[-1].stamp_s:
                queue.append(target)
                return
            # out of order (reordered, duplicated, or a new stream over an old one's queue):
            # in stamp order, the latest target for a time replacing an earlier one for it
            items = [t for t in queue if t.stamp_s != stamp_s]
            items.append(target)
            items.sort(key=lambda t: t.stamp_s)
            queue.clear()
            queue.extend(items[-QUEUE_MAX:])
            return
        if self.active is not None and stamp_s < self.active.stamp_s:
            return  # late: older than the target flown now, it changes nothing
        self._activate(target, now_s)

    def covers(self, time_s: float) -> bool:
        """True when a target valid at or after ``time_s`` has been received."""
        latest = self._queue[-1] if self._queue else self.active
        return latest is not None and latest.stamp_s >= time_s and self.received > 0

    def _activate(self, target: Target, now_s: float) -> None:
        sp = target.setpoint
        position, velocity, accel, yaw = (sp.position_m, sp.velocity_m_s, sp.acceleration_m_s2,
                                          sp.yaw_rad)
        whole = _finite3(position) and math.isfinite(yaw)
        if whole and _finite3(velocity) and _finite3(accel):
            self.active = target  # nothing to fill in (a full stream's every target)
            return
        # the active target carried to this one's time gives what this one does not set
        previous = None
        if not whole and self.active is not None:
            previous = self._extrapolate(target.stamp_s)
        if not _finite3(velocity):
            velocity = (0.0, 0.0, 0.0)
        if not _finite3(accel):
            accel = (0.0, 0.0, 0.0)
        if not _finite3(position):
            position = previous.position_m if previous is not None else (0.0, 0.0, 0.0)
        if not math.isfinite(yaw):
            yaw = previous.yaw_rad if previous is not None else 0.0
        self.active = Target(target.stamp_s, PositionSetpoint(position, velocity, accel, yaw))

    def setpoint(self, time_s: float) -> PositionSetpoint:
        """The setpoint at simulation time ``time_s`` (activating queued targets now due)."""
        queue = self._queue
        while queue and queue[0].stamp_s <= time_s:
            self._activate(queue.popleft(), time_s)
        active = self.active
        if active is None:
            return PositionSetpoint()
        if queue and queue[0].stamp_s - active.stamp_s <= EXTRAPOLATION_MAX_S:
            following = queue[0]
            if following is not self._judged:  # a target is immutable: judged once
                f = following.setpoint
                self._judged = following
                self._judged_whole = (_finite3(f.position_m) and _finite3(f.velocity_m_s)
                                      and _finite3(f.acceleration_m_s2))
            if self._judged_whole:
                return constant_jerk(active.stamp_s, active.setpoint, following.stamp_s,
                                     following.setpoint, time_s)
        return self._extrapolate(time_s)

    def _extrapolate(self, time_s: float) -> PositionSetpoint:
        """The active target carried to ``time_s`` with its velocity and acceleration; past
        EXTRAPOLATION_MAX_S, brought to rest from there (``Brake``: no step in p, v or a)."""
        sp = self.active.setpoint
        age = time_s - self.active.stamp_s
        if age <= 0.0:
            return sp
        if age <= EXTRAPOLATION_MAX_S:
            return _carry(sp, age)
        start = self.active.stamp_s + EXTRAPOLATION_MAX_S
        return Brake(start, _carry(sp, EXTRAPOLATION_MAX_S), STALE_BRAKE_TIME_S).setpoint(time_s)


def _carry(sp: PositionSetpoint, dt: float) -> PositionSetpoint:
    """``sp`` carried ``dt`` seconds with its own velocity and (held) acceleration."""
    p, v, a = sp.position_m, sp.velocity_m_s, sp.acceleration_m_s2
    h = 0.5 * dt * dt
    return PositionSetpoint(
        position_m=(p[0] + v[0] * dt + a[0] * h, p[1] + v[1] * dt + a[1] * h,
                    p[2] + v[2] * dt + a[2] * h),
        velocity_m_s=(v[0] + a[0] * dt, v[1] + a[1] * dt, v[2] + a[2] * dt),
        acceleration_m_s2=a, yaw_rad=sp.yaw_rad)



def constant_jerk(t0: float, a: PositionSetpoint, t1: float, b: PositionSetpoint,
                  time_s: float) -> PositionSetpoint:
    """From target ``a`` (at t0) towards ``b`` (at t1), at ``time_s`` in [t0, t1): the
    acceleration goes linearly from a's to b's (constant jerk), velocity and position integrate
    it from a's. Continuous in acceleration; ``b``'s position and velocity are not forced (a
    polynomial that also matched them would divide their float32 rounding by (t1 − t0)² and put
    that noise into p̈_d), so at t1 the setpoint steps by the model error: about 1e-7 m here."""
    h = t1 - t0
    tau = time_s - t0
    k = tau / h
    # unrolled for speed (it runs at every step of a stream); per axis, in this order:
    # jerk = (b_a − a0)/h; acc = a0 + (b_a − a0) k; vel = v0 + τ (a0 + ½ jerk τ);
    # pos = p0 + τ (v0 + τ (½ a0 + jerk τ / 6))
    (px, py, pz), (vx, vy, vz), (ax, ay, az) = a.position_m, a.velocity_m_s, a.acceleration_m_s2
    bx, by, bz = b.acceleration_m_s2
    jx, jy, jz = (bx - ax) / h, (by - ay) / h, (bz - az) / h
    return PositionSetpoint(
        (px + tau * (vx + tau * (0.5 * ax + jx * tau / 6.0)),
         py + tau * (vy + tau * (0.5 * ay + jy * tau / 6.0)),
         pz + tau * (vz + tau * (0.5 * az + jz * tau / 6.0))),
        (vx + tau * (ax + 0.5 * jx * tau), vy + tau * (ay + 0.5 * jy * tau),
         vz + tau * (az + 0.5 * jz * tau)),
        (ax + (bx - ax) * k, ay + (by - ay) * k, az + (bz - az) * k), a.yaw_rad)
