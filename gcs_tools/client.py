"""A ground-station client for one vehicle over one MAVLink 2 UDP link (PX4 semantics).

``Vehicle`` opens a MAVProxy-style connection (``open_link``: ``udpout:HOST:PORT`` sends first;
``udpin:HOST:PORT`` listens and answers whoever sends); without one, every ``gcs`` command calls
the autopilot's own ground-station port (``default_master``), so any number of them run side by
side and udp 14550 + instance stays free for QGroundControl or MAVProxy. It speaks as system
255, component MAV_COMP_ID_MISSIONPLANNER, sends a GCS HEARTBEAT at 1 Hz (which keeps it one
of the autopilot's peers, however long it only listens) and keeps the vehicle's latest
HEARTBEAT (mode, armed), LOCAL_POSITION_NED, POSITION_TARGET_LOCAL_NED, EXTENDED_SYS_STATE
(landed state) and HOME_POSITION; every STATUSTEXT is printed as it arrives ("vehicle: ...").
The vehicle's clock (``vehicle_time_ms``) is the ``time_boot_ms`` of the last message that
carries it (``CLOCK_MESSAGES``; HEARTBEAT does not), and ``clock_heard_at`` the wall time
(monotonic) at which it last changed: a vehicle still heard whose clock stands still has
stopped, or its telemetry is being lost.

Every wait has a timeout: nothing here sleeps for a fixed time. Commands are retransmitted
every ``RETRY_PERIOD_S`` until their COMMAND_ACK (COMMAND_LONG with ``confirmation`` + 1 each
time), and raise ``TimeoutError`` when none comes.

Parameters follow PX4: integer-typed values travel BYTEWISE in PARAM_VALUE.param_value (the
integer's little-endian bytes reinterpreted as the float32), REAL32 as a plain float.

Frames are built and parsed by ``autopilot.codec.Codec``; messages the codec has no helper for
are built here with the pymavlink ``MAVLink`` object it wraps and framed by ``Codec._pack``.
"""

from __future__ import annotations

import math
import re
import socket
import struct
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from autopilot import px4_modes
from autopilot.codec import Codec, parse_fast_selected
from autopilot.px4_modes import FlightMode
from autopilot.signing import SigningGate
from autopilot.udp import GCS_LOCAL_PORT_BASE, Address, UdpEndpoint, parse_address, wait_readable

GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = mavlink2.MAV_COMP_ID_MISSIONPLANNER
VEHICLE_COMPONENT_ID = mavlink2.MAV_COMP_ID_AUTOPILOT1
HEARTBEAT_PERIOD_S = 1.0
RETRY_PERIOD_S = 1.0
PARAM_QUIET_S = 0.5
POLL_SLICE_S = 0.1
FORCE_ARM_MAGIC = 21196
INT32_MAX = 2**31 - 1
PARAM_ID_LEN = 16
CLOCK_MESSAGES = {mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                  mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
                  mavlink2.MAVLINK_MSG_ID_ATTITUDE, mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                  mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME}
"""Messages whose ``time_boot_ms`` is the vehicle's clock (PX4's boot time; here simulation
time): the 50 Hz state, the 10 Hz attitude and position, the 1 Hz SYSTEM_TIME."""
TRACKED_MESSAGES = frozenset(CLOCK_MESSAGES | {
    mavlink2.MAVLINK_MSG_ID_HEARTBEAT, mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink2.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    mavlink2.MAVLINK_MSG_ID_HOME_POSITION, mavlink2.MAVLINK_MSG_ID_STATUSTEXT})
"""The messages ``Vehicle`` keeps track of (``_track``): the least a ``Vehicle.wanted`` holds."""

# Integer MAV_PARAM_TYPEs that fit the 4-byte union, with their struct format.
_INT_FORMATS = {mavlink2.MAV_PARAM_TYPE_UINT8: "<B", mavlink2.MAV_PARAM_TYPE_INT8: "<b",
                mavlink2.MAV_PARAM_TYPE_UINT16: "<H", mavlink2.MAV_PARAM_TYPE_INT16: "<h",
                mavlink2.MAV_PARAM_TYPE_UINT32: "<I", mavlink2.MAV_PARAM_TYPE_INT32: "<i"}


