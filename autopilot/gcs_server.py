"""The autopilot's side of the ground-station links, as PX4 SITL presents it.

Links (UDP, each bound to a local port of its own, sending unasked to a configured remote and
answering every address that talks to it — several ground stations at once):

- ``gcs``: local 18570 + instance -> 14550 + instance (QGroundControl, MAVProxy); every
  ``gcs`` tool calls the local port, so they never contend for 14550;
- ``api``: local 14580 + instance -> 14540 + instance (MAVSDK, offboard programs).

This module turns received messages into commander and parameter calls and answers them
through the codec; it schedules the telemetry. It has no loop and no clock of its own: the
process calls ``handle`` for every message, ``on_step`` at every controller step (simulation
time) and ``heartbeat`` once a second of wall time (so a ground station sees the vehicle even
while the simulation is paused).

Protocol, as PX4 (the MAVLink common set is the reference):

- every COMMAND_LONG / COMMAND_INT addressed to us (target system 0 or ours, component 0 or 1)
  gets exactly one COMMAND_ACK, addressed to its sender; a result other than ACCEPTED comes
  with a STATUSTEXT saying why. Messages for other systems or components are counted in
  ``ignored`` and left alone.
- parameters: PARAM_REQUEST_LIST, PARAM_REQUEST_READ (by name or index), PARAM_SET answered by
  PARAM_VALUE (INT32 values bytewise, as PX4); a refused set answers the unchanged value plus a
  STATUSTEXT; every accepted set is echoed to every link.
- every refusal (command, parameter, target, mission) is counted in ``rejected``, and its
  STATUSTEXT, which goes to every peer, is rationed: at most one per reason (``_reject``'s
  key) per REJECT_TEXT_INTERVAL_S, so a flood of bad requests is reported, not echoed. The
  per-message answer (COMMAND_ACK, PARAM_VALUE, MISSION_ACK) is never rationed.
- missions: none held; MISSION_REQUEST_LIST -> MISSION_COUNT 0 of the same mission type.
- telemetry at per-link rates (MAV_CMD_SET_MESSAGE_INTERVAL), stamped in simulation time;
  the motors (SERVO_OUTPUT_RAW, ACTUATOR_OUTPUT_STATUS) are the rotor commands the process
  passes to ``on_step``, scaled as PX4 SITL's outputs (``autopilot.codec``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

from autopilot import geofence
from autopilot import params as params_mod
from autopilot import px4_modes
from autopilot import quaternion as quat
from autopilot import signing
from autopilot.codec import (_ACC_BITS, _POS_BITS, _VEL_BITS, FORCE_SET, TRUTH_POSITION_NAME,
                             YAW_IGNORE, YAW_RATE_IGNORE, Codec, GeoPoint)
from autopilot.commander import (ACCEPTED, DENIED, FAILED, FORCE_MAGIC, CommandResult,
                                 Commander)
from autopilot.control.types import PositionSetpoint
from autopilot.px4_modes import FlightMode
from autopilot.signing import SigningGate
from autopilot.udp import Address, UdpEndpoint

M = mavlink2
UNSUPPORTED = M.MAV_RESULT_UNSUPPORTED
VERSION = (0, 1, 0)
CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED)
"""What this autopilot implements: MAVLink 2, COMMAND_INT, bytewise parameters, local position
targets. Not claimed: missions, FTP, attitude targets, global targets, terrain (signing has no
capability bit)."""

SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | M.MAV_SYS_STATUS_SENSOR_3D_MAG | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
           | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
           | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
           | M.MAV_SYS_STATUS_AHRS | M.MAV_SYS_STATUS_PREARM_CHECK)
"""SYS_STATUS sensor bits: the simulator's state stands in for every sensor; all healthy while
the plant link is alive. PREARM_CHECK healthy = the vehicle would arm now."""

BATTERY_VOLTAGE_V = 16.2   # no battery model: a full 4S pack, documented as such
BATTERY_REMAINING_PCT = 100

SMC_MESSAGES = (M.MAVLINK_MSG_ID_DEBUG_VECT, M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT)
FAST = (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
        M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED)
API_SERVO_OUTPUT_RAW_HZ = 10.0
"""SERVO_OUTPUT_RAW on the offboard-API link: PX4's rate in its ``onboard`` MAVLink mode, which
PX4 SITL starts on that link (``ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink``). On the
ground-station link PX4 SITL raises it to 50 Hz with the fast group (the same file's ``mavlink
stream -r 50 -s SERVO_OUTPUT_RAW_0``), here ``telemetry_hz``."""
API_POSITION_TARGET_LOCAL_NED_HZ = 10.0
"""POSITION_TARGET_LOCAL_NED on the offboard-API link: PX4's rate in its ``onboard`` mode
(``src/modules/mavlink/mavlink_main.cpp``, MAVLINK_MODE_ONBOARD). The script on that link sent
the target it echoes; the ground-station link has it with the fast group, at ``telemetry_hz``."""


def _whole(x: float) -> int | None:
    """A command parameter as an integer; None for NaN/inf (MAVLink's "unset")."""
    return int(round(x)) if math.isfinite(x) else None


REJECT_TEXT_INTERVAL_S = 1.0
"""Wall time between two STATUSTEXTs about the same reason of refusal (``_reject``'s key): a
stream of bad targets at 50 Hz, or a flood of bad commands, is reported, not echoed to every
peer at its own rate (every refusal is counted, every command still ACKed). The keys come from a
bounded set (a kind of refusal, a command this autopilot knows with its result, a parameter of
the table), so a flood of varied requests cannot multiply the texts either."""

# Command parameters (0-based indices into param1..param7, COMMAND_INT's x, y, z being 4, 5, 6)
# that the command uses: ``required`` must be finite numbers; ``optional`` may be NaN
# (MAVLink's "unset": MAVSDK sends NaN for every parameter it does not use) but never ±inf.
# Parameters a command does not use are not looked at, whatever they hold.
COMMAND_PARAMS: dict[int, tuple[tuple[int, ...], tuple[int, ...]]] = {
    M.MAV_CMD_COMPONENT_ARM_DISARM: ((0,), (1,)),
    M.MAV_CMD_DO_SET_MODE: ((0, 1), (2,)),
    M.MAV_CMD_NAV_TAKEOFF: ((), (6,)),
    M.MAV_CMD_NAV_LAND: ((), ()),
    M.MAV_CMD_NAV_LOITER_UNLIM: ((), ()),
    M.MAV_CMD_REQUEST_MESSAGE: ((0,), ()),
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: ((), ()),
    M.MAV_CMD_GET_HOME_POSITION: ((), ()),
    M.MAV_CMD_SET_MESSAGE_INTERVAL: ((0, 1), ()),
    M.MAV_CMD_GET_MESSAGE_INTERVAL: ((0,), ()),
}


def nonfinite_param(command: int, p: tuple) -> str | None:
    """The reason to refuse ``command`` for a NaN or ±inf in a parameter it uses; None if none
    (or the command is not one of COMMAND_PARAMS: it is then refused as unsupported)."""
    required, optional = COMMAND_PARAMS.get(command, ((), ()))
    for i in required:
        if not math.isfinite(p[i]):
            return f"param{i + 1} is {p[i]!r}, not a number"
    for i in optional:
        if math.isinf(p[i]):
            return f"param{i + 1} is {p[i]!r}"
    return None


def nonfinite_target_fields(msg, mask: int, setpoint: PositionSetpoint) -> list[str]:
    """The fields of a (SET_)POSITION_TARGET_LOCAL_NED that its ``type_mask`` uses and that
    hold NaN or ±inf. ``setpoint`` is ``Codec.decode_position_target``'s: a field the mask
    ignores comes back NaN there, one it uses as sent, so a NaN in a used field is the
    sender's. With FORCE_SET the afx.. fields (forces, not decoded) and yaw_rate (not part of a
    setpoint) are checked on the message itself."""
    # A used field's value is the message's own, so when every one of the message's fields is
    # finite none is bad: their sum is then finite (a NaN or an inf among them never gives a
    # finite sum; finite ones that overflow to inf only take the field-by-field path below).
    if math.isfinite(msg.x + msg.y + msg.z + msg.vx + msg.vy + msg.vz + msg.afx + msg.afy
                     + msg.afz + msg.yaw + msg.yaw_rate):
        return []
    bad = []
    for names, bits, values in ((("x", "y", "z"), _POS_BITS, setpoint.position_m),
                                (("vx", "vy", "vz"), _VEL_BITS, setpoint.velocity_m_s)):
        bad += [n for n, bit, v in zip(names, bits, values)
                if not mask & bit and not math.isfinite(v)]
    accs = (msg.afx, msg.afy, msg.afz) if mask & FORCE_SET else setpoint.acceleration_m_s2
    bad += [n for n, bit, v in zip(("afx", "afy", "afz"), _ACC_BITS, accs)
            if not mask & bit and not math.isfinite(v)]
    if not mask & YAW_IGNORE and not math.isfinite(setpoint.yaw_rad):
        bad.append("yaw")
    if not mask & YAW_RATE_IGNORE and not math.isfinite(msg.yaw_rate):
        bad.append("yaw_rate")
    return bad


ESTIMATOR_STATUS_HZ = 10.0
ODOMETRY_HZ = 10.0


def default_rates_hz(telemetry_hz: float, gcs_link: bool) -> dict[int, float]:
    """The streams a link starts with (Hz of simulation time). ``gcs_link``: the ground-station
    link (QGroundControl, MAVProxy, the log) rather than the offboard-API link (MAVSDK).

    The ground-station link also carries the SMC internals and ACTUATOR_OUTPUT_STATUS at
    ``telemetry_hz``, for tuning and for ``gcs report`` (PX4's ground-station link sends its
    DEBUG_VECT and NAMED_VALUE_FLOAT at 1 Hz, and ACTUATOR_OUTPUT_STATUS only when asked: it is
    in none of PX4's default stream lists); on the API link they are off until asked for.
    """
    rates = {msg_id: telemetry_hz for msg_id in FAST}
    rates[M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW] = telemetry_hz if gcs_link else API_SERVO_OUTPUT_RAW_HZ
    if not gcs_link:
        rates[M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED] = API_POSITION_TARGET_LOCAL_NED_HZ
    rates[M.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS] = telemetry_hz if gcs_link else 0.0
    rates.update({M.MAVLINK_MSG_ID_ATTITUDE: 10.0, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
                  M.MAVLINK_MSG_ID_ATTITUDE_TARGET: 10.0, M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
                  M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0, M.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
                  M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0, M.MAVLINK_MSG_ID_HOME_POSITION: 0.5})
    for msg_id in SMC_MESSAGES:
        rates[msg_id] = telemetry_hz if gcs_link else 0.0
    # the onboard estimator's (sent only when the vehicle flies on it): its status and its
    # estimate with covariances as PX4 streams them, and the ground truth for `gcs report`
    rates[M.MAVLINK_MSG_ID_ESTIMATOR_STATUS] = ESTIMATOR_STATUS_HZ
    rates[M.MAVLINK_MSG_ID_ODOMETRY] = ODOMETRY_HZ
    rates[M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION] = telemetry_hz if gcs_link else 0.0
    return rates


STREAMABLE = frozenset(default_rates_hz(1.0, True))
MAX_PEERS_PER_LINK = 16
DUE_TABLE_MAX = 4096  # Link.due remembers at most this many ticks' streams (one cycle's)


def _upper_triangle(m) -> list[float]:
    """The 21 elements of a 6×6 symmetric matrix's upper-right triangle, row by row (ODOMETRY's
    covariance layout)."""
    return [float(m[i][j]) for i in range(6) for j in range(i, 6)]


def odometry_covariances(position, attitude, velocity) -> tuple[list[float], list[float]]:
    """ODOMETRY's pose and velocity covariances from the estimator's 3×3 blocks (position m²,
    attitude rad² about the body axes, velocity m²/s²): block-diagonal 6×6 (cross terms left
    0), the unknown angular-rate part NaN as the message defines."""
    pose = [[0.0] * 6 for _ in range(6)]
    vel = [[0.0] * 6 for _ in range(6)]
    for i in range(3):
        for j in range(3):
            pose[i][j] = float(position[i][j])
            pose[3 + i][3 + j] = float(attitude[i][j])
            vel[i][j] = float(velocity[i][j])
    for i in range(3, 6):
        vel[i][i] = math.nan
    return _upper_triangle(pose), _upper_triangle(vel)


PEER_TIMEOUT_S = 10.0


@dataclass
class Link:
    """One ground-station link: its socket, who to send to, and its stream periods (ticks).

    peers : where telemetry goes: the configured remote (``fixed``, always) and every address
    that has talked to the link. A learned peer silent for PEER_TIMEOUT_S (wall clock) is
    dropped, and when MAX_PEERS_PER_LINK are learned the longest silent makes room, so ground
    stations that come and go (a restarted MAVProxy on a new port) never lock a new one out.

    signing : on a signed link (``--signing-passphrase-file``), the ``SigningGate`` every
    received frame must pass before it is acted on, or even makes its sender a peer.

    periods : msg id -> its stream's period in attitude ticks (0: off), read by ``due``;
    change it only through ``set_period`` (which drops ``due``'s plan).
    """

    name: str
    endpoint: UdpEndpoint | None
    peers: list[Address] = field(default_factory=list)
    periods: dict[int, int] = field(default_factory=dict)
    defaults: dict[int, int] = field(default_factory=dict)
    heard: dict[Address, float] = field(default_factory=dict)
    fixed: tuple[Address, ...] = ()
    signing: SigningGate | None = None  # a signed link: only frames this gate accepts count
    # (gcd and lcm of the periods, {tick % lcm: the ids due} or None): ``due``'s plan
    _schedule: tuple[int, int, dict | None] | None = field(default=None, init=False,
                                                           repr=False, compare=False)

    def __post_init__(self) -> None:
        self.fixed = tuple(self.peers)

    def set_period(self, msg_id: int, period: int) -> None:
        """Stream ``msg_id`` every ``period`` ticks (0: not at all). Change ``periods`` only
        so: ``due`` plans from it."""
        self.periods[msg_id] = period
        self._schedule = None

    def due(self, tick: int) -> tuple[int, ...]:
        """The message ids due at attitude tick ``tick``, in ``periods``' order (empty at most
        ticks: telemetry is slower than the attitude loop)."""
        schedule = self._schedule
        if schedule is None:
            streaming = [p for p in self.periods.values() if p > 0]
            step = math.gcd(*streaming)  # no stream is due at a tick this does not divide
            cycle = math.lcm(*streaming) if streaming else 0  # the pattern repeats after it
            # remember each due tick's ids, unless the cycle is so long (periods a ground
            # station set to odd values) that the table could grow large
            table = {} if cycle and cycle // step <= DUE_TABLE_MAX else None
            schedule = self._schedule = (step, cycle, table)
        step, cycle, table = schedule
        if step == 0 or tick % step:
            return ()
        if table is None:
            return tuple(m for m, p in self.periods.items() if p > 0 and tick % p == 0)
        phase = tick % cycle
        ids = table.get(phase)
        if ids is None:  # phase % p == tick % p: every p divides the cycle
            ids = table[phase] = tuple(m for m, p in self.periods.items()
                                       if p > 0 and phase % p == 0)
        return ids

    def add_peer(self, addr: Address, now_s: float) -> bool:
        """Note that ``addr`` talked at wall time ``now_s``; True when it is new."""
        new = addr not in self.peers
        if new and addr not in self.fixed:
            learned = [p for p in self.peers if p not in self.fixed]
            if len(learned) >= MAX_PEERS_PER_LINK:
                oldest = min(learned, key=lambda p: self.heard.get(p, 0.0))
                self.drop(oldest)
        if new:
            self.peers.append(addr)
        self.heard[addr] = now_s
        return new

    def drop(self, addr: Address) -> None:
        if addr in self.peers and addr not in self.fixed:
            self.peers.remove(addr)
        self.heard.pop(addr, None)

    def prune(self, now_s: float) -> None:
        """Drop learned peers silent for longer than PEER_TIMEOUT_S."""
        for addr in [p for p in self.peers if p not in self.fixed]:
            if now_s - self.heard.get(addr, now_s) > PEER_TIMEOUT_S:
                self.drop(addr)


class GroundStationServer:
    """MAVLink handling for the ground-station links. See the module docstring.

    codec : the autopilot's codec (system id, component 1). commander, params : the flight
    state it commands. links : the ``Link``s (``endpoint`` None for the log, which only
    collects). attitude_hz : the step rate that ``on_step`` is called at. home : the local
    frame's origin on the globe. log : a ``TlogWriter`` or None (everything sent to the first
    link and everything received goes into it). link_ok : callable -> plant link alive.
    """

    def __init__(self, codec: Codec, commander: Commander, params: params_mod.Parameters,
                 links: list[Link], attitude_hz: int, telemetry_hz: float, home: GeoPoint,
                 log=None, link_ok=lambda: True, thrust_total_N: float = 1.0) -> None:
        self.codec = codec
        self.commander = commander
        self.params = params
        self.links = links
        self.attitude_hz = attitude_hz
        self.home = home
        self.log = log
        self.link_ok = link_ok
        self.thrust_total_N = thrust_total_N
        self.system_id = codec.system_id
        self.received = 0
        self.ignored = 0
        self.rejected: dict[str, int] = {}
        self.ignored_types: dict[str, int] = {}  # received, not handled: by message type
        self._reject_text_s: dict[str, float] = {}  # key -> wall time of its last STATUSTEXT
        self._reject_counts: dict[str, int] = {}    # key -> refusals under it so far
        self.now_s = 0.0
        self._statustext_id = 0
        # the rotor commands last sent to the plant (fractions of thrust_max, PX4's quad-X
        # order) and whether armed: SERVO_OUTPUT_RAW and ACTUATOR_OUTPUT_STATUS report them
        self.rotor_fraction: tuple[float, ...] = (0.0,) * 4
        self.rotors_armed = False
        for link in links:
            gcs_link = link.name != "api"
            link.defaults = {msg_id: self._period_ticks(hz) for msg_id, hz in
                             default_rates_hz(telemetry_hz, gcs_link).items()}
            link.periods = {}
            for msg_id, period in link.defaults.items():
                link.set_period(msg_id, period)
        self._encoder_of = self._encoders()
        self._handlers = {
            M.MAVLINK_MSG_ID_COMMAND_LONG: self._on_command_long,
            M.MAVLINK_MSG_ID_COMMAND_INT: self._on_command_int,
            M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: self._on_param_request_list,
            M.MAVLINK_MSG_ID_PARAM_REQUEST_READ: self._on_param_request_read,
            M.MAVLINK_MSG_ID_PARAM_SET: self._on_param_set,
            M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: self._on_mission_request_list,
            M.MAVLINK_MSG_ID_MISSION_COUNT: self._on_mission_count,
            M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: self._on_mission_clear_all,
            M.MAVLINK_MSG_ID_TIMESYNC: self._on_timesync,
            M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: self._on_position_target,
        }
        # the onboard estimator the vehicle flies on (None: the true state) and the latest true
        # state (for HIL_STATE_QUATERNION); the process sets both
        self.estimator = None
        self.truth = None
        self.on_target = None  # the process's hook: called after every accepted target
        self.on_new_peer = None  # the process's hook: called when a new address talks to us
        self.check_params = None  # the process's hook: -> warnings about the accepted gains

    # --- sending -------------------------------------------------------------------------------

    def _period_ticks(self, hz: float) -> int:
        return 0 if hz <= 0.0 else max(1, round(self.attitude_hz / hz))

    def send_to(self, link: Link, addr: Address, data: bytes) -> None:
        if link.endpoint is not None:
            link.endpoint.send(data, addr)
        self._log(data)

    def broadcast(self, data: bytes) -> None:
        """To every peer of every link (and the log)."""
        for link in self.links:
            if link.endpoint is not None:
                for peer in link.peers:
                    link.endpoint.send(data, peer)
        self._log(data)

    def _log(self, data: bytes) -> None:
        if self.log is not None:
            self.log.write(data)

    def statustext(self, severity: int, text: str) -> None:
        self._statustext_id = self._statustext_id % 65535 + 1
        self.broadcast(self.codec.encode_statustext(severity, text, self._statustext_id))

    def flush_events(self) -> list[tuple[int, str]]:
        """Send the commander's pending operator messages; return them (the process prints)."""
        events, self.commander.events = self.commander.events, []
        for severity, text in events:
            self.statustext(severity, text)
        return events

    def heartbeat(self, plant_link_ok: bool = True) -> None:
        """HEARTBEAT to every peer (once a second of wall time); forgets silent peers."""
        now = time.monotonic()
        for link in self.links:
            link.prune(now)
        cmd = self.commander
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if cmd.mode is FlightMode.POSCTL:
            base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        else:
            base |= M.MAV_MODE_FLAG_AUTO_ENABLED
        if cmd.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        if cmd.terminated:  # PX4: force_failsafe (flight termination) overrides the rest
            status = M.MAV_STATE_FLIGHT_TERMINATION
        elif not plant_link_ok:
            status = M.MAV_STATE_CRITICAL
        else:
            status = M.MAV_STATE_ACTIVE if cmd.armed else M.MAV_STATE_STANDBY
        self.broadcast(self.codec.encode_heartbeat(
            type=M.MAV_TYPE_QUADROTOR, autopilot=M.MAV_AUTOPILOT_PX4, base_mode=base,
            custom_mode=cmd.mode.custom_mode, system_status=status))

    # --- telemetry -----------------------------------------------------------------------------

    def on_step(self, tick: int, stamp_usec: int, state, setpoint: PositionSetpoint,
                out=None, only=None, rotors=None, armed: bool | None = None) -> None:
        """Send every stream due at attitude tick ``tick`` (simulation time ``stamp_usec``) on
        each link with a peer (and log the first link's: the telemetry log).

        out : the cascade's output this step (None while disarmed: no SMC internals, no
        attitude target). only : restrict to these message ids (the hold-for-target preview).
        rotors : the rotor commands sent to the plant this step, as fractions of thrust_max_N
        in PX4's quad-X order (HIL_ACTUATOR_CONTROLS controls[0:4]; zeros while disarmed or
        idle), with ``armed`` (default: the commander's); None keeps the last ones.
        """
        self.now_s = stamp_usec / 1e6
        if rotors is not None:
            self.rotor_fraction = tuple(rotors)
            self.rotors_armed = self.commander.armed if armed is None else bool(armed)
        log_link = self.links[0] if self.log is not None else None
        cache: dict[int, tuple[bytes, ...]] | None = None  # msg id -> its frames, every link's
        for link in self.links:
            if not link.peers and link is not log_link:
                continue  # no one to send to and no log to write: nothing to encode
            due = link.due(tick)
            if not due:
                continue  # most ticks: telemetry is slower than the attitude loop
            if cache is None:
                cache, encoders, ms = {}, self._encoder_of, stamp_usec // 1000
            frames: list[bytes] = []
            for msg_id in due:
                if only is not None and msg_id not in only:
                    continue
                got = cache.get(msg_id)
                if got is None:
                    got = cache[msg_id] = encoders[msg_id](ms, stamp_usec, state, setpoint, out)
                frames += got
            if not frames:
                continue
            if link.endpoint is not None and link.peers:
                payload = b"".join(frames)
                for peer in link.peers:
                    link.endpoint.send(payload, peer)
            if link is log_link:
                self.log.write_frames(frames)

    def _encoders(self) -> dict:
        """msg id -> its stream's encoder: (time_boot_ms, time_usec, state, setpoint, out) ->
        the frames to send (a tuple of whole frames; empty: nothing to say now). See
        ``on_step``'s arguments."""
        return {
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position_ned,
            M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._attitude_quaternion,
            M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: self._position_target_local_ned,
            M.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position_int,
            M.MAVLINK_MSG_ID_ATTITUDE_TARGET: self._attitude_target,
            M.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            M.MAVLINK_MSG_ID_BATTERY_STATUS: self._battery_status,
            M.MAVLINK_MSG_ID_SYSTEM_TIME: self._system_time,
            M.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            M.MAVLINK_MSG_ID_DEBUG_VECT: self._smc_vectors,
            M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: self._smc_scalars,
            M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: self._servo_output_raw,
            M.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: self._actuator_output_status,
            M.MAVLINK_MSG_ID_ESTIMATOR_STATUS: self._estimator_status,
            M.MAVLINK_MSG_ID_ODOMETRY: self._odometry,
            M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION: self._hil_state_quaternion,
        }

    def _local_position_ned(self, ms, usec, state, setpoint, out) -> tuple[bytes, ...]:
        return (self.codec.encode_local_position_ned(ms, state.position_m, state.velocity_m_s),)

    def _attitude_quaternion(self, ms, usec, state, setpoint, out) -> tuple[bytes, ...]:
        return (self.codec.encode_attitude_quaternion(ms, state.attitude,
                                                      state.body_rate_rad_s),)

    def _position_target_local_ned(self, ms, usec, state, setpoint, out) -> tuple[bytes, ...]:
        return (self.codec.encode_position_target_local_ned(ms, setpoint),)

    def _attitude(self, ms, usec, state, setpoint, out) -> tuple[bytes, ...]:
        return (self.codec.encode_attitude(ms, state.attitude, state.body_rate_rad_s),)

    def _global_position_int(self, ms, usec, state, setpoint, out) -> tuple[bytes, ...]:
        return (self.codec.encode_global_position_int(ms, state.position_m, state.velocity_m_s,
                                                      state.attitude, self.home),)

    def _attitude_target(self, ms, usec, state, setpoint, out) -> tuple[bytes, ...]:
        if out is None:
            return (self.codec.encode_attitude_target(ms, state.attitude, (0.0, 0.0, 0.0), 0.0),)
        return (self.codec.encode_attitude_target(ms, out.desired_attitude,
                                                  out.reference.body_rate_rad_s,
                                                  out.thrust_N / self.thrust_total_N),)

    def _sys_status(self, ms, usec, state, setpoint, out) -> tuple[bytes, ...]:
        health = SENSORS
        if not self.link_ok():
            health = 0
        elif self.commander.armed or not self._armable():
            health &= ~M.MAV_SYS_STATUS_PREARM_CHECK
        c = self.codec
        return (c.encode_sys_status(SENSORS, 0, round(BATTERY_VOLTAGE_V * 1000),
                                    BATTERY_REMAINING_PCT, 0, c.rx_errors, health),)

    def _extended_sys_state(self, ms, usec, state, setpoint, out) -> tuple[bytes, ...]:
        return (self.codec.encode_extended_sys_state(self.commander.landed_state),)

    def _battery_status(self, ms, usec, state, setpoint, out) -> tuple[bytes, ...]:
        return (self.codec.encode_battery_status(BATTERY_VOLTAGE_V, BATTERY_REMAINING_PCT),)

    def _system_time(self, ms, usec, state, setpoint, out) -> tuple[bytes, ...]:
        return (self.codec.encode_system_time(int(time.time() * 1e6), ms),)

    def _home_position(self, ms, usec, state, setpoint, out) -> tuple[bytes, ...]:
        return (self.codec.encode_home_position(self.home, self.commander.home_m, usec),)

    def _smc_vectors(self, ms, usec, state, setpoint, out) -> tuple[bytes, ...]:
        """DEBUG_VECT: the sliding variables s1 (m/s), s2 (rad/s), the attitude error's vector
        part and the torque (N m); none while disarmed."""
        if out is None:
            return ()
        c = self.codec
        return (c.encode_debug_vect("SMC_S1", usec, out.position.sliding_m_s),
                c.encode_debug_vect("SMC_S2", usec, out.attitude.sliding_rad_s),
                c.encode_debug_vect("SMC_ETA_E", usec, out.attitude.error[:3]),
                c.encode_debug_vect("SMC_TAU", usec, out.torque_Nm))

    def _smc_scalars(self, ms, usec, state, setpoint, out) -> tuple[bytes, ...]:
        """NAMED_VALUE_FLOAT: the attitude error's scalar part and u1 (N); none while
        disarmed."""
        if out is None:
            return ()
        c = self.codec
        return (c.encode_named_value_float("SMC_QE", ms, out.attitude.error[3]),
                c.encode_named_value_float("SMC_U1", ms, out.thrust_N))

    def _servo_output_raw(self, ms, usec, state, setpoint, out) -> tuple[bytes, ...]:
        return (self.codec.encode_servo_output_raw(usec, self.rotor_fraction,
                                                   self.rotors_armed),)

    def _actuator_output_status(self, ms, usec, state, setpoint, out) -> tuple[bytes, ...]:
        return (self.codec.encode_actuator_output_status(usec, self.rotor_fraction,
                                                         self.rotors_armed),)

    # The onboard estimator's streams: ESTIMATOR_STATUS, ODOMETRY (the estimate with its
    # covariance) and HIL_STATE_QUATERNION (the ground truth, as PX4 SITL shows it), only when
    # the vehicle flies on the estimator (``estimator`` set); nothing on the true state.

    def _estimator_status(self, ms, usec, state, setpoint, out) -> tuple[bytes, ...]:
        est = self.estimator
        if est is None:
            return ()
        st = est.status()
        return (self.codec.encode_estimator_status(
            usec, st.flags, st.vel_ratio, st.pos_horiz_ratio, st.pos_vert_ratio, st.mag_ratio,
            0.0, 0.0, st.pos_horiz_accuracy_m, st.pos_vert_accuracy_m),)

    def _odometry(self, ms, usec, state, setpoint, out) -> tuple[bytes, ...]:
        est = self.estimator
        if est is None or not est.filter.initialised:
            return ()
        ekf = est.filter
        pose, velocity = odometry_covariances(ekf.position_covariance(),
                                              ekf.attitude_covariance(),
                                              ekf.velocity_covariance())
        # the counter itself, not status()'s copy (the whole status for one field)
        return (self.codec.encode_odometry_estimate(usec, state, pose, velocity,
                                                    est.reset_counter),)

    def _hil_state_quaternion(self, ms, usec, state, setpoint, out) -> tuple[bytes, ...]:
        truth = self.truth
        if self.estimator is None or truth is None:
            return ()
        # and the true position in float (NED, m) beside it: HIL_STATE_QUATERNION's degE7 is
        # 1.1 cm, coarser than a flight on motion capture is good (``gcs report`` takes this)
        c = self.codec
        return (c.encode_hil_state_quaternion(usec, truth, self.home),
                c.encode_debug_vect(TRUTH_POSITION_NAME, usec, truth.position_m))

    def _armable(self) -> bool:
        cmd = self.commander
        return (self.link_ok() and cmd.landed and cmd.state is not None and not cmd.terminated
                and not cmd.failure.failure and (cmd.preflight is None or not cmd.preflight()))

    # --- receiving -----------------------------------------------------------------------------

    def handle(self, link: Link, msg, addr: Address) -> None:
        """One message from ``addr`` on ``link``. Never raises.

        On a signed link a frame the link's gate refuses (unsigned, wrongly signed, replayed)
        is counted in ``rejected`` under the reason and dropped before anything else: no
        answer to its sender, no peer learned, no effect; the operator gets at most one
        "... message refused" STATUSTEXT a second per reason and link (``_reject``)."""
        gate = link.signing
        if gate is not None:
            try:
                refused = gate.check(msg.get_msgbuf())
            except Exception:  # noqa: BLE001 - whatever it is, it is not correctly signed
                refused = signing.BAD_SIGNATURE
            if refused is not None:
                self._reject(refused, f"{refused} message refused", f"{link.name} {refused}")
                return
        self.received += 1
        if link.add_peer(addr, time.monotonic()):
            self.heartbeat(self.link_ok())
            if self.on_new_peer is not None:
                self.on_new_peer()
        if self.log is not None:  # one whole frame, as received
            self.log.write_frames((bytes(msg.get_msgbuf()),))
        handler = self._handlers.get(msg.get_msgId())
        if handler is None:
            self._unhandled(msg)
            return
        target_system = getattr(msg, "target_system", 0)
        target_component = getattr(msg, "target_component", 0)
        if target_system not in (0, self.system_id) or target_component not in (0, 1):
            self.ignored += 1
            return
        try:
            handler(link, msg, addr)
        except Exception as exc:  # noqa: BLE001 - a bad message must never stop the autopilot
            if msg.get_msgId() in (M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_COMMAND_INT):
                self.send_to(link, addr, self.codec.encode_command_ack(
                    msg.command, FAILED, msg.get_srcSystem(), msg.get_srcComponent()))
            self._reject("handler error", f"{msg.get_type()} refused: {exc}")

    def _reject(self, kind: str, text: str, key: str | None = None,
                severity: int = M.MAV_SEVERITY_WARNING) -> None:
        """Count a refused request in ``rejected[kind]`` and say why in a STATUSTEXT: at most
        one per ``key`` (the reason; ``kind`` when None) per REJECT_TEXT_INTERVAL_S of wall
        time, each after the first with the running count of its key ("... (51 refused)").
        Every refusal is counted, whether its text goes out or not."""
        self.rejected[kind] = self.rejected.get(kind, 0) + 1
        key = kind if key is None else key
        count = self._reject_counts[key] = self._reject_counts.get(key, 0) + 1
        now = time.monotonic()
        last = self._reject_text_s.get(key)
        if last is not None and now - last < REJECT_TEXT_INTERVAL_S:
            return
        self._reject_text_s[key] = now
        if count > 1:
            text = f"{text} ({count} refused)"
        self.statustext(severity, text)

    def _unhandled(self, msg) -> None:
        """A message of a type this autopilot does not act on (a ground station's HEARTBEAT,
        an unknown message id): counted by type in ``ignored_types``, nothing else."""
        name = msg.get_type()
        self.ignored_types[name] = self.ignored_types.get(name, 0) + 1

    def _ack(self, link: Link, msg, addr: Address, command: int, res: CommandResult) -> None:
        self.send_to(link, addr, self.codec.encode_command_ack(
            command, res.result, msg.get_srcSystem(), msg.get_srcComponent()))
        if not res.accepted:
            # the reason's key: the command and its result for a command we know, one key for
            # every other (an unknown id is unsupported whatever it is)
            key = (f"command {command} {res.result}" if command in COMMAND_PARAMS
                   else "command unsupported")
            self._reject("command", res.reason or "Command refused", key,
                         M.MAV_SEVERITY_WARNING if res.result != UNSUPPORTED
                         else M.MAV_SEVERITY_INFO)

    def _on_command_long(self, link, msg, addr) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        res = self._command(link, addr, msg.command, p, None)
        self._ack(link, msg, addr, msg.command, res)

    def _on_command_int(self, link, msg, addr) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        res = self._command(link, addr, msg.command, p, msg.frame)
        self._ack(link, msg, addr, msg.command, res)

    def _command(self, link: Link, addr: Address, command: int, p: tuple, frame) -> CommandResult:
        """Run one command; ``frame`` is COMMAND_INT's (None for COMMAND_LONG)."""
        cmd = self.commander
        name = M.enums["MAV_CMD"][command].name if command in M.enums["MAV_CMD"] else str(command)
        if command not in COMMAND_PARAMS:
            return CommandResult(UNSUPPORTED, f"Command {name} unsupported")
        bad = nonfinite_param(command, p)
        if bad is not None:
            self.rejected["command_nonfinite"] = self.rejected.get("command_nonfinite", 0) + 1
            return CommandResult(DENIED, f"{name.removeprefix('MAV_CMD_')} refused: {bad}")
        if command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            force = _whole(p[1]) == FORCE_MAGIC  # NaN (MAVSDK's "unset") is no force
            if p[0] == 1.0:
                return cmd.arm(self.link_ok(), force)
            if p[0] == 0.0:
                return cmd.disarm(force)
            return CommandResult(DENIED, f"Arm/disarm: param1 {p[0]!r} is neither 0 nor 1")
        if command == M.MAV_CMD_DO_SET_MODE:
            if not (_whole(p[0]) or 0) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return CommandResult(UNSUPPORTED, "Set mode: only PX4 custom modes")
            main, sub = _whole(p[1]), _whole(p[2]) or 0
            if main is None:
                return CommandResult(DENIED, f"Set mode: main mode {p[1]!r}")
            mode = px4_modes.flight_mode(main, sub)
            if mode is None:
                return CommandResult(UNSUPPORTED, f"Mode {px4_modes.mode_name(main, sub)} not "
                                                  "supported")
            return cmd.set_mode(mode)
        if command == M.MAV_CMD_NAV_TAKEOFF:
            altitude = self._takeoff_altitude(p[6], frame)
            climb = float(self.params.get("MIS_TAKEOFF_ALT")) if altitude is None else altitude
            absurd = geofence.altitude_out_of_range(climb)
            if absurd is not None:
                self.rejected["command_range"] = self.rejected.get("command_range", 0) + 1
                return CommandResult(DENIED, absurd)
            fenced = geofence.altitude_violation(climb, float(self.params.get("GF_MAX_VER_DIST")))
            if fenced is not None:
                self.rejected["command_geofence"] = self.rejected.get("command_geofence", 0) + 1
                return CommandResult(DENIED, fenced)
            return cmd.takeoff(altitude)
        if command == M.MAV_CMD_NAV_LAND:
            return cmd.land()
        if command == M.MAV_CMD_NAV_LOITER_UNLIM:
            return cmd.set_mode(FlightMode.LOITER)
        if command in (M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                       M.MAV_CMD_GET_HOME_POSITION):
            msg_id = {M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                      M.MAV_CMD_GET_HOME_POSITION: M.MAVLINK_MSG_ID_HOME_POSITION}.get(
                          command, _whole(p[0]) if _whole(p[0]) is not None else -1)
            data = self.one_message(msg_id)
            if data is None:
                return CommandResult(UNSUPPORTED, f"Request message: {msg_id} not available")
            self.send_to(link, addr, data)
            return CommandResult(ACCEPTED)
        if command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval_us = _whole(p[0]), p[1]
            if msg_id not in STREAMABLE:
                return CommandResult(UNSUPPORTED, f"Message interval: {msg_id} not streamed")
            if interval_us == -1:
                link.set_period(msg_id, 0)
            elif interval_us == 0:
                link.set_period(msg_id, link.defaults.get(msg_id, 0))
            elif interval_us > 0 and math.isfinite(interval_us):
                link.set_period(msg_id, max(1, round(interval_us * self.attitude_hz / 1e6)))
            else:
                return CommandResult(DENIED, f"Message interval: {interval_us!r} us")
            return CommandResult(ACCEPTED)
        if command == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = _whole(p[0])
            if not 0 <= msg_id <= 0xFFFFFF:  # MAVLink 2 ids are 24-bit; MESSAGE_INTERVAL's 16
                return CommandResult(DENIED, f"Message interval: no message id {msg_id}")
            if msg_id > 0xFFFF:
                return CommandResult(UNSUPPORTED, f"Message interval: {msg_id} not streamed")
            period = link.periods.get(msg_id, 0)
            interval = -1 if period <= 0 else round(period * 1e6 / self.attitude_hz)
            self.send_to(link, addr, self.codec.encode_message_interval(msg_id, interval))
            return CommandResult(ACCEPTED)
        return CommandResult(UNSUPPORTED, f"Command {name} unsupported")

    def _takeoff_altitude(self, z: float, frame) -> float | None:
        """NAV_TAKEOFF's altitude above home: COMMAND_LONG's param7 is AMSL (NaN: unset);
        COMMAND_INT's z follows its frame."""
        if not math.isfinite(z):
            return None
        relative = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        if frame in relative:
            return float(z)
        return float(z) - self.home.alt_m

    def one_message(self, msg_id: int) -> bytes | None:
        """Message ``msg_id`` once, as MAV_CMD_REQUEST_MESSAGE gets it (None: not available)."""
        c = self.codec
        if msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            major, minor, patch = VERSION
            version = (major << 24 | minor << 16 | patch << 8
                       | M.FIRMWARE_VERSION_TYPE_DEV)
            return c.encode_autopilot_version(CAPABILITIES, version, 0x534D4300 + self.system_id)
        if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
            return None if self.commander.state is None else b""
        cmd = self.commander
        if msg_id == M.MAVLINK_MSG_ID_HOME_POSITION:
            return c.encode_home_position(self.home, cmd.home_m, round(cmd.now_s * 1e6))
        if msg_id in STREAMABLE and cmd.state is not None:
            stamp = round(cmd.now_s * 1e6)
            frames = self._encoder_of[msg_id](stamp // 1000, stamp, cmd.state,
                                              cmd.hold_setpoint(), None)
            return b"".join(frames) or None
        return None

    # --- parameters ----------------------------------------------------------------------------

    def _param_value(self, name: str) -> bytes:
        params = self.params
        spec = params.spec(name)
        return self.codec.encode_param_value(name, params_mod.to_wire(spec, params.get(name)),
                                             spec.mav_type, len(params), params.index(name))

    def _on_param_request_list(self, link, msg, addr) -> None:
        self.send_to(link, addr, b"".join(self._param_value(n) for n in self.params.names()))

    def _on_param_request_read(self, link, msg, addr) -> None:
        params = self.params
        if msg.param_index >= 0:
            if msg.param_index >= len(params):
                self._reject("param", f"Parameter index {msg.param_index} out of range",
                             "param index")
                return
            name = params.spec(msg.param_index).name
        else:
            name = Codec.param_id(msg)
            if name not in params.names():
                self._reject("param", f"Unknown parameter {name}", "param unknown")
                return
        self.send_to(link, addr, self._param_value(name))

    def _on_param_set(self, link, msg, addr) -> None:
        params = self.params
        name = Codec.param_id(msg)
        if name not in params.names():
            self._reject("param", f"Unknown parameter {name}", "param unknown")
            return
        spec = params.spec(name)
        if spec.kind == "int" and msg.param_type == M.MAV_PARAM_TYPE_REAL32:
            value = msg.param_value  # a client that casts (MAVProxy): take the number as sent
        else:
            value = params_mod.from_wire(spec, msg.param_value)
        result = params.set(name, value)
        self.broadcast(self._param_value(name))
        if not result.ok:
            self._reject("param", result.reason, f"param {name}")
        elif self.check_params is not None:
            for warning in self.check_params():
                self.statustext(M.MAV_SEVERITY_WARNING, warning)

    # --- missions (none), time ------------------------------------------------------------------

    def _on_mission_request_list(self, link, msg, addr) -> None:
        self.send_to(link, addr, self.codec.encode_mission_count(
            msg.get_srcSystem(), msg.get_srcComponent(), msg.mission_type, 0))

    def _on_mission_count(self, link, msg, addr) -> None:
        result = M.MAV_MISSION_ACCEPTED if msg.count == 0 else M.MAV_MISSION_UNSUPPORTED
        self.send_to(link, addr, self.codec.encode_mission_ack(
            msg.get_srcSystem(), msg.get_srcComponent(), result, msg.mission_type))
        if msg.count:
            self._reject("mission", "Missions are not supported")

    def _on_mission_clear_all(self, link, msg, addr) -> None:
        self.send_to(link, addr, self.codec.encode_mission_ack(
            msg.get_srcSystem(), msg.get_srcComponent(), M.MAV_MISSION_ACCEPTED,
            msg.mission_type))

    def _on_timesync(self, link, msg, addr) -> None:
        if msg.tc1 == 0:  # a request: answer with our (simulation) time
            self.send_to(link, addr, self.codec.encode_timesync(
                round(self.commander.now_s * 1e9), msg.ts1))

    # --- position targets -------------------------------------------------------------------------

    def _on_position_target(self, link, msg, addr) -> None:
        """A position target: refused (counted in ``rejected``, a rate-limited STATUSTEXT, no
        effect at all, not even on the offboard stream's liveness) when its frame is not
        supported, a field its type_mask uses is NaN or ±inf, it breaks the hard limits that
        hold with the fence off (``geofence.out_of_range``: 10 km from home, 100 m/s,
        100 m/s^2, a yaw of a thousand turns), or its position lies outside the geofence."""
        stamp_ms, setpoint, mask, frame = Codec.decode_position_target(msg)
        if frame not in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_LOCAL_NED):
            self._reject("frame", f"Position target frame {frame} unsupported: use "
                         "LOCAL_NED (1) or BODY_NED (8)")
            return
        bad = nonfinite_target_fields(msg, mask, setpoint)
        if bad:
            self._reject("target_nonfinite", "Position target refused: "
                         f"{', '.join(bad)} not finite (type_mask {mask:#06x} uses them)")
            return
        if frame == M.MAV_FRAME_BODY_NED:
            setpoint = self._body_ned_to_local(setpoint)
        absurd = geofence.out_of_range(self.commander.home_m, setpoint.position_m,
                                       setpoint.velocity_m_s, setpoint.acceleration_m_s2,
                                       setpoint.yaw_rad)
        if absurd is not None:
            self._reject("target_range", f"Position target refused: {absurd}")
            return
        fenced = geofence.violation(self.commander.home_m, setpoint.position_m,
                                    float(self.params.get("GF_MAX_HOR_DIST")),
                                    float(self.params.get("GF_MAX_VER_DIST")))
        if fenced is not None:
            self._reject("target_geofence", f"Position target refused: {fenced}")
            return
        self.commander.on_target(setpoint, stamp_ms, self.commander.now_s)
        if self.on_target is not None:
            self.on_target()

    def _body_ned_to_local(self, sp: PositionSetpoint) -> PositionSetpoint:
        """MAV_FRAME_BODY_NED as PX4 reads it: positions as in LOCAL_NED, velocity and
        acceleration in the vehicle's heading frame, rotated about z by its current yaw."""
        state = self.commander.state
        yaw = quat.to_euler_zyx(state.attitude)[2] if state is not None else 0.0
        c, s = math.cos(yaw), math.sin(yaw)

        def rotate(v):
            return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])
        return PositionSetpoint(sp.position_m, rotate(sp.velocity_m_s),
                                rotate(sp.acceleration_m_s2), sp.yaw_rad)


__all__ = ["GroundStationServer", "Link", "CAPABILITIES", "FAILED"]
