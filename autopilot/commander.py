"""The commander: flight modes, arming, the land detector and the offboard failsafe, as PX4 has
them — a pure state machine (no sockets, no MAVLink objects, no clock of its own).

Every call carries the simulation time ``now_s``; ``update(now_s, state, thrust_N)`` is called
once per attitude step and returns the position setpoint the cascade flies, or ``None`` while
disarmed (motors off). Commands return a ``CommandResult`` with a MAV_RESULT and, when refused,
the reason a ground station shows (STATUSTEXT). Messages for the operator (mode changes,
failsafes, detections) collect in ``events`` as (MAV_SEVERITY, text); the process sends them.

Modes (``autopilot.px4_modes.FlightMode``), frames NED, z down, metres:

- POSCTL, AUTO.LOITER: hold still where the last setpoint leads when braked smoothly
  (``Brake``: continuous in position, velocity and acceleration), or where the vehicle stands.
- AUTO.TAKEOFF: from where it stands, climb to ``MIS_TAKEOFF_ALT`` above home (or the
  command's altitude) on a minimum-jerk profile peaking at ``MPC_TKO_SPEED`` (position,
  velocity and acceleration feed-forward); then AUTO.LOITER.
- AUTO.LAND: brake in x, y and hold yaw; blend the vertical velocity to ``MPC_LAND_SPEED``
  (velocity feed-forward with the position setpoint on the vehicle's own height, so the push
  on the ground stays bounded); the land detector ends it and ``COM_DISARM_LAND`` later
  disarms. Armed on the ground with a setpoint that does not climb, the motors idle
  (``idle``), as PX4's do.
- OFFBOARD: the ground station's position targets (``autopilot.targets``), or the scenario's
  trajectory when the process flies one onboard. Entering it (and arming in it) needs a live
  stream: a target within the last ``1 / OFFBOARD_MIN_RATE_HZ`` and ``COM_OF_LOSS_T``. When the stream stops for longer than ``COM_OF_LOSS_T`` the vehicle holds
  (AUTO.LOITER) for ``COM_FAIL_ACT_T`` and then does ``COM_OBL_RC_ACT`` (0 POSCTL, 4 AUTO.LAND,
  5 stay in AUTO.LOITER), each step announced.

Data-link loss (PX4's ``NAV_DLL_ACT``): the process calls ``on_gcs_message(now_s)`` for every
message from a ground station on any link. Once one has been heard, no message for
``COM_DL_LOSS_T`` of simulation time while armed is data-link loss: announced, and with
``NAV_DLL_ACT`` 1 the vehicle holds (AUTO.LOITER), with 3 it lands (AUTO.LAND; a landing
already under way goes on), 0 only announces. Simulation time, as ``COM_OF_LOSS_T`` and PX4's
lockstep clock: a paused or slowed simulation never trips it, and the same flight trips it at
the same step. The next message is announced as the link regained; the mode stays.

Land detector (PX4's idea, simplified for a vehicle with no ground sensor), in every mode:
airborne -> landed when for ``LAND_DETECT_S`` the speed stays below ``LAND_SPEED_MAX_M_S`` while
the vertical part of the commanded thrust, u1 cos(tilt), is below ``LAND_THRUST_FRACTION`` of
the hover thrust: a vehicle in the air with so little lift would be falling, so something holds
it up. Upright that is PX4's low-thrust test; a vehicle lying tilted, on its side or upside
down (its thrust along or into the ground) is landed whatever thrust its controller asks for.
Landed -> airborne when it rises ``TAKEOFF_RISE_M`` above where it landed. Landed and armed, the
motors idle unless the setpoint climbs and the vehicle stands upright enough to follow it
(tilt under ``LIFTOFF_TILT_MAX_DEG``; ``idle``), in OFFBOARD as in every mode, so a target
below the ground (the envelope then asks for its minimum thrust) leaves the vehicle idling on
the ground; the ``COM_DISARM_LAND`` (``COM_DISARM_PRFLT`` before a first takeoff) countdown runs
only while they idle: a vehicle whose target rose above it lifts off, one whose target stays
below it is disarmed, as PX4's auto-disarm follows its land detector.

Failure detector (PX4's, ``autopilot.failure_detector``): roll beyond ``FD_FAIL_R`` for
``FD_FAIL_R_TTRI``, or pitch beyond ``FD_FAIL_P`` for ``FD_FAIL_P_TTRI``, judged every step,
armed or not, landed or not (PX4 runs it whenever the attitude is controlled, which here is
always). Armed, as PX4's failsafe (``failsafe.cpp``, ``checkStateAndMode``): within
``TAKEOFF_LOCKDOWN_S`` of arming (PX4's ``COM_SPOOLUP_TIME`` + 3 s) a lockdown: disarm ("Critical
failure detected: lockdown"); later flight termination, unless ``CBRK_FLIGHTTERM`` is 121212
(then only a warning): the motors stop, the vehicle is disarmed, "Critical failure detected:
terminate flight" (CRITICAL), ``terminated`` turns true and stays true (PX4: "Terminate never
clears"; the HEARTBEAT says MAV_STATE_FLIGHT_TERMINATION) and arming is refused, even forced,
until the autopilot is restarted (PX4 needs a reboot). Disarmed, a flagged attitude failure
refuses arming unless forced (PX4's arming check "Attitude failure detected").
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Callable

from pymavlink.dialects.v20 import common as mavlink2

from autopilot import quaternion as quat
from autopilot import vec
from autopilot.control.types import PositionSetpoint, VehicleState
from autopilot.failure_detector import FailureDetector, FailureLimits, FailureStatus
from autopilot.params import Parameters
from autopilot.px4_modes import FlightMode
from autopilot.targets import TargetTracker
from autopilot.trajectory import Brake
from autopilot.vec import Vec3

ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
DENIED = mavlink2.MAV_RESULT_DENIED
FAILED = mavlink2.MAV_RESULT_FAILED
TEMPORARILY_REJECTED = mavlink2.MAV_RESULT_TEMPORARILY_REJECTED

INFO = mavlink2.MAV_SEVERITY_INFO
NOTICE = mavlink2.MAV_SEVERITY_NOTICE
WARNING = mavlink2.MAV_SEVERITY_WARNING
CRITICAL = mavlink2.MAV_SEVERITY_CRITICAL

OFFBOARD_MIN_RATE_HZ = 2.0
LAND_DETECT_S = 0.5
LAND_SPEED_MAX_M_S = 0.1
LAND_THRUST_FRACTION = 0.7
TAKEOFF_RISE_M = 0.1
TAKEOFF_DONE_TOLERANCE_M = 0.2
BRAKE_TIME_S = 0.5
QUINTIC_PEAK = 1.875         # peak of the minimum-jerk profile's speed, in units of Δz / duration
CLIMB_SPEED_MIN_M_S = 0.05   # a setpoint asks to climb: above the vehicle or rising this fast
LIFTOFF_TILT_MAX_DEG = 60.0  # landed and tilted more than this, it cannot lift off: it idles
LIFTOFF_COS_TILT_MIN = math.cos(math.radians(LIFTOFF_TILT_MAX_DEG))
FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: skip the checks, as PX4
TAKEOFF_LOCKDOWN_S = 1.0 + 3.0  # PX4: COM_SPOOLUP_TIME (default 1 s) + 3 s after arming
CBRK_FLIGHTTERM_KEY = 121212  # CBRK_FLIGHTTERM: this value disables flight termination
_OFFBOARD = FlightMode.OFFBOARD  # the same member (``is`` holds), without the Enum's lookup


@dataclass(frozen=True, slots=True)
class CommandResult:
    """result : MAV_RESULT; reason : why, when not ACCEPTED (for STATUSTEXT)."""

    result: int
    reason: str = ""

    @property
    def accepted(self) -> bool:
        return self.result == ACCEPTED


def _yaw(state: VehicleState) -> float:
    return quat.to_euler_zyx(state.attitude)[2]


def _state_valid(state: VehicleState | None) -> bool:
    if state is None:
        return False
    values = state.position_m + state.velocity_m_s + state.attitude + state.body_rate_rad_s
    return all(math.isfinite(v) for v in values) and abs(vec.norm(state.attitude[:3]) ** 2
                                                         + state.attitude[3] ** 2 - 1.0) < 1e-3


class Commander:
    """Modes, arming and failsafes for one vehicle.

    params : the live parameter table (read on every call, so a PARAM_SET acts at once).
    hover_thrust_N : m g of the controller's model (for the land detector).
    mode, armed : the state at start (a scenario starting in the air starts armed).
    onboard_trajectory : an object with ``setpoint(t)`` flown in OFFBOARD instead of targets.
    """

    def __init__(self, params: Parameters, hover_thrust_N: float,
                 mode: FlightMode = FlightMode.POSCTL, armed: bool = False,
                 onboard_trajectory=None) -> None:
        self.params = params
        self.hover_thrust_N = hover_thrust_N
        self.mode = mode
        self.armed = armed
        self.trajectory = onboard_trajectory
        self.targets = TargetTracker()
        self.events: list[tuple[int, str]] = []
        # PX4's preflight checks beyond the commander's own (the estimator's: ``Estimator.
        # why_not_ready``): -> None when ready, else why not ("Preflight Fail: ...")
        self.preflight: Callable[[], str | None] | None = None
        self.state: VehicleState | None = None
        self.now_s = 0.0
        self.landed = not armed
        self.home_m: Vec3 = (0.0, 0.0, 0.0)
        self.home_set = False
        self._landed_z_m = 0.0
        self._maybe_landed_since: float | None = None
        self._landed_since: float | None = 0.0 if self.landed else None
        self._armed_at = 0.0
        self._flew_since_arming = armed
        self._brake: Brake | None = None   # POSCTL / LOITER / LAND: from the last setpoint
        self._last_setpoint: PositionSetpoint | None = None
        self._takeoff: tuple[float, Vec3, float, float] | None = None  # t0, start, z goal, yaw
        self._takeoff_alt_m: float | None = None
        self._target_times: deque[float] = deque(maxlen=64)
        self._failsafe_at: float | None = None
        self._offboard_lost = False
        self._gcs_heard_s: float | None = None  # last ground-station message (sim time)
        self.data_link_lost = False
        self.failure_detector = FailureDetector()
        self.failure = FailureStatus(False, False)  # the detector's last verdict
        self._failure_limits_of: tuple[int, FailureLimits] | None = None  # params version
        self._loss_timeouts_of: tuple[int, tuple[float, float]] | None = None  # likewise
        self.terminated = False  # flight termination: stays until the autopilot restarts
        self.terminated_at_s: float | None = None
        self._failure_warned = False

    # --- inputs --------------------------------------------------------------------------------

    def on_target(self, setpoint: PositionSetpoint, stamp_ms: int | None, now_s: float) -> None:
        """A position target (NED, already in the local frame) from a ground station."""
        self._target_times.append(now_s)
        self.targets.accept(setpoint, stamp_ms, now_s)

    def on_gcs_message(self, now_s: float) -> None:
        """A message from a ground station (any link, any kind) arrived at simulation time
        ``now_s``."""
        self._gcs_heard_s = now_s
        if self.data_link_lost:
            self.data_link_lost = False
            self.events.append((INFO, "Data link regained"))

    def stream_alive(self, now_s: float) -> bool:
        """The target stream is live: the last target came within COM_OF_LOSS_T and within
        1 / OFFBOARD_MIN_RATE_HZ (simulation time) — what a stream of at least 2 Hz always
        satisfies. As PX4's offboard check, one fresh target suffices, so a client that sends
        its first setpoint just before the switch (MAVSDK's Offboard.start) gets in."""
        if self.trajectory is not None:
            return True
        times = self._target_times
        if not times:
            return False
        window = min(float(self.params.get("COM_OF_LOSS_T")), 1.0 / OFFBOARD_MIN_RATE_HZ)
        return now_s - times[-1] <= window

    # --- commands ------------------------------------------------------------------------------

    def arm(self, link_ok: bool, force: bool = False) -> CommandResult:
        if self.armed:
            return CommandResult(ACCEPTED)
        if self.terminated:
            return CommandResult(DENIED, "Arming denied: flight terminated, restart the "
                                         "autopilot")
        if not force:
            if self.failure.failure:
                return CommandResult(DENIED, "Arming denied: Attitude failure detected")
            if not link_ok:
                return CommandResult(DENIED, "Arming denied: no simulator link")
            if not _state_valid(self.state):
                return CommandResult(DENIED, "Arming denied: no valid vehicle state")
            if not self.landed:
                return CommandResult(DENIED, "Arming denied: vehicle not landed")
            if self.mode is FlightMode.OFFBOARD and not self.stream_alive(self.now_s):
                return CommandResult(DENIED, "Arming denied: no offboard signal")
            why = self.preflight() if self.preflight is not None else None
            if why:  # PX4's own words: "Preflight Fail: ekf2 not aligned"
                return CommandResult(DENIED, why)
        self.armed = True
        self._armed_at = self.now_s
        self._flew_since_arming = False
        if self.state is not None:
            self.home_m = self.state.position_m
            self.home_set = True
        self._enter(self.mode)
        self.events.append((INFO, "Armed by external command"))
        return CommandResult(ACCEPTED)

    def disarm(self, force: bool = False, reason: str = "external command") -> CommandResult:
        if not self.armed:
            return CommandResult(ACCEPTED)
        if not force and not self.landed:
            return CommandResult(DENIED, "Disarming denied: not landed")
        self.armed = False
        self._takeoff = None
        self._cancel_failsafe()  # a pending failsafe action dies with the flight
        self.events.append((INFO, f"Disarmed by {reason}"))
        return CommandResult(ACCEPTED)

    def set_mode(self, mode: FlightMode) -> CommandResult:
        if mode is FlightMode.OFFBOARD and not self.stream_alive(self.now_s):
            return CommandResult(DENIED, "Switching to Offboard denied: no offboard signal")
        self._cancel_failsafe()
        if mode is not self.mode:
            self.mode = mode
            self.events.append((INFO, f"Mode {mode.px4_name}"))
        self._enter(mode)
        return CommandResult(ACCEPTED)

    def takeoff(self, altitude_m: float | None = None) -> CommandResult:
        """AUTO.TAKEOFF to ``altitude_m`` above home (None: MIS_TAKEOFF_ALT)."""
        if altitude_m is not None and not (math.isfinite(altitude_m) and altitude_m > 0.0):
            return CommandResult(DENIED, f"Takeoff denied: altitude {altitude_m:g} m")
        if not self.armed:
            return CommandResult(DENIED, "Takeoff denied: arm first")
        self._takeoff_alt_m = altitude_m
        return self.set_mode(FlightMode.TAKEOFF)

    def land(self) -> CommandResult:
        return self.set_mode(FlightMode.LAND)

    def position_lost(self) -> None:
        """The estimator has no valid position any more (no aiding for EKF2_NOAID_TOUT): an
        airborne vehicle lands where it is, as PX4's failsafe does without a position
        estimate (Descend); on the ground nothing changes, and arming is refused."""
        if self.armed and not self.landed and self.mode is not FlightMode.LAND:
            self.mode = FlightMode.LAND
            self._cancel_failsafe()
            self._enter(FlightMode.LAND)
            self.events.append((CRITICAL, "Failsafe: no local position: Mode Land"))

    # --- the step ------------------------------------------------------------------------------

    def update(self, now_s: float, state: VehicleState, thrust_N: float) -> PositionSetpoint | None:
        """Advance to ``now_s`` with the measured ``state`` and the last commanded u1 (N);
        return the setpoint to fly, or None (disarmed)."""
        first = self.state is None
        self.now_s = now_s
        self.state = state
        if first:
            self.home_m = (state.position_m if not self.home_set else self.home_m)
            self.home_set = True
            self._landed_z_m = state.position_m[2]
            self.targets.hold(state.position_m, _yaw(state), now_s)
            self._enter(self.mode)
        # The rest runs at every attitude step (500 Hz), so a steady flight's common cases are
        # taken inline: each does what the helper named beside it does in that case, and the
        # helper itself runs whenever the case is not the common one (its rare branches stay
        # in one place).
        cached = self._failure_limits_of  # self._failure_limits(), its cache hit inline
        limits = (cached[1] if cached is not None and cached[0] == self.params.version
                  else self._failure_limits())
        failure = self.failure = self.failure_detector.update(now_s, state.attitude, limits)
        if failure.roll or failure.pitch:  # failure.failure
            if self.armed:
                self._attitude_failure(now_s)
        else:
            self._failure_warned = False
        if self.landed:
            self._detect_landing(now_s, state, thrust_N)
        else:
            # _detect_landing airborne, its test inline (vec.norm written out): clearly flying,
            # the countdown is cleared; slow on low thrust, the helper (which repeats the test)
            # counts down and detects the landing
            v = state.velocity_m_s
            slow = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) < LAND_SPEED_MAX_M_S
            x, y, z, w = state.attitude
            lift_N = thrust_N * (w * w - x * x - y * y + z * z)
            low_thrust = (not self.armed) or lift_N < LAND_THRUST_FRACTION * self.hover_thrust_N
            if slow and low_thrust:
                self._detect_landing(now_s, state, thrust_N)
            else:
                self._maybe_landed_since = None
        if self.armed and self.landed:  # _auto_disarm returns at once when not landed
            self._auto_disarm(now_s)
        if self.armed:
            # What the current mode flies now: a failsafe switch brakes from it, at this very
            # time (a setpoint one step old is v·T away: millimetres the boundary layer's gain
            # turns into a torque spike).
            mode = self.mode
            trajectory = self.trajectory
            if mode is _OFFBOARD:  # self._setpoint's OFFBOARD branch
                current = (self.targets.setpoint(now_s) if trajectory is None
                           else trajectory.setpoint(now_s))
            else:
                current = self._setpoint(now_s, state)
            self._last_setpoint = current
            cached = self._loss_timeouts_of  # self._loss_timeouts(), its cache hit inline
            if cached is None or cached[0] != self.params.version:
                # a parameter changed: the helpers, which read the timeouts anew
                self._offboard_failsafe(now_s)
                if self._gcs_heard_s is not None:
                    self._data_link_failsafe(now_s)
            else:
                of_loss_s, dl_loss_s = cached[1]
                # self._offboard_failsafe(now_s) when it acts: in OFFBOARD on targets, when a
                # stream there has been and is lost, not yet announced; else when a failsafe
                # action is pending. (Its test reads self.mode after the setpoint: the same
                # as ``mode`` here, as a setpoint changes the mode only from AUTO.TAKEOFF.)
                if mode is _OFFBOARD and trajectory is None:
                    times = self._target_times
                    if times and now_s - times[-1] > of_loss_s and not self._offboard_lost:
                        self._offboard_failsafe(now_s)
                elif self._failsafe_at is not None:
                    self._offboard_failsafe(now_s)
                # self._data_link_failsafe(now_s) when it acts: a ground station was heard,
                # the loss is not yet announced and the silence is not within COM_DL_LOSS_T
                # (its very test, so a NaN acts as there)
                heard = self._gcs_heard_s
                if heard is not None and not self.data_link_lost and \
                        not (now_s - heard <= dl_loss_s):
                    self._data_link_failsafe(now_s)
        if not self.armed:
            self._last_setpoint = None
            return None
        if mode is _OFFBOARD and self.mode is mode:
            # Still OFFBOARD: a second call would give the same values (a function of now_s
            # once the first call has activated the targets now due), so keep the first.
            setpoint = current
        else:
            setpoint = self._setpoint(now_s, state)
        self._last_setpoint = setpoint
        return setpoint

    def idle(self, setpoint: PositionSetpoint) -> bool:
        """Armed on the ground with a setpoint that does not ask to climb: the motors idle
        (PX4's landed idle) instead of the cascade pushing against the ground."""
        if not (self.armed and self.landed) or self.state is None:
            return False
        return not self._lifts_off(setpoint)

    def _lifts_off(self, setpoint: PositionSetpoint) -> bool:
        """The setpoint asks to climb and the vehicle can: tilted less than
        LIFTOFF_TILT_MAX_DEG (one lying on its side or upside down idles whatever its target)."""
        st = self.state
        x, y, z, w = st.attitude
        upright = w * w - x * x - y * y + z * z > LIFTOFF_COS_TILT_MIN
        return upright and (st.position_m[2] - setpoint.position_m[2] > CLIMB_SPEED_MIN_M_S
                            or setpoint.velocity_m_s[2] < -CLIMB_SPEED_MIN_M_S)

    def hold_setpoint(self) -> PositionSetpoint:
        """Where the vehicle is (for telemetry while disarmed)."""
        if self.state is None:
            return PositionSetpoint()
        return PositionSetpoint(position_m=self.state.position_m, yaw_rad=_yaw(self.state))

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE for EXTENDED_SYS_STATE."""
        if self.landed and not (self.armed and self._takeoff is not None):
            return mavlink2.MAV_LANDED_STATE_ON_GROUND
        if self.mode is FlightMode.TAKEOFF and self._takeoff is not None:
            return mavlink2.MAV_LANDED_STATE_TAKEOFF
        if self.mode is FlightMode.LAND:
            return mavlink2.MAV_LANDED_STATE_LANDING
        return mavlink2.MAV_LANDED_STATE_IN_AIR

    # --- internals -----------------------------------------------------------------------------

    def _enter(self, mode: FlightMode) -> None:
        """Capture what the mode holds on to, from the latest state."""
        state = self.state
        if state is None:
            return
        start = self._last_setpoint
        if start is None or not self.armed or self.landed:
            start = PositionSetpoint(position_m=state.position_m, yaw_rad=_yaw(state))
        self._brake = Brake(self.now_s, start, BRAKE_TIME_S)
        if mode is FlightMode.TAKEOFF and self.armed:
            alt = self._takeoff_alt_m
            if alt is None:
                alt = float(self.params.get("MIS_TAKEOFF_ALT"))
            self._takeoff_alt_m = None
            z_goal = self.home_m[2] - alt
            self._takeoff = (self.now_s, state.position_m, z_goal, _yaw(state))
            self.events.append((INFO, f"Takeoff to {alt:.1f} m above home"))
        elif mode is not FlightMode.TAKEOFF:
            self._takeoff = None
        if mode is FlightMode.OFFBOARD and self.trajectory is None:
            # Before the first target, or when they stopped: stay put rather than jump.
            if not self.stream_alive(self.now_s):
                self.targets.hold(state.position_m, _yaw(state), self.now_s)

    def _setpoint(self, now_s: float, state: VehicleState) -> PositionSetpoint:
        mode = self.mode
        if mode is FlightMode.OFFBOARD:
            if self.trajectory is not None:
                return self.trajectory.setpoint(now_s)
            return self.targets.setpoint(now_s)
        if mode is FlightMode.TAKEOFF and self._takeoff is not None:
            return self._takeoff_setpoint(now_s, state)
        if self._brake is None:
            self._brake = Brake(now_s, self.hold_setpoint(), BRAKE_TIME_S)
        if mode is FlightMode.LAND:
            speed = float(self.params.get("MPC_LAND_SPEED"))
            sp = self._brake.setpoint(now_s, (0.0, 0.0, speed))
            p = sp.position_m
            return PositionSetpoint(position_m=(p[0], p[1], state.position_m[2]),
                                    velocity_m_s=sp.velocity_m_s,
                                    acceleration_m_s2=sp.acceleration_m_s2, yaw_rad=sp.yaw_rad)
        return self._brake.setpoint(now_s)

    def _takeoff_setpoint(self, now_s: float, state: VehicleState) -> PositionSetpoint:
        """A quintic (minimum-jerk) climb from where it stood to z_goal: position, velocity
        and acceleration continuous, at rest at both ends, peak speed MPC_TKO_SPEED."""
        t0, start, z_goal, yaw = self._takeoff  # type: ignore[misc]
        speed = float(self.params.get("MPC_TKO_SPEED"))
        dz = z_goal - start[2]
        duration = QUINTIC_PEAK * abs(dz) / speed
        t = now_s - t0
        az = 0.0
        if t < duration:
            u = t / duration
            z = start[2] + dz * u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)
            vz = dz / duration * 30.0 * u * u * (1.0 - u) ** 2
            az = dz / duration ** 2 * 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u)
        else:
            z, vz = z_goal, 0.0
            if abs(state.position_m[2] - z_goal) < TAKEOFF_DONE_TOLERANCE_M:
                self._takeoff = None
                self.mode = FlightMode.LOITER
                self._brake = Brake(now_s, PositionSetpoint(position_m=(start[0], start[1],
                                                                        z_goal), yaw_rad=yaw),
                                    BRAKE_TIME_S)
                self.events.append((INFO, "Takeoff done: Mode AUTO.LOITER"))
                return self._brake.setpoint(now_s)
        return PositionSetpoint(position_m=(start[0], start[1], z), velocity_m_s=(0.0, 0.0, vz),
                                acceleration_m_s2=(0.0, 0.0, az), yaw_rad=yaw)

    def _detect_landing(self, now_s: float, state: VehicleState, thrust_N: float) -> None:
        if self.landed:
            if state.position_m[2] < self._landed_z_m - TAKEOFF_RISE_M:
                self.landed = False
                self._landed_since = None
                self._maybe_landed_since = None
                self._flew_since_arming = True
            return
        slow = vec.norm(state.velocity_m_s) < LAND_SPEED_MAX_M_S
        x, y, z, w = state.attitude
        lift_N = thrust_N * (w * w - x * x - y * y + z * z)  # u1 cos(tilt): its vertical part
        low_thrust = (not self.armed) or lift_N < LAND_THRUST_FRACTION * self.hover_thrust_N
        if slow and low_thrust:
            if self._maybe_landed_since is None:
                self._maybe_landed_since = now_s
            elif now_s - self._maybe_landed_since >= LAND_DETECT_S:
                self.landed = True
                self._landed_since = now_s
                self._landed_z_m = state.position_m[2]
                self.events.append((INFO, "Landing detected"))
        else:
            self._maybe_landed_since = None

    def _failure_limits(self) -> FailureLimits:
        """FD_FAIL_* as FailureLimits, made anew only when a parameter changed."""
        cached = self._failure_limits_of
        version = self.params.version
        if cached is None or cached[0] != version:
            get = self.params.get
            cached = self._failure_limits_of = (version, FailureLimits(
                float(get("FD_FAIL_R")), float(get("FD_FAIL_P")),
                float(get("FD_FAIL_R_TTRI")), float(get("FD_FAIL_P_TTRI"))))
        return cached[1]

    def _loss_timeouts(self) -> tuple[float, float]:
        """(COM_OF_LOSS_T, COM_DL_LOSS_T) in s, read anew only when a parameter changed (the
        failsafes look at them at every step)."""
        cached = self._loss_timeouts_of
        version = self.params.version
        if cached is None or cached[0] != version:
            get = self.params.get
            cached = self._loss_timeouts_of = (version, (float(get("COM_OF_LOSS_T")),
                                                         float(get("COM_DL_LOSS_T"))))
        return cached[1]

    def _attitude_failure(self, now_s: float) -> None:
        """The failure detector flags an armed vehicle: PX4's failsafe action for
        fd_critical_failure (lockdown early after arming, else termination or a warning)."""
        f = self.failure
        roll_deg, pitch_deg = self.failure_detector.angles_deg()
        what = (f"roll {roll_deg:.0f} deg beyond FD_FAIL_R" if f.roll else
                f"pitch {pitch_deg:.0f} deg beyond FD_FAIL_P")
        if now_s - self._armed_at < TAKEOFF_LOCKDOWN_S:
            self.events.append((CRITICAL, f"Attitude failure detected: {what}"))
            self.events.append((CRITICAL, "Critical failure detected: lockdown"))
            self.disarm(force=True, reason="failure detector (lockdown)")
        elif int(self.params.get("CBRK_FLIGHTTERM")) != CBRK_FLIGHTTERM_KEY:
            self.terminated = True
            self.terminated_at_s = now_s
            self.events.append((CRITICAL, f"Attitude failure detected: {what}"))
            self.events.append((CRITICAL, "Critical failure detected: terminate flight"))
            self.disarm(force=True, reason="flight termination")
        elif not self._failure_warned:
            self._failure_warned = True
            self.events.append((WARNING, f"Attitude failure detected: {what} (flight "
                                         "termination disabled by CBRK_FLIGHTTERM)"))

    def _auto_disarm(self, now_s: float) -> None:
        if not self.landed or self._landed_since is None:
            return
        sp = self._last_setpoint
        if sp is not None and self.state is not None and self._lifts_off(sp):
            self._landed_since = now_s  # the motors run to lift it off: no countdown
            return
        if self._flew_since_arming:
            limit, why = float(self.params.get("COM_DISARM_LAND")), "auto disarm after landing"
            since = self._landed_since
        else:
            limit, why = float(self.params.get("COM_DISARM_PRFLT")), "auto preflight disarming"
            since = max(self._landed_since, self._armed_at)
        if limit > 0.0 and now_s - since >= limit and self._takeoff is None:
            self.disarm(reason=why)

    def _offboard_failsafe(self, now_s: float) -> None:
        if self.mode is FlightMode.OFFBOARD and self.trajectory is None:
            times = self._target_times
            if not times:
                return  # a scenario that starts in OFFBOARD: no stream yet, so none lost
            timeout = self._loss_timeouts()[0]
            if now_s - times[-1] > timeout and not self._offboard_lost:
                self._offboard_lost = True
                delay = float(self.params.get("COM_FAIL_ACT_T"))
                action = self._failsafe_mode()
                self.mode = FlightMode.LOITER
                self._enter(FlightMode.LOITER)
                self._failsafe_at = now_s + delay
                self.events.append((WARNING, f"Offboard signal lost: hold {delay:g} s, then "
                                             f"{action.px4_name}"))
            return
        if self._failsafe_at is not None and now_s >= self._failsafe_at:
            action = self._failsafe_mode()
            self._failsafe_at = None
            self._offboard_lost = False
            if action is not self.mode:
                self.mode = action
                self._enter(action)
                self.events.append((WARNING, f"Failsafe: Mode {action.px4_name}"))

    def _data_link_failsafe(self, now_s: float) -> None:
        """NAV_DLL_ACT after COM_DL_LOSS_T without a ground-station message (armed only)."""
        if self.data_link_lost or \
                now_s - self._gcs_heard_s <= self._loss_timeouts()[1]:  # type: ignore[operator]
            return
        self.data_link_lost = True
        choice = int(self.params.get("NAV_DLL_ACT"))
        action = {1: FlightMode.LOITER, 3: FlightMode.LAND}.get(choice)
        if action is None:
            self.events.append((CRITICAL, "Connection to ground station lost"))
            return
        if self.mode is FlightMode.LAND or (self.landed and action is FlightMode.LAND):
            action = self.mode  # already landing (or on the ground): nothing better to do
        self.events.append((CRITICAL, f"Connection to ground station lost: Mode "
                                      f"{action.px4_name}"))
        if action is not self.mode:  # a pending offboard-loss action stays pending
            self.mode = action
            self._enter(action)

    def _failsafe_mode(self) -> FlightMode:
        action = int(self.params.get("COM_OBL_RC_ACT"))
        return {0: FlightMode.POSCTL, 4: FlightMode.LAND}.get(action, FlightMode.LOITER)

    def _cancel_failsafe(self) -> None:
        self._failsafe_at = None
        self._offboard_lost = False