def enum_name(enum: str, value: int) -> str:
    """pymavlink's name of ``value`` in ``enum`` without the enum's prefix
    (``enum_name("MAV_RESULT", 2)`` -> ``"DENIED"``); unknown values as numbers."""
    entry = mavlink2.enums.get(enum, {}).get(value)
    if entry is None or entry.name.endswith("_ENUM_END"):
        return str(value)
    return entry.name.removeprefix(enum + "_")


def default_master(instance: int) -> str:
    """The link every ``gcs`` command opens without ``--master``: udpout to the autopilot's own
    ground-station port, 127.0.0.1:18570 + ``instance``.

    The autopilot answers every address that talks to it there (up to 16 at once, each
    forgotten after 10 s of silence; the client's 1 Hz GCS HEARTBEAT keeps even a command that
    only listens heard), so any number of ``gcs`` commands run side by side, and udp 14550 +
    instance, where the autopilot sends unasked, stays free for the one ground station that
    listens there (QGroundControl, MAVProxy), as PX4 SITL leaves it."""
    return f"udpout:127.0.0.1:{GCS_LOCAL_PORT_BASE + instance}"


MASTER_METAVAR = "udpout:HOST:PORT|udpin:HOST:PORT"
MASTER_HELP = ("the link: udpout:HOST:PORT calls the autopilot there (sends first), "
               "udpin:HOST:PORT listens and answers whoever sends. Default "
               f"{default_master(0)} + instance, the autopilot's own ground-station port, "
               "which answers every address that talks to it: any number of gcs commands run "
               "side by side, and udp 14550 + instance stays free for QGroundControl or MAVProxy")
INSTANCE_HELP = ("vehicle instance I (default 0): the default link is udpout:127.0.0.1:"
                 f"{GCS_LOCAL_PORT_BASE} + I")


def open_link(master: str) -> tuple[UdpEndpoint, Address | None]:
    """The socket of a MAVProxy-style connection string, and the peer to send to.

    ``udpout:HOST:PORT``: a socket on a free port (on loopback when HOST is), peer (HOST, PORT)
    with HOST resolved to its IPv4 address (what the vehicle's datagrams come from).
    ``udpin:HOST:PORT``: a socket bound to HOST:PORT, peer None (the caller learns it from the
    first datagram). ValueError for any other string; OSError when the bind or the name
    lookup fails."""
    kind, _, rest = master.partition(":")
    if kind not in ("udpin", "udpout") or not rest:
        raise ValueError(f"--master {master!r}: expected udpout:HOST:PORT or udpin:HOST:PORT")
    address = parse_address(rest)
    if kind == "udpin":
        return UdpEndpoint(address[0], address[1]), None
    address = (socket.gethostbyname(address[0]), address[1])
    local_host = "127.0.0.1" if address[0].startswith("127.") else "0.0.0.0"
    return UdpEndpoint(local_host, 0), address


# --- parameter values: PX4's bytewise encoding ---------------------------------------------------

def is_integer_type(param_type: int) -> bool:
    return param_type in _INT_FORMATS


def decode_param_value(raw: float, param_type: int) -> int | float:
    """PARAM_VALUE.param_value -> the parameter's value: integer types bytewise (PX4), REAL32
    (and anything else) as the float itself."""
    fmt = _INT_FORMATS.get(param_type)
    if fmt is None:
        return float(raw)
    data = struct.pack("<f", raw)
    return struct.unpack(fmt, data[:struct.calcsize(fmt)])[0]


def encode_param_value(value: int | float, param_type: int) -> float:
    """The float32 to put in PARAM_SET.param_value for ``value`` of ``param_type``.

    Integer types: ``value`` must be integral and in range (ValueError otherwise); its bytes,
    zero-padded to four, reinterpreted as a float32."""
    fmt = _INT_FORMATS.get(param_type)
    if fmt is None:
        return float(value)
    if isinstance(value, float):
        if not value.is_integer():
            raise ValueError(f"{value!r} is not an integer, and the parameter is "
                             f"{enum_name('MAV_PARAM_TYPE', param_type)}")
        value = int(value)
    try:
        data = struct.pack(fmt, value).ljust(4, b"\0")
    except struct.error:
        raise ValueError(f"{value} is out of range for "
                         f"{enum_name('MAV_PARAM_TYPE', param_type)}") from None
    return struct.unpack("<f", data)[0]


def float32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def format_param(value: int | float, param_type: int) -> str:
    """The shortest text of a value that reads back as the same float32 ("2.0", "0.1", "5")."""
    if is_integer_type(param_type):
        return str(int(value))
    if not math.isfinite(value):
        return repr(value)
    for digits in range(6, 10):
        text = f"{value:.{digits}g}"
        if float32(float(text)) == float32(value):
            return repr(float(text))
    return repr(value)


def check_param_name(name: str) -> bytes:
    """``name`` as the 16-byte char array's content (ValueError if too long or not ASCII)."""
    try:
        raw = name.encode("ascii")
    except UnicodeEncodeError:
        raise ValueError(f"parameter name {name!r} is not ASCII") from None
    if not raw or len(raw) > PARAM_ID_LEN:
        raise ValueError(f"parameter name {name!r}: 1 to {PARAM_ID_LEN} characters")
    return raw


# --- results ------------------------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class CommandAck:
    """A COMMAND_ACK: ``result`` (MAV_RESULT), ``result_name`` ("ACCEPTED", "DENIED", ...)."""

    command: int
    result: int
    progress: int
    result_param2: int

    @property
    def result_name(self) -> str:
        return enum_name("MAV_RESULT", self.result)

    @property
    def command_name(self) -> str:
        return enum_name("MAV_CMD", self.command)

    @property
    def accepted(self) -> bool:
        return self.result == mavlink2.MAV_RESULT_ACCEPTED


@dataclass(frozen=True, slots=True)
class Param:
    """One PARAM_VALUE, decoded: ``value`` int for integer types, float for REAL32."""

    name: str
    value: int | float
    param_type: int
    index: int
    count: int

    @property
    def type_name(self) -> str:
        return enum_name("MAV_PARAM_TYPE", self.param_type)

    @property
    def text(self) -> str:
        return format_param(self.value, self.param_type)


class ParamError(RuntimeError):
    """A parameter the vehicle did not answer for (unknown name) or refused to change."""


# --- the client ---------------------------------------------------------------------------------

class Vehicle:
    """One vehicle (component 1 of the first system heard) over one UDP link.

    master : ``udpout:HOST:PORT`` or ``udpin:HOST:PORT`` (``open_link``; ValueError otherwise)
    echo : stream STATUSTEXTs are printed to (None: not printed)
    signing_key : a MAVLink 2 signing key (``autopilot.signing.key_from_file``): everything
    sent is signed, and only the vehicle's correctly signed, fresh messages are taken
    (the others are counted in ``refused``). None: unsigned, as before.
    """

    def __init__(self, master: str, echo=sys.stdout, signing_key: bytes | None = None) -> None:
        self.endpoint, self.peer = open_link(master)
        # udpout hears only the address it calls, as a connected UDP socket does: a free port
        # is soon reused, and another vehicle that had a peer there keeps sending to it for
        # its PEER_TIMEOUT_S (its PARAM_VALUEs would pass for this vehicle's). None: udpin.
        self.called: Address | None = self.peer
        self.codec = Codec(GCS_SYSTEM_ID, GCS_COMPONENT_ID, signing_key=signing_key)
        self.signing = None if signing_key is None else SigningGate(signing_key)
        self.refused: dict[str, int] = {}
        self.strays = 0  # datagrams to a udpout link from anywhere but the address it calls
        self._mav = self.codec._mav  # for messages the codec has no helper for
        self.echo = echo
        self.system_id: int | None = None
        self.heartbeat_msg = None
        self.vehicle_time_ms: int | None = None
        self.clock_heard_at: float | None = None  # monotonic s when vehicle_time_ms last changed
        self.local_position = None      # (time_boot_ms, position_m NED, velocity_m_s NED)
        self.position_target = None     # (time_boot_ms, PositionSetpoint, type_mask, frame)
        self.landed_state: int | None = None
        self.home_position_m = None     # HOME_POSITION x, y, z (local NED), when sent
        self.statustexts: list[str] = []
        self._chunks: dict[int, list[str]] = {}
        self.last_heard = time.monotonic()
        self._next_heartbeat = 0.0
        self.tick_hooks: list[Callable[[], None]] = []
        self.listeners: list[Callable[[object], None]] = []
        # the message ids the caller reads from ``pump`` (None: all). With a set (it must hold
        # TRACKED_MESSAGES), a plain datagram's other frames are checked but not built: they
        # count as heard, and are neither tracked nor returned; with a listener (a command
        # waiting on its answer) or signing, every message is built as without it.
        self.wanted: frozenset[int] | None = None

    # --- link --------------------------------------------------------------------------------
    def close(self) -> None:
        self.endpoint.close()

    def __enter__(self) -> "Vehicle":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def send(self, data: bytes) -> None:
        if self.peer is not None:
            self.endpoint.send(data, self.peer)

    def pack(self, msg) -> bytes:
        return self.codec._pack_lean(msg)

    def send_heartbeat(self) -> None:
        self.send(self.codec.encode_heartbeat(type=mavlink2.MAV_TYPE_GCS,
                                              autopilot=mavlink2.MAV_AUTOPILOT_INVALID))

    def pump(self, timeout_s: float) -> list:
        """One slice of the link: the 1 Hz heartbeat, the tick hooks, then the vehicle's
        messages received within ``timeout_s`` (state tracked, STATUSTEXT printed)."""
        now = time.monotonic()
        if now >= self._next_heartbeat:
            self.send_heartbeat()
            self._next_heartbeat = now + HEARTBEAT_PERIOD_S
        for hook in self.tick_hooks:
            hook()
        timeout_s = min(timeout_s, self._next_heartbeat - now)
        out = []
        if not wait_readable([self.endpoint], timeout_s):
            return out
        got = self.endpoint.recv()
        while got is not None:
            data, addr = got
            if self.called is not None and addr != self.called:
                self.strays += 1
                got = self.endpoint.recv()
                continue
            items = None
            if self.wanted is not None and self.signing is None and not self.listeners:
                items = parse_fast_selected(data, self.wanted)  # None: not the plain case
            for msg in (self.codec.parse(data) if items is None else items):
                if type(msg) is tuple:  # a frame not wanted: only who sent it (see wanted)
                    if msg[1] == VEHICLE_COMPONENT_ID and (self.system_id is None
                                                           or msg[0] == self.system_id):
                        self.peer = addr
                        self.system_id = msg[0]
                        self.last_heard = time.monotonic()
                    continue
                if msg.get_srcComponent() != VEHICLE_COMPONENT_ID:
                    continue
                if self.signing is not None:
                    reason = self.signing.check(msg.get_msgbuf())
                    if reason is not None:
                        self.refused[reason] = self.refused.get(reason, 0) + 1
                        continue
                if self.system_id is not None and msg.get_srcSystem() != self.system_id:
                    continue
                self.peer = addr
                self.system_id = msg.get_srcSystem()
                self.last_heard = time.monotonic()
                self._track(msg)
                out.append(msg)
            got = self.endpoint.recv()
        return out

    def _track(self, msg) -> None:
        msg_id = msg.get_msgId()
        if msg_id in CLOCK_MESSAGES and msg.time_boot_ms != self.vehicle_time_ms:
            self.vehicle_time_ms = msg.time_boot_ms
            self.clock_heard_at = time.monotonic()
        if msg_id == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
            self.heartbeat_msg = msg
        elif msg_id == mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            self.local_position = Codec.decode_local_position_ned(msg)
        elif msg_id == mavlink2.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED:
            self.position_target = Codec.decode_position_target(msg)
        elif msg_id == mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            self.landed_state = msg.landed_state
        elif msg_id == mavlink2.MAVLINK_MSG_ID_HOME_POSITION:
            self.home_position_m = (float(msg.x), float(msg.y), float(msg.z))
        elif msg_id == mavlink2.MAVLINK_MSG_ID_STATUSTEXT:
            self._statustext(msg)
        for listener in self.listeners:
            listener(msg)

    def _statustext(self, msg) -> None:
        text = msg.text.split("\0", 1)[0]
        if msg.id:  # a chunked text: chunks of one id until one shorter than 50 characters
            parts = self._chunks.setdefault(msg.id, [])
            parts.append(text)
            if len(text) >= 50:
                return
            text = "".join(self._chunks.pop(msg.id))
        self.statustexts.append(text)
        if self.echo is not None:
            print(f"vehicle: {text}", file=self.echo, flush=True)

    def wait_until(self, predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
        """Pump the link until ``predicate()`` is true; TimeoutError naming ``what``."""
        deadline = time.monotonic() + timeout_s
        while not predicate():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError(f"{what} within {timeout_s:g} s")
            self.pump(min(POLL_SLICE_S, remaining))

    def linger(self, duration_s: float) -> None:
        """Keep the link serviced for ``duration_s`` (to catch a reason sent after an ack)."""
        end = time.monotonic() + duration_s
        while (remaining := end - time.monotonic()) > 0:
            self.pump(min(POLL_SLICE_S, remaining))

    # --- vehicle state -------------------------------------------------------------------------
    def wait_heartbeat(self, timeout_s: float) -> None:
        """Until the vehicle's HEARTBEAT has been heard (TimeoutError)."""
        self.wait_until(lambda: self.heartbeat_msg is not None, timeout_s,
                        "no vehicle heartbeat heard")

    def wait_vehicle(self, timeout_s: float) -> None:
        """Until a heartbeat and the vehicle's clock (telemetry stamp) have been seen."""
        self.wait_until(lambda: self.heartbeat_msg is not None and
                        self.vehicle_time_ms is not None, timeout_s, "no vehicle heard")

    @property
    def armed(self) -> bool:
        hb = self.heartbeat_msg
        return hb is not None and bool(hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def mode(self) -> tuple[int, int] | None:
        """(main_mode, sub_mode) of the last heartbeat (PX4's custom_mode), or None."""
        if self.heartbeat_msg is None:
            return None
        return px4_modes.decode_custom_mode(self.heartbeat_msg.custom_mode)

    @property
    def mode_name(self) -> str:
        mode = self.mode
        return "?" if mode is None else px4_modes.mode_name(*mode)

    @property
    def landed_state_name(self) -> str:
        if self.landed_state is None:
            return "?"
        return enum_name("MAV_LANDED_STATE", self.landed_state)

    # --- commands ------------------------------------------------------------------------------
    def _wait_ack(self, command: int, resend: Callable[[int], None], timeout_s: float
                  ) -> CommandAck:
        acks: list[CommandAck] = []

        def on_msg(msg) -> None:
            if msg.get_msgId() == mavlink2.MAVLINK_MSG_ID_COMMAND_ACK and \
                    msg.command == command and \
                    msg.target_system in (0, GCS_SYSTEM_ID):
                acks.append(CommandAck(msg.command, msg.result, msg.progress,
                                       msg.result_param2))

        self.listeners.append(on_msg)
        try:
            deadline = time.monotonic() + timeout_s
            attempt = 0
            next_send = 0.0
            in_progress = False
            while True:
                now = time.monotonic()
                while acks:
                    ack = acks.pop(0)
                    if ack.result != mavlink2.MAV_RESULT_IN_PROGRESS:
                        return ack
                    in_progress = True  # the vehicle is working on it: wait, do not resend
                if now >= deadline:
                    raise TimeoutError(f"no COMMAND_ACK for {enum_name('MAV_CMD', command)} "
                                       f"within {timeout_s:g} s")
                if now >= next_send and not in_progress:
                    resend(attempt)
                    attempt += 1
                    next_send = now + RETRY_PERIOD_S
                wait_s = min(POLL_SLICE_S, deadline - now)
                if not in_progress:
                    wait_s = min(wait_s, max(0.0, next_send - now))
                self.pump(wait_s)
        finally:
            self.listeners.remove(on_msg)

    def _target(self) -> int:
        if self.system_id is None:
            self.wait_heartbeat(RETRY_PERIOD_S * 5)
        return self.system_id

    def command_long(self, command: int, params: Sequence[float] = (), timeout_s: float = 5.0
                     ) -> CommandAck:
        """COMMAND_LONG to the vehicle (params padded with 0 to seven), resent every second
        with confirmation + 1; returns the final COMMAND_ACK, or raises TimeoutError."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        if len(p) != 7:
            raise ValueError("COMMAND_LONG takes at most seven parameters")
        target = self._target()

        def send(confirmation: int) -> None:
            self.send(self.pack(self._mav.command_long_encode(
                target, VEHICLE_COMPONENT_ID, command, min(confirmation, 255), *p)))

        return self._wait_ack(command, send, timeout_s)

    def command_int(self, command: int, frame: int, params: Sequence[float] = (),
                    x: int = 0, y: int = 0, z: float = 0.0, timeout_s: float = 5.0
                    ) -> CommandAck:
        """COMMAND_INT (params 1..4 padded with 0; x, y as int32, z float), resent every
        second; returns the final COMMAND_ACK, or raises TimeoutError."""
        p = [float(v) for v in params] + [0.0] * (4 - len(params))
        if len(p) != 4:
            raise ValueError("COMMAND_INT takes at most four parameters")
        target = self._target()
        msg = self._mav.command_int_encode(target, VEHICLE_COMPONENT_ID, frame, command, 0, 0,
                                           *p, int(x), int(y), float(z))

        def send(_attempt: int) -> None:
            self.send(self.pack(msg))

        return self._wait_ack(command, send, timeout_s)

    def set_message_interval(self, msg_id: int, rate_hz: float | None,
                             timeout_s: float = 5.0) -> CommandAck:
        """MAV_CMD_SET_MESSAGE_INTERVAL: the vehicle streams ``msg_id`` on this link at
        ``rate_hz`` (per simulated second; None: its default rate back). The rate is the
        link's, for every peer on it, as PX4's is per MAVLink instance."""
        if rate_hz is not None and not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ValueError(f"a message rate must be a positive number of Hz, not {rate_hz!r}")
        interval_us = 0.0 if rate_hz is None else 1e6 / rate_hz
        return self.command_long(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                                 (msg_id, interval_us), timeout_s=timeout_s)

    def set_mode(self, mode: FlightMode, timeout_s: float = 5.0) -> CommandAck:
        """MAV_CMD_DO_SET_MODE: param1 custom-mode flag, param2 PX4 main mode, param3 sub mode."""
        main, sub = mode.value
        return self.command_long(mavlink2.MAV_CMD_DO_SET_MODE,
                                 (mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub),
                                 timeout_s)

    def arm(self, force: bool = False, timeout_s: float = 5.0) -> CommandAck:
        return self.command_long(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
                                 (1, FORCE_ARM_MAGIC if force else 0), timeout_s)

    def disarm(self, force: bool = False, timeout_s: float = 5.0) -> CommandAck:
        return self.command_long(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
                                 (0, FORCE_ARM_MAGIC if force else 0), timeout_s)

    def takeoff(self, alt_m: float | None = None, timeout_s: float = 5.0) -> CommandAck:
        """MAV_CMD_NAV_TAKEOFF. No altitude: COMMAND_LONG, every parameter NaN (the vehicle
        climbs to MIS_TAKEOFF_ALT). An altitude (m above home): COMMAND_INT in
        MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, x = y = INT32_MAX (unset: here), z = alt_m."""
        nan = math.nan
        if alt_m is None:
            return self.command_long(mavlink2.MAV_CMD_NAV_TAKEOFF, (nan,) * 7, timeout_s)
        return self.command_int(mavlink2.MAV_CMD_NAV_TAKEOFF,
                                mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, (nan,) * 4,
                                INT32_MAX, INT32_MAX, float(alt_m), timeout_s)

    def land(self, timeout_s: float = 5.0) -> CommandAck:
        """MAV_CMD_NAV_LAND here: abort altitude and mode default, yaw and position NaN."""
        nan = math.nan
        return self.command_long(mavlink2.MAV_CMD_NAV_LAND, (0, 0, 0, nan, nan, nan, nan),
                                 timeout_s)

    # --- parameters ----------------------------------------------------------------------------
    def _param_listener(self, sink: Callable[[Param], None]) -> Callable[[object], None]:
        def on_msg(msg) -> None:
            if msg.get_msgId() == mavlink2.MAVLINK_MSG_ID_PARAM_VALUE:
                name = msg.param_id.split("\0", 1)[0]
                sink(Param(name, decode_param_value(msg.param_value, msg.param_type),
                           msg.param_type, msg.param_index, msg.param_count))
        return on_msg

    def _request_read(self, name: str | None = None, index: int = -1) -> None:
        raw = b"" if name is None else check_param_name(name)
        self.send(self.pack(self._mav.param_request_read_encode(
            self._target(), VEHICLE_COMPONENT_ID, raw, index)))

    def param_list(self, timeout_s: float = 30.0) -> list[Param]:
        """Every parameter, by index. PARAM_REQUEST_LIST, then, after PARAM_QUIET_S without a
        PARAM_VALUE, each missing index by PARAM_REQUEST_READ; TimeoutError if the set is still
        incomplete at ``timeout_s``."""
        got: dict[int, Param] = {}
        count: list[int] = []
        last_rx = [time.monotonic()]

        def sink(p: Param) -> None:
            last_rx[0] = time.monotonic()
            if p.count and not count:
                count.append(p.count)
            if 0 <= p.index < 0xFFFF:
                got[p.index] = p

        listener = self._param_listener(sink)
        self.listeners.append(listener)
        try:
            deadline = time.monotonic() + timeout_s
            target = self._target()
            request = self.pack(self._mav.param_request_list_encode(target,
                                                                    VEHICLE_COMPONENT_ID))
            self.send(request)
            while not (count and len(got) >= count[0]):
                now = time.monotonic()
                if now >= deadline:
                    have = f"{len(got)} of {count[0]}" if count else "none"
                    raise TimeoutError(f"parameter list incomplete ({have}) within "
                                       f"{timeout_s:g} s")
                if now - last_rx[0] >= PARAM_QUIET_S:
                    if not count:
                        self.send(request)  # nothing heard yet: ask again
                    else:
                        for index in range(count[0]):
                            if index not in got:
                                self._request_read(index=index)
                    last_rx[0] = now
                self.pump(min(POLL_SLICE_S, deadline - now))
            return [got[i] for i in sorted(got) if i < count[0]]
        finally:
            self.listeners.remove(listener)

    def _wait_param(self, name: str, send: Callable[[], None], timeout_s: float,
                    fail_on_statustext: bool = False) -> Param:
        """The first PARAM_VALUE of ``name`` after ``send()`` (resent every second). With
        ``fail_on_statustext`` a STATUSTEXT naming the parameter (PX4's answer to an unknown
        name) raises ParamError at once."""
        found: list[Param] = []
        complaint = len(self.statustexts)

        def sink(p: Param) -> None:
            if p.name == name:
                found.append(p)

        listener = self._param_listener(sink)
        self.listeners.append(listener)
        try:
            deadline = time.monotonic() + timeout_s
            next_send = 0.0
            while not found:
                now = time.monotonic()
                if fail_on_statustext:
                    for text in self.statustexts[complaint:]:
                        if re.search(rf"\b{re.escape(name)}\b", text):
                            raise ParamError(f"no PARAM_VALUE for {name}: the vehicle says "
                                             f"{text!r}")
                if now >= deadline:
                    raise TimeoutError(f"no PARAM_VALUE for {name} within {timeout_s:g} s")
                if now >= next_send:
                    send()
                    next_send = now + RETRY_PERIOD_S
                self.pump(min(POLL_SLICE_S, deadline - now, max(0.0, next_send - now)))
            return found[0]
        finally:
            self.listeners.remove(listener)

    def param_get(self, name: str, timeout_s: float = 5.0) -> Param:
        """PARAM_REQUEST_READ by name (resent every second); TimeoutError if no PARAM_VALUE,
        ParamError when a STATUSTEXT naming it comes instead (PX4's answer to an unknown
        name)."""
        check_param_name(name)
        try:
            return self._wait_param(name, lambda: self._request_read(name), timeout_s,
                                    fail_on_statustext=True)
        except TimeoutError as exc:
            raise TimeoutError(f"{exc} (unknown parameter?)") from None

    def param_set(self, name: str, value: int | float, param_type: int | None = None,
                  timeout_s: float = 5.0) -> tuple[Param, bool]:
        """PARAM_SET, then the PARAM_VALUE echo of ``name``: (echo, applied). ``applied`` is
        False when the echo carries another value (the vehicle refused the change). Without
        ``param_type`` the parameter is read first for its type."""
        raw_name = check_param_name(name)
        deadline = time.monotonic() + timeout_s
        if param_type is None:
            param_type = self.param_get(name, timeout_s).param_type
        raw = encode_param_value(value, param_type)
        target = self._target()
        msg = self._mav.param_set_encode(target, VEHICLE_COMPONENT_ID, raw_name, raw, param_type)
        echo = self._wait_param(name, lambda: self.send(self.pack(msg)),
                                max(0.0, deadline - time.monotonic()))
        wanted = decode_param_value(raw, param_type)
        if is_integer_type(param_type):
            applied = echo.value == wanted
        else:
            applied = float32(float(echo.value)) == float32(float(wanted))
        return echo, applied
