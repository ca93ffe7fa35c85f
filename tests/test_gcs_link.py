"""The ground-station protocol over real UDP sockets against a real pair (plant + autopilot).

Each test talks to ``pair.gcs_address`` as a ground station would: a plain UDP socket, frames
built with pymavlink's MAVLink object (system 255, component 190, as QGroundControl), replies
parsed with the autopilot's own ``Codec``. Every wait is bounded and polls the socket; the only
fixed windows are the bounded "no more replies" checks after the last expected one.
"""

from __future__ import annotations

import math
import struct
import time
from collections import deque
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from autopilot import px4_modes
from autopilot.codec import Codec
from autopilot.gcs_server import REJECT_TEXT_INTERVAL_S
from autopilot.px4_modes import FlightMode
from autopilot.udp import UdpEndpoint, wait_readable
from sitl.supervisor import Pair

ME_SYS, ME_COMP = 255, 190
VEHICLE_SYS = 1
WAIT_S = 10.0
QUIET_S = 0.5  # bounded window to catch a duplicate or misaddressed reply
NAN = float("nan")


class Gcs:
    """One ground station: a socket of its own, every message it hears kept in ``heard``.

    Once it has sent a HEARTBEAT it sends one a second (wall time) while it waits, as
    QGroundControl and MAVProxy do: the autopilot forgets a peer silent for PEER_TIMEOUT_S of
    wall time, which a loaded host stretching a long wait would otherwise reach."""

    def __init__(self, address, sys_id=ME_SYS, comp_id=ME_COMP) -> None:
        self.address = address
        self.ep = UdpEndpoint("127.0.0.1", 0)
        self.codec = Codec(sys_id, comp_id)
        self.mav = M.MAVLink(None, srcSystem=sys_id, srcComponent=comp_id)
        self.heard: list = []      # everything ever received
        self._pending: deque = deque()  # received, not yet consumed by a wait
        self._heartbeat_at: float | None = None  # wall time of the last HEARTBEAT sent

    def close(self) -> None:
        self.ep.close()

    # --- sending
    def send(self, msg) -> None:
        self.ep.send(bytes(msg.pack(self.mav)), self.address)

    def heartbeat(self) -> None:
        self._heartbeat_at = time.monotonic()
        self.send(self.mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                            M.MAV_STATE_ACTIVE))

    def command_long(self, command, *params, target_system=VEHICLE_SYS, target_component=1):
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.mav.command_long_encode(target_system, target_component, command, 0, *p))

    def command_int(self, command, p1=0.0, p2=0.0, p3=0.0, p4=0.0, x=0, y=0, z=0.0,
                    frame=M.MAV_FRAME_GLOBAL, target_system=VEHICLE_SYS, target_component=1):
        self.send(self.mav.command_int_encode(target_system, target_component, frame, command,
                                              0, 0, p1, p2, p3, p4, x, y, z))

    def set_mode(self, mode: FlightMode, **kw) -> None:
        main, sub = mode.value
        self.command_long(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub,
                          **kw)

    def target(self, x, y, z, frame=M.MAV_FRAME_LOCAL_NED, yaw=0.0) -> None:
        mask = 0b0000_1001_1111_1000  # position + yaw only (velocity, accel, yaw rate ignored)
        self.send(self.mav.set_position_target_local_ned_encode(
            0, VEHICLE_SYS, 1, frame, mask, x, y, z, NAN, NAN, NAN, NAN, NAN, NAN, yaw, NAN))

    def param_set(self, name: str, value: float, param_type=M.MAV_PARAM_TYPE_REAL32) -> None:
        self.send(self.mav.param_set_encode(VEHICLE_SYS, 1, name.encode(), value, param_type))

    # --- receiving
    def _drain(self, timeout_s: float) -> None:
        if self._heartbeat_at is not None and time.monotonic() - self._heartbeat_at >= 1.0:
            self.heartbeat()
        if wait_readable([self.ep], timeout_s):
            data = self.ep.recv()
            while data is not None:
                if data[1] != self.address:  # another pair's, to a stale peer on this port
                    data = self.ep.recv()
                    continue
                msgs = self.codec.parse(data[0])
                self.heard.extend(msgs)
                self._pending.extend(msgs)
                data = self.ep.recv()

    def poll(self, timeout_s: float) -> list:
        """The messages not yet consumed, waiting at most ``timeout_s`` when there are none
        (returns early after the first datagram)."""
        if not self._pending:
            self._drain(timeout_s)
        got = list(self._pending)
        self._pending.clear()
        return got

    def _next(self, deadline: float):
        """One unconsumed message, or None at the deadline."""
        while not self._pending:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            self._drain(min(0.1, remaining))
        return self._pending.popleft()

    def wait(self, pred, timeout_s=WAIT_S, what="a matching message"):
        """The first message from now on for which ``pred`` holds (earlier ones consumed)."""
        deadline = time.monotonic() + timeout_s
        while (msg := self._next(deadline)) is not None:
            if pred(msg):
                return msg
        raise AssertionError(f"no {what} within {timeout_s:g} s")

    def wait_type(self, type_name, pred=lambda m: True, timeout_s=WAIT_S):
        return self.wait(lambda m: m.get_type() == type_name and pred(m), timeout_s, type_name)

    def collect(self, seconds: float, pred=lambda m: True) -> list:
        """Every message for which ``pred`` holds over ``seconds`` of wall time (bounded)."""
        deadline = time.monotonic() + seconds
        out = []
        while (msg := self._next(deadline)) is not None:
            if pred(msg):
                out.append(msg)
        return out

    def collect_until(self, pred_done, timeout_s=WAIT_S) -> list:
        """Every message until ``pred_done`` holds for one (included; later ones kept)."""
        deadline = time.monotonic() + timeout_s
        out = []
        while (msg := self._next(deadline)) is not None:
            out.append(msg)
            if pred_done(msg):
                return out
        raise AssertionError(f"condition not met within {timeout_s:g} s")

    def ack(self, command, timeout_s=WAIT_S):
        return self.wait_type("COMMAND_ACK", lambda m: m.command == command, timeout_s)

    def heartbeat_msg(self, pred=lambda m: True, timeout_s=WAIT_S):
        return self.wait_type("HEARTBEAT", lambda m: m.get_srcSystem() == VEHICLE_SYS and pred(m),
                              timeout_s)

    def sim_time_ms(self, timeout_s=WAIT_S) -> int:
        return self.wait_type("LOCAL_POSITION_NED", timeout_s=timeout_s).time_boot_ms


def mode_of(hb) -> FlightMode | None:
    return px4_modes.flight_mode(*px4_modes.decode_custom_mode(hb.custom_mode))


def armed(hb) -> bool:
    return bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)


def start_pair(tmp_path, speed=2.0, scenario="ground_truth") -> Pair:
    return Pair(scenario, speed=speed, plant_port=0, gcs_port=0, gcs_remote="none", api_port=0,
                api_remote="none", data_dir=str(tmp_path), echo=False)


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    p = start_pair(tmp_path_factory.mktemp("gcs_link"))
    yield p
    p.stop()


@pytest.fixture
def gcs(pair):
    g = Gcs(pair.gcs_address)
    g.heartbeat()
    g.heartbeat_msg()
    yield g
    g.close()


# --- start-up ---------------------------------------------------------------------------------


def qgc_startup(g: Gcs, missions: bool) -> float:
    """What QGroundControl does on connect; returns the wall time it took."""
    t0 = time.monotonic()
    g.heartbeat()
    hb = g.heartbeat_msg(timeout_s=2.0)
    assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.custom_mode == FlightMode.POSCTL.custom_mode and not armed(hb)

    g.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    got = g.collect_until(lambda m: m.get_type() == "COMMAND_ACK", timeout_s=2.0)
    version = [m for m in got if m.get_type() == "AUTOPILOT_VERSION"]
    assert len(version) == 1, "AUTOPILOT_VERSION before the ACK"
    need = M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert version[0].capabilities & need == need
    assert got[-1].result == M.MAV_RESULT_ACCEPTED
    assert (got[-1].target_system, got[-1].target_component) == (ME_SYS, ME_COMP)

    g.send(g.mav.param_request_list_encode(VEHICLE_SYS, 1))
    values: dict[int, str] = {}
    count = None
    deadline = time.monotonic() + 2.0
    while count is None or len(values) < count:
        assert time.monotonic() < deadline, f"only {len(values)} of {count} PARAM_VALUEs"
        for m in g.poll(0.1):
            if m.get_type() == "PARAM_VALUE":
                count = m.param_count
                values[m.param_index] = m.param_id
    assert set(values) == set(range(count))
    for name in ("SMC_K1", "MIS_TAKEOFF_ALT", "SYS_AUTOSTART", "COM_OBL_RC_ACT", "MAV_SYS_ID"):
        assert name in values.values()

    if missions:
        for mission_type in (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_FENCE,
                             M.MAV_MISSION_TYPE_RALLY):
            g.send(g.mav.mission_request_list_encode(VEHICLE_SYS, 1, mission_type))
            m = g.wait_type("MISSION_COUNT", timeout_s=2.0)
            assert (m.count, m.mission_type) == (0, mission_type)
            assert (m.target_system, m.target_component) == (ME_SYS, ME_COMP)
    return time.monotonic() - t0


QGC_STARTUP_MAX_S = 0.5
"""The start-up is a handful of loopback round trips: 0.002-0.003 s alone (the README's
figure), 0.002-0.060 s beside three CPU hogs on 2 cores. Half the HEARTBEAT period: a start-up
that waited for a periodic message (the next 1 Hz HEARTBEAT instead of the greeting of a new
peer) or for a client's retry would take a second or more."""


def test_qgc_startup_heartbeat_version_and_params_at_once(pair):
    g = Gcs(pair.gcs_address)
    try:
        elapsed = qgc_startup(g, missions=False)
    finally:
        g.close()
    print(f"QGC-like start-up without missions: {elapsed:.3f} s wall")
    assert elapsed < QGC_STARTUP_MAX_S


def test_qgc_startup_with_mission_lists_at_once(pair):
    g = Gcs(pair.gcs_address)
    try:
        elapsed = qgc_startup(g, missions=True)
    finally:
        g.close()
    print(f"QGC-like start-up: {elapsed:.3f} s wall")
    assert elapsed < QGC_STARTUP_MAX_S


# --- commands and their ACKs ------------------------------------------------------------------


def test_every_command_gets_exactly_one_ack_addressed_to_its_sender(gcs):
    g = gcs
    sent = []   # (command, expected result or None for "any")

    def long(command, *p, expect):
        g.command_long(command, *p)
        sent.append((command, expect))

    def cint(command, *p, expect, **kw):
        g.command_int(command, *p, **kw)
        sent.append((command, expect))

    offboard_main = FlightMode.OFFBOARD.value[0]
    long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
         expect=M.MAV_RESULT_ACCEPTED)
    long(31999, expect=M.MAV_RESULT_UNSUPPORTED)                              # unknown command
    long(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4_modes.MAIN_AUTO,
         px4_modes.SUB_AUTO_MISSION, expect=M.MAV_RESULT_UNSUPPORTED)          # AUTO.MISSION
    long(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, offboard_main,
         expect=M.MAV_RESULT_DENIED)                                           # no stream
    long(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN,
         expect=M.MAV_RESULT_DENIED)                                           # disarmed
    long(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, expect=M.MAV_RESULT_ACCEPTED)   # disarm: already
    long(M.MAV_CMD_COMPONENT_ARM_DISARM, 2.0, expect=M.MAV_RESULT_DENIED)     # bad param1
    long(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, expect=M.MAV_RESULT_ACCEPTED)
    long(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4_modes.MAIN_POSCTL,
         expect=M.MAV_RESULT_ACCEPTED)
    cint(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
         expect=M.MAV_RESULT_ACCEPTED)
    cint(31998, expect=M.MAV_RESULT_UNSUPPORTED)
    cint(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, offboard_main,
         expect=M.MAV_RESULT_DENIED)
    cint(M.MAV_CMD_NAV_TAKEOFF, z=5.0, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
         expect=M.MAV_RESULT_DENIED)
    cint(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4_modes.MAIN_POSCTL,
         expect=M.MAV_RESULT_ACCEPTED)
    n = len(sent)
    acks = []
    deadline = time.monotonic() + WAIT_S
    while len(acks) < n and time.monotonic() < deadline:
        acks.extend(m for m in g.poll(0.1) if m.get_type() == "COMMAND_ACK")
    acks.extend(g.collect(QUIET_S, lambda m: m.get_type() == "COMMAND_ACK"))
    assert [(a.command, a.result) for a in acks] == sent
    assert all((a.target_system, a.target_component) == (ME_SYS, ME_COMP) for a in acks)
    texts = [m.text for m in g.heard if m.get_type() == "STATUSTEXT"]
    assert any("31999" in t and "unsupported" in t.lower() for t in texts), texts
    assert any("AUTO.MISSION" in t for t in texts), texts
    # OFFBOARD denied twice within the second (COMMAND_LONG, then COMMAND_INT): the reason is
    # said once, its STATUSTEXT rationed (at most one per reason a second); both are ACKed
    assert sum("offboard" in t.lower() for t in texts) >= 1, texts


def test_a_command_for_another_system_gets_no_ack_and_changes_nothing(gcs):
    g = gcs
    for target_system, target_component in ((7, 1), (VEHICLE_SYS, 42)):
        g.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 21196,
                       target_system=target_system, target_component=target_component)
        g.set_mode(FlightMode.LOITER, target_system=target_system,
                   target_component=target_component)
    g.command_int(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 21196, target_system=7)
    try:
        got = g.collect(QUIET_S + 0.5)
        assert not [m for m in got if m.get_type() == "COMMAND_ACK"]
        hb = g.heartbeat_msg(timeout_s=3.0)  # at least one full heartbeat period later
        assert not armed(hb) and mode_of(hb) is FlightMode.POSCTL
    finally:
        g.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196)  # undo, should it have armed
        g.ack(M.MAV_CMD_COMPONENT_ARM_DISARM)
        g.set_mode(FlightMode.POSCTL)
        g.ack(M.MAV_CMD_DO_SET_MODE)


def test_two_ground_stations_both_hear_the_vehicle_and_acks_go_to_the_sender(pair):
    a, b = Gcs(pair.gcs_address), Gcs(pair.gcs_address, sys_id=254, comp_id=191)
    try:
        a.heartbeat()
        b.heartbeat()
        for g in (a, b):
            g.heartbeat_msg()
            g.wait_type("LOCAL_POSITION_NED")
            g.wait_type("ATTITUDE_QUATERNION")
            # a second heartbeat: the 1 Hz broadcast, not only the one a new peer gets
            g.heartbeat_msg()
        a.command_long(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE)
        ack = a.ack(M.MAV_CMD_GET_MESSAGE_INTERVAL)
        assert (ack.target_system, ack.target_component) == (ME_SYS, ME_COMP)
        b.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        ack = b.ack(M.MAV_CMD_REQUEST_MESSAGE)
        assert (ack.target_system, ack.target_component) == (254, 191)
        extra_a = a.collect(QUIET_S, lambda m: m.get_type() in ("COMMAND_ACK",
                                                                "AUTOPILOT_VERSION"))
        extra_b = b.collect(0.05, lambda m: m.get_type() in ("COMMAND_ACK", "MESSAGE_INTERVAL"))
        assert extra_a == [] and extra_b == []
        assert not [m for m in b.heard if m.get_type() == "MESSAGE_INTERVAL"]
        assert not [m for m in a.heard if m.get_type() == "AUTOPILOT_VERSION"]
    finally:
        a.close()
        b.close()


def test_the_offboard_api_link_answers_and_keeps_rates_of_its_own(pair, gcs):
    api = Gcs(pair.api_address, sys_id=245, comp_id=190)
    try:
        api.heartbeat()
        hb = api.heartbeat_msg()
        assert hb.autopilot == M.MAV_AUTOPILOT_PX4
        api.wait_type("LOCAL_POSITION_NED")
        api.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        ack = api.ack(M.MAV_CMD_REQUEST_MESSAGE)
        assert ack.result == M.MAV_RESULT_ACCEPTED and ack.target_system == 245
        assert set_interval(api, M.MAVLINK_MSG_ID_ATTITUDE, 20_000) == M.MAV_RESULT_ACCEPTED
        try:
            assert get_interval(api, M.MAVLINK_MSG_ID_ATTITUDE) == 20_000
            assert get_interval(gcs, M.MAVLINK_MSG_ID_ATTITUDE) == 100_000  # per link
            assert not [m for m in gcs.collect(QUIET_S) if m.get_type() == "COMMAND_ACK"]
        finally:
            set_interval(api, M.MAVLINK_MSG_ID_ATTITUDE, 0)
    finally:
        api.close()


def test_a_new_ground_station_is_heard_after_sixteen_others_came_and_went(tmp_path):
    p = start_pair(tmp_path)
    try:
        for _ in range(16):
            old = Gcs(p.gcs_address)
            old.heartbeat()
            old.heartbeat_msg()
            old.close()
        g = Gcs(p.gcs_address)
        try:
            g.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            assert g.ack(M.MAV_CMD_REQUEST_MESSAGE).result == M.MAV_RESULT_ACCEPTED
            g.heartbeat_msg(timeout_s=3.0)
            g.wait_type("LOCAL_POSITION_NED", timeout_s=3.0)
        finally:
            g.close()
    finally:
        p.stop()


README_PEER_FORGOTTEN_S = 10.0   # "an address silent for 10 s is forgotten"


class FakeClock:
    """Stands in for the ``time`` module inside ``autopilot.gcs_server`` (its wall clock)."""

    def __init__(self, now: float) -> None:
        self.now = now

    def monotonic(self) -> float:
        return self.now


class _Captured:
    """Stands in for an endpoint: keeps every datagram sent."""

    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def send(self, data: bytes, peer) -> bool:
        self.sent.append(bytes(data))
        return True


def _logged_types(path) -> list[str]:
    """The message types of a .tlog's records, in order (each record: 8-byte stamp, frame)."""
    data, types, i = path.read_bytes(), [], 0
    while i < len(data):
        frame_len = 10 + data[i + 9] + 2  # MAVLink 2, unsigned: header, payload, CRC
        msgs = Codec(255, 190).parse(data[i + 8:i + 8 + frame_len])
        assert len(msgs) == 1, "one whole frame a record"
        types.append(msgs[0].get_type())
        i += 8 + frame_len
    return types


def test_telemetry_goes_only_where_it_is_sent_or_logged(tmp_path):
    """A link without a peer encodes no telemetry (no one to send it to), except the first
    link's when there is a log (the telemetry log is that link's stream); a link with a peer
    gets its streams, and with the log the first link's are logged whether it has a peer or
    not. Nothing encoded for no one: the sequence numbers go on where they were."""
    from autopilot.codec import PX4_SITL_HOME
    from autopilot.commander import Commander
    from autopilot.control.types import PositionSetpoint, VehicleState
    from autopilot.gcs_server import GroundStationServer, Link
    from autopilot.params import Parameters, build_table
    from autopilot.tlog import TlogWriter
    from sitl_plant.scenario import load_scenario
    c = load_scenario("ground").controller
    state = VehicleState(position_m=(1.0, 2.0, -3.0))
    for logged in (False, True):
        log = TlogWriter(tmp_path / "flight.tlog") if logged else None
        params = Parameters(build_table(c, VEHICLE_SYS))
        commander = Commander(params, c.mass_kg * c.gravity_m_s2)
        codec = Codec(VEHICLE_SYS, 1)
        gcs_ep, api_ep = _Captured(), _Captured()
        links = [Link("gcs", gcs_ep, []), Link("api", api_ep, [])]
        server = GroundStationServer(codec, commander, params, links, c.attitude_hz, 50.0,
                                     PX4_SITL_HOME, log)
        every = c.attitude_hz // 50
        server.on_step(every, every * 2000, state, PositionSetpoint())
        assert gcs_ep.sent == [] and api_ep.sent == []
        first = log.frames_written if logged else 0
        assert (codec._mav.seq > 0) == logged and (first > 0) == logged
        seq = codec._mav.seq
        links[1].peers.append(("127.0.0.1", 14540))  # a peer on the API link only
        server.on_step(2 * every, 2 * every * 2000, state, PositionSetpoint())
        assert gcs_ep.sent == [] and len(api_ep.sent) == 1
        kinds = {m.get_type() for m in Codec(255, 190).parse(api_ep.sent[0])}
        assert "LOCAL_POSITION_NED" in kinds and "ACTUATOR_OUTPUT_STATUS" not in kinds
        assert codec._mav.seq != seq
        if logged:  # the ground-station link's streams, both steps, one record a frame
            log.close()
            types = _logged_types(tmp_path / "flight.tlog")
            assert len(types) == log.frames_written == 2 * first
            assert types[:first] == types[first:]
            assert {"LOCAL_POSITION_NED", "ACTUATOR_OUTPUT_STATUS"} <= set(types)


def test_a_ground_station_silent_for_10_s_is_forgotten_and_the_remote_never(monkeypatch):
    """The ground-station server on real loopback sockets, its wall clock replaced (ten real
    seconds would be spent waiting): a station that talked is sent the once-a-second HEARTBEAT
    until it has been silent for 10 s, then no more; the configured remote gets it always; a
    station that talks again is a peer again. (In-process: the process's loop is not used.)"""
    from autopilot import gcs_server
    from autopilot.codec import PX4_SITL_HOME
    from autopilot.commander import Commander
    from autopilot.gcs_server import GroundStationServer, Link
    from autopilot.params import Parameters, build_table
    from sitl_plant.scenario import load_scenario
    clock = FakeClock(1000.0)
    monkeypatch.setattr(gcs_server, "time", clock)
    c = load_scenario("ground").controller
    params = Parameters(build_table(c, VEHICLE_SYS))
    commander = Commander(params, c.mass_kg * c.gravity_m_s2)
    vehicle, remote = UdpEndpoint(), UdpEndpoint()
    station = Gcs(vehicle.address)
    link = Link("gcs", vehicle, [remote.address])
    server = GroundStationServer(Codec(VEHICLE_SYS, 1), commander, params, [link], c.attitude_hz,
                                 50.0, PX4_SITL_HOME)
    remote_codec = Codec(ME_SYS, ME_COMP)

    def hears_heartbeat(g: Gcs) -> bool:
        return any(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == VEHICLE_SYS
                   for m in g.collect(0.2))

    def remote_hears_heartbeat() -> bool:
        wait_readable([remote], 0.2)
        got = []
        while (d := remote.recv()) is not None:
            got += remote_codec.parse(d[0])
        return any(m.get_type() == "HEARTBEAT" for m in got)

    def deliver() -> None:
        """What the station sent, handed to the server as the process does."""
        assert wait_readable([vehicle], 2.0)
        while (d := vehicle.recv()) is not None:
            for m in server.codec.parse(d[0]):
                server.handle(link, m, d[1])
    try:
        station.heartbeat()
        deliver()
        assert station.ep.address in link.peers
        station.collect(0.2)                       # the greeting of a new peer
        for silent_s in (1.0, 5.0, README_PEER_FORGOTTEN_S - 0.1):
            clock.now = 1000.0 + silent_s
            server.heartbeat()
            assert hears_heartbeat(station), silent_s
            assert remote_hears_heartbeat()
        clock.now = 1000.0 + README_PEER_FORGOTTEN_S + 0.1
        server.heartbeat()
        assert station.ep.address not in link.peers
        assert not hears_heartbeat(station)
        assert remote_hears_heartbeat()             # the configured remote is never forgotten
        clock.now += 3600.0
        server.heartbeat()
        assert remote_hears_heartbeat() and link.peers == [remote.address]
        station.heartbeat()                         # it talks again: a peer again
        deliver()
        server.heartbeat()
        assert hears_heartbeat(station)
    finally:
        station.close()
        vehicle.close()
        remote.close()


# --- message intervals, timesync --------------------------------------------------------------


def stamp_ms(m) -> float:
    """A telemetry message's simulation time in ms: time_boot_ms, or time_usec / 1000 (the
    motor outputs' stamp)."""
    return m.time_boot_ms if hasattr(m, "time_boot_ms") else m.time_usec / 1000.0


def rate_hz(msgs) -> float:
    """Messages per second of simulation time (their stamps)."""
    stamps = sorted(stamp_ms(m) for m in msgs)
    assert len(stamps) >= 3, stamps
    return (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1000.0)


def sim_window(g: Gcs, type_name: str, sim_s: float, timeout_s=WAIT_S) -> list:
    """Messages of ``type_name`` over ``sim_s`` of simulation time (LOCAL_POSITION_NED's clock),
    starting after the next LOCAL_POSITION_NED."""
    start = g.sim_time_ms()
    out = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for m in g.poll(0.1):
            if m.get_type() == type_name and stamp_ms(m) > start:
                out.append(m)
            if m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms >= start + sim_s * 1000:
                return [x for x in out if stamp_ms(x) <= start + sim_s * 1000]
    raise AssertionError(f"{sim_s} s of simulation time did not pass within {timeout_s} s")


def get_interval(g: Gcs, msg_id: int) -> int:
    g.command_long(M.MAV_CMD_GET_MESSAGE_INTERVAL, msg_id)
    got = g.collect_until(lambda m: m.get_type() == "COMMAND_ACK"
                          and m.command == M.MAV_CMD_GET_MESSAGE_INTERVAL)
    assert got[-1].result == M.MAV_RESULT_ACCEPTED
    reply = [m for m in got if m.get_type() == "MESSAGE_INTERVAL" and m.message_id == msg_id]
    assert len(reply) == 1
    return reply[0].interval_us


def set_interval(g: Gcs, msg_id: int, interval_us: float) -> int:
    g.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)
    return g.ack(M.MAV_CMD_SET_MESSAGE_INTERVAL).result


def test_set_message_interval_changes_the_rate_in_simulation_time(gcs):
    g = gcs
    att = M.MAVLINK_MSG_ID_ATTITUDE
    assert get_interval(g, att) == 100_000               # 10 Hz by default
    assert rate_hz(sim_window(g, "ATTITUDE", 1.0)) == pytest.approx(10.0, rel=0.15)
    try:
        assert set_interval(g, att, 20_000) == M.MAV_RESULT_ACCEPTED
        assert get_interval(g, att) == 20_000
        assert rate_hz(sim_window(g, "ATTITUDE", 1.0)) == pytest.approx(50.0, rel=0.1)
        assert set_interval(g, att, -1) == M.MAV_RESULT_ACCEPTED
        assert get_interval(g, att) == -1
        assert sim_window(g, "ATTITUDE", 1.0) == []
        assert set_interval(g, M.MAVLINK_MSG_ID_HIL_GPS, 20_000) == M.MAV_RESULT_UNSUPPORTED
        assert get_interval(g, M.MAVLINK_MSG_ID_HIL_GPS) == -1
    finally:
        assert set_interval(g, att, 0) == M.MAV_RESULT_ACCEPTED   # 0: back to the default
    assert get_interval(g, att) == 100_000


def test_timesync_answers_with_simulation_time(gcs):
    g = gcs
    ts1 = 123_456_789_000
    before_ms = g.sim_time_ms()
    g.send(g.mav.timesync_encode(0, ts1))
    reply = g.wait_type("TIMESYNC", lambda m: m.ts1 == ts1, timeout_s=3.0)
    after_ms = g.sim_time_ms()
    assert reply.tc1 != 0
    assert before_ms - 50 <= reply.tc1 / 1e6 <= after_ms + 50


# --- motor outputs: SERVO_OUTPUT_RAW, ACTUATOR_OUTPUT_STATUS -----------------------------------

SERVO = M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW
ACTUATOR = M.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS


def servo_raw(m) -> list[int]:
    return [getattr(m, f"servo{i}_raw") for i in range(1, 17)]


def test_motor_outputs_stream_at_px4_sitl_rates_and_hold_the_disarmed_value(pair, gcs):
    """PX4 SITL's rates: SERVO_OUTPUT_RAW 50 Hz on the ground-station link (px4-rc.mavlink),
    10 Hz on the offboard-API link (PX4's onboard mode); ACTUATOR_OUTPUT_STATUS 50 Hz on the
    ground-station link (for `gcs report`), off on the API link until asked for. Disarmed,
    every rotor output holds 900 us and the unused channels 0."""
    g = gcs
    assert get_interval(g, SERVO) == 20_000 and get_interval(g, ACTUATOR) == 20_000
    servos = sim_window(g, "SERVO_OUTPUT_RAW", 1.0)
    actuators = sim_window(g, "ACTUATOR_OUTPUT_STATUS", 1.0)
    assert rate_hz(servos) == pytest.approx(50.0, rel=0.1)
    assert rate_hz(actuators) == pytest.approx(50.0, rel=0.1)
    for m in servos:
        assert m.port == 0 and servo_raw(m) == [900] * 4 + [0] * 12
    for m in actuators:
        assert m.active == 4 and list(m.actuator) == [900.0] * 4 + [0.0] * 28
    api = Gcs(pair.api_address, sys_id=245, comp_id=190)
    try:
        api.heartbeat()
        api.heartbeat_msg()
        assert get_interval(api, SERVO) == 100_000 and get_interval(api, ACTUATOR) == -1
        assert rate_hz(sim_window(api, "SERVO_OUTPUT_RAW", 1.0)) == pytest.approx(10.0, rel=0.15)
        assert sim_window(api, "ACTUATOR_OUTPUT_STATUS", 0.5) == []
    finally:
        api.close()


def test_the_setpoint_streams_at_50_hz_to_the_ground_station_and_at_px4s_onboard_10_hz_to_the_api(
        pair, gcs):
    """POSITION_TARGET_LOCAL_NED: the fast group's 50 Hz on the ground-station link (PX4 SITL's
    px4-rc.mavlink), PX4's onboard-mode 10 Hz on the offboard-API link (mavlink_main.cpp)."""
    target = M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED
    assert get_interval(gcs, target) == 20_000
    assert rate_hz(sim_window(gcs, "POSITION_TARGET_LOCAL_NED", 1.0)) == pytest.approx(
        50.0, rel=0.1)
    api = Gcs(pair.api_address, sys_id=245, comp_id=190)
    try:
        api.heartbeat()
        api.heartbeat_msg()
        assert get_interval(api, target) == 100_000
        assert rate_hz(sim_window(api, "POSITION_TARGET_LOCAL_NED", 1.0)) == pytest.approx(
            10.0, rel=0.15)
        assert rate_hz(sim_window(api, "LOCAL_POSITION_NED", 1.0)) == pytest.approx(
            50.0, rel=0.1)
    finally:
        api.close()


def test_motor_outputs_are_set_and_requested_as_the_other_streams(gcs):
    g = gcs
    try:
        assert set_interval(g, ACTUATOR, 100_000) == M.MAV_RESULT_ACCEPTED
        assert get_interval(g, ACTUATOR) == 100_000
        assert rate_hz(sim_window(g, "ACTUATOR_OUTPUT_STATUS", 1.0)) == pytest.approx(10.0,
                                                                                     rel=0.15)
        assert set_interval(g, SERVO, -1) == M.MAV_RESULT_ACCEPTED
        assert sim_window(g, "SERVO_OUTPUT_RAW", 0.5) == []
        g.command_long(M.MAV_CMD_REQUEST_MESSAGE, SERVO)  # one copy, before its ACK
        got = g.collect_until(lambda m: m.get_type() == "COMMAND_ACK"
                              and m.command == M.MAV_CMD_REQUEST_MESSAGE)
        assert got[-1].result == M.MAV_RESULT_ACCEPTED
        copies = [m for m in got if m.get_type() == "SERVO_OUTPUT_RAW"]
        assert len(copies) == 1 and servo_raw(copies[0])[:4] == [900] * 4
    finally:
        assert set_interval(g, ACTUATOR, 0) == M.MAV_RESULT_ACCEPTED
        assert set_interval(g, SERVO, 0) == M.MAV_RESULT_ACCEPTED
    assert get_interval(g, ACTUATOR) == 20_000 and get_interval(g, SERVO) == 20_000


def _answer(plant: UdpEndpoint, codec: Codec, stamp: int, deadline: float):
    """(controls, armed) of the autopilot's HIL_ACTUATOR_CONTROLS for ``stamp``."""
    while time.monotonic() < deadline:
        if not wait_readable([plant], min(0.2, max(0.0, deadline - time.monotonic()))):
            return None
        while (got := plant.recv()) is not None:
            for msg in codec.parse(got[0]):
                if msg.get_type() == "HIL_ACTUATOR_CONTROLS" and msg.time_usec == stamp:
                    _, controls, is_armed = Codec.decode_actuators(msg)
                    return controls[:4], is_armed
    return None


def test_motor_outputs_are_the_rotor_commands_sent_to_the_plant(tmp_path):
    """A socket in the test plays the plant for the real autopilot (the seed's scenario: armed
    in OFFBOARD, holding its first position): the vehicle level and at rest there, a hover.
    Every ACTUATOR_OUTPUT_STATUS is 1000 + 1000 x the HIL_ACTUATOR_CONTROLS of its stamp (us),
    every SERVO_OUTPUT_RAW that rounded, and all four rotors are at hover thrust / thrust_max."""
    from autopilot import quaternion as quat
    from autopilot.control.types import VehicleState
    from sitl_plant.scenario import load_scenario
    from sitl.supervisor import ENDPOINT, Child, python_module

    scenario = load_scenario("seed")
    c = scenario.controller
    hover = c.mass_kg * c.gravity_m_s2 / (4 * scenario.vehicle.thrust_max_N)
    plant, codec = UdpEndpoint("127.0.0.1", 0), Codec(1, 1)
    ap = Child("autopilot", python_module(
        "autopilot", "--scenario", "seed", "--sim", f"127.0.0.1:{plant.address[1]}",
        "--gcs-port", "0", "--api-port", "0", "--gcs-remote", "none", "--api-remote", "none",
        "--data-dir", str(tmp_path), "--no-log"), echo=False)
    g = None
    try:
        m = ap.wait_for_line(r"offboard-API link " + ENDPOINT + r"; ground-station link "
                             + ENDPOINT)
        g = Gcs((m.group(3), int(m.group(4))))
        g.heartbeat()
        g.heartbeat_msg()
        deadline = time.monotonic() + WAIT_S
        got = None
        while got is None:  # the autopilot greets the plant with HEARTBEATs
            assert time.monotonic() < deadline, "no greeting on the simulator link"
            if wait_readable([plant], 0.2):
                got = plant.recv()
        autopilot_addr = got[1]
        at_rest = VehicleState((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), quat.IDENTITY, (0.0, 0.0, 0.0))
        sent = {}
        for k in range(301):  # 0.6 s of simulation time: 31 telemetry ticks at 50 Hz
            stamp = 2000 * k
            state = (codec.encode_odometry(stamp, at_rest)
                     + codec.encode_hil_sensor(stamp, (0.0, 0.0, -c.gravity_m_s2), (0, 0, 0)))
            answer = None
            for _ in range(10):  # resent after 0.2 s of silence, as the plant would
                plant.send(state, autopilot_addr)
                answer = _answer(plant, codec, stamp, time.monotonic() + 0.2)
                if answer is not None:
                    break
            assert answer is not None, f"no answer to the state at {stamp} us"
            sent[stamp] = answer
            g.poll(0.0)
            if k % 50 == 0:  # a ground station silent for 10 s (a loaded host) is forgotten
                g.heartbeat()
        deadline = time.monotonic() + WAIT_S  # the last step's telemetry (maybe heard already)
        while not any(m.get_type() == "SERVO_OUTPUT_RAW" and m.time_usec == 600_000
                      for m in g.heard):
            assert time.monotonic() < deadline, "no SERVO_OUTPUT_RAW of the last step"
            g.poll(0.1)
    finally:
        if g is not None:
            g.close()
        ap.stop()
        plant.close()
    servos = [m for m in g.heard if m.get_type() == "SERVO_OUTPUT_RAW" and m.time_usec in sent]
    actuators = [m for m in g.heard
                 if m.get_type() == "ACTUATOR_OUTPUT_STATUS" and m.time_usec in sent]
    assert len(servos) >= 25 and len(actuators) >= 25
    for m in actuators:
        controls, is_armed = sent[m.time_usec]
        assert is_armed and m.active == 4
        assert list(m.actuator[:4]) == pytest.approx([1000.0 + 1000.0 * u for u in controls],
                                                     abs=1e-3)
        assert list(m.actuator[:4]) == pytest.approx([1000.0 + 1000.0 * hover] * 4, abs=1.0)
    for m in servos:
        controls, _ = sent[m.time_usec]
        raw = servo_raw(m)
        assert raw[4:] == [0] * 12
        assert all(abs(r - (1000.0 + 1000.0 * u)) <= 0.5 + 1e-3 for r, u in zip(raw, controls))
        assert all(abs(r - (1000.0 + 1000.0 * hover)) <= 1.0 for r in raw[:4])


# --- parameters -------------------------------------------------------------------------------


def param_value(g: Gcs, name: str, timeout_s=WAIT_S):
    return g.wait_type("PARAM_VALUE", lambda m: m.param_id == name, timeout_s)


def int_wire(value: int) -> float:
    return struct.unpack("<f", struct.pack("<i", value))[0]


def wire_int(value: float) -> int:
    return struct.unpack("<i", struct.pack("<f", value))[0]


def test_params_set_refuse_bytewise_int_and_persist_across_a_restart(tmp_path):
    p = start_pair(tmp_path)
    try:
        g = Gcs(p.gcs_address)
        g.heartbeat()
        g.heartbeat_msg()
        g.param_set("SMC_K1", 3.0)
        m = param_value(g, "SMC_K1")
        assert m.param_value == 3.0 and m.param_type == M.MAV_PARAM_TYPE_REAL32

        g.param_set("SMC_K1", 1e6)                       # out of range: refused, value echoed
        got = g.collect_until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "SMC_K1")
        assert got[-1].param_value == 3.0
        g.wait_type("STATUSTEXT", lambda m: "SMC_K1" in m.text and "range" in m.text)

        g.param_set("NO_SUCH_PARAM", 1.0)                # unknown: a STATUSTEXT, no value
        got = g.collect_until(lambda m: m.get_type() == "STATUSTEXT"
                              and "NO_SUCH_PARAM" in m.text)
        got += g.collect(QUIET_S)
        assert not [m for m in got if m.get_type() == "PARAM_VALUE"]

        g.param_set("COM_OBL_RC_ACT", int_wire(5), M.MAV_PARAM_TYPE_INT32)
        m = param_value(g, "COM_OBL_RC_ACT")
        assert m.param_type == M.MAV_PARAM_TYPE_INT32 and wire_int(m.param_value) == 5

        g.send(g.mav.param_request_read_encode(VEHICLE_SYS, 1, b"SYS_AUTOSTART", -1))
        assert wire_int(param_value(g, "SYS_AUTOSTART").param_value) == 4001
        g.close()
    finally:
        p.stop()
    saved = (tmp_path / "params.json").read_text()
    assert "SMC_K1" in saved and "COM_OBL_RC_ACT" in saved

    p = start_pair(tmp_path)
    try:
        g = Gcs(p.gcs_address)
        g.send(g.mav.param_request_read_encode(VEHICLE_SYS, 1, b"SMC_K1", -1))
        assert param_value(g, "SMC_K1").param_value == 3.0
        g.send(g.mav.param_request_read_encode(VEHICLE_SYS, 1, b"", 0))   # by index
        assert param_value(g, "SMC_K1").param_index == 0
        g.send(g.mav.param_request_list_encode(VEHICLE_SYS, 1))
        assert wire_int(param_value(g, "COM_OBL_RC_ACT").param_value) == 5
        g.close()
    finally:
        p.stop()


# The sampled-loop bound of SPEC section 4: a loop chatters once its gain times its period
# reaches 2. With the seed's gains (k2 = 5, rho1 = 5; K_Omega = 15, rho2 = 15, J = 0.039) and
# this project's rates (100 Hz, 500 Hz), from those numbers, not from the code's:
CHATTER_BOUND = 2.0
CHATTERING_SETS = {   # name, value -> the loop gain x T the warning must quote
    ("SMC_EPS2", 0.5): ("attitude", (15.0 + 15.0 / 0.5) * (1 / 500) / 0.039),   # 2.31
    ("SMC_EPS1", 0.02): ("position", (5.0 + 5.0 / 0.02) * (1 / 100)),          # 2.55
}
SMOOTH_SETS = {       # just inside the bound: no warning
    ("SMC_EPS2", 0.7): (15.0 + 15.0 / 0.7) * (1 / 500) / 0.039,                 # 1.87
    ("SMC_EPS1", 0.06): (5.0 + 5.0 / 0.06) * (1 / 100),                         # 0.88
}


def wait_text(g: Gcs, needle: str, timeout_s=WAIT_S):
    """The first STATUSTEXT from now on whose text (chunks of one id joined, as MAVLink splits
    texts longer than 50 characters) contains ``needle``: (severity, text)."""
    deadline = time.monotonic() + timeout_s
    chunks: dict[int, str] = {}
    while (m := g._next(deadline)) is not None:
        if m.get_type() != "STATUSTEXT":
            continue
        text = m.text if m.id == 0 else chunks.pop(m.id, "") + m.text
        if m.id and len(m.text) == 50:   # a full chunk: more of this text follows
            chunks[m.id] = text
            continue
        if needle in text:
            return m.severity, text
    raise AssertionError(f"no STATUSTEXT with {needle!r} within {timeout_s:g} s")


@pytest.fixture
def seed_gcs(tmp_path):
    """A ground station on a pair flying the seed's gains (the idealized `seed_ground`)."""
    p = start_pair(tmp_path, scenario="seed_ground")
    g = Gcs(p.gcs_address)
    try:
        g.heartbeat()
        g.heartbeat_msg()
        yield g
    finally:
        g.close()
        p.stop()


def test_a_gain_that_makes_a_loop_chatter_is_accepted_with_a_warning(seed_gcs):
    """README: a set whose gains break the sampled-loop bound (SPEC section 4) is accepted
    with a STATUSTEXT warning that it will chatter; a set inside the bound says nothing.
    With the seed's gains (`seed_ground`), which the products below are computed from."""
    g = seed_gcs
    defaults = {"SMC_EPS1": 0.05, "SMC_EPS2": 1.0}   # the scenario's chosen values
    try:
        for (name, value), (loop, product) in CHATTERING_SETS.items():
            assert product >= CHATTER_BOUND
            g.param_set(name, value)
            assert param_value(g, name).param_value == pytest.approx(value, rel=1e-6)
            severity, text = wait_text(g, "chatter")
            assert severity == M.MAV_SEVERITY_WARNING
            assert f"SMC {loop} loop gain x T = {product:.2f} >= 2: it will chatter" in text, text
            g.param_set(name, defaults[name])
            param_value(g, name)
            g.collect(QUIET_S)
        for (name, value), product in SMOOTH_SETS.items():
            assert product < CHATTER_BOUND
            g.param_set(name, value)
            assert param_value(g, name).param_value == pytest.approx(value, rel=1e-6)
            said = [m.text for m in g.collect(QUIET_S, lambda m: m.get_type() == "STATUSTEXT")]
            assert not [t for t in said if "chatter" in t or "SMC " in t], said
    finally:
        for name, value in defaults.items():
            g.param_set(name, value)
            param_value(g, name)


# --- the tlog ---------------------------------------------------------------------------------


def test_the_tlog_opens_with_pymavlink_and_holds_telemetry(pair, gcs):
    gcs.sim_time_ms()  # the pair is flying its clock
    logs = None
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        found = sorted(Path(pair_data_dir(pair)).glob("logs/*.tlog"))
        if found and found[0].stat().st_size > 10_000:
            logs = found
            break
        gcs.poll(0.1)
    assert logs, "no .tlog with data in data_dir/logs"
    conn = mavutil.mavlink_connection(str(logs[0]))
    types = set()
    try:
        while True:
            msg = conn.recv_match()
            if msg is None:
                break
            types.add(msg.get_type())
            if {"HEARTBEAT", "LOCAL_POSITION_NED"} <= types:
                break
    finally:
        conn.close()
    assert {"HEARTBEAT", "LOCAL_POSITION_NED"} <= types


def pair_data_dir(pair: Pair) -> str:
    argv = pair.autopilot.argv
    return argv[argv.index("--data-dir") + 1]


# --- globe --------------------------------------------------------------------------------------


def test_global_position_and_home_at_px4s_sitl_home(gcs):
    g = gcs
    m = g.wait_type("GLOBAL_POSITION_INT")
    assert m.lat / 1e7 == pytest.approx(47.397742, abs=1e-5)
    assert m.lon / 1e7 == pytest.approx(8.545594, abs=1e-5)
    assert m.relative_alt == pytest.approx(0, abs=100)  # mm: on the ground
    home = M.MAVLINK_MSG_ID_HOME_POSITION
    assert set_interval(g, home, -1) == M.MAV_RESULT_ACCEPTED  # no streamed copy to confuse
    try:
        g.collect(0.2)
        g.command_long(M.MAV_CMD_REQUEST_MESSAGE, home)
        got = g.collect_until(lambda m: m.get_type() == "COMMAND_ACK"
                              and m.command == M.MAV_CMD_REQUEST_MESSAGE)
        assert got[-1].result == M.MAV_RESULT_ACCEPTED
        homes = [m for m in got if m.get_type() == "HOME_POSITION"]
        assert len(homes) == 1
        assert homes[0].latitude / 1e7 == pytest.approx(47.397742, abs=1e-6)
        assert homes[0].longitude / 1e7 == pytest.approx(8.545594, abs=1e-6)
    finally:
        set_interval(g, home, 0)


# --- position target frames ---------------------------------------------------------------------


def stream_targets(g: Gcs, frame, seconds=0.6, rate_hz=25.0, xyz=(0.0, 0.0, -1.0)):
    """Send targets at ``rate_hz`` of wall time for ``seconds``, draining the socket meanwhile."""
    period = 1.0 / rate_hz
    end = time.monotonic() + seconds
    next_t = time.monotonic()
    while time.monotonic() < end:
        now = time.monotonic()
        if now >= next_t:
            g.target(*xyz, frame=frame)
            next_t += period
        g.poll(max(0.0, min(next_t - time.monotonic(), 0.02)))


def test_global_frame_targets_are_refused_and_body_ned_ones_accepted(gcs):
    """Whether targets count is seen through the OFFBOARD switch (needs a live stream)."""
    g = gcs
    offboard = FlightMode.OFFBOARD
    stream_targets(g, M.MAV_FRAME_GLOBAL)
    if not any(m.get_type() == "STATUSTEXT" and "frame" in m.text.lower() for m in g.heard):
        g.wait_type("STATUSTEXT", lambda m: "frame" in m.text.lower(), timeout_s=1.0)
    g.set_mode(offboard)
    assert g.ack(M.MAV_CMD_DO_SET_MODE).result == M.MAV_RESULT_DENIED
    assert mode_of(g.heartbeat_msg()) is FlightMode.POSCTL

    try:
        for _ in range(3):
            g.target(0.0, 0.0, -1.0, frame=M.MAV_FRAME_BODY_NED)
        stream_targets(g, M.MAV_FRAME_BODY_NED, seconds=0.3)
        g.target(0.0, 0.0, -1.0, frame=M.MAV_FRAME_BODY_NED)
        g.set_mode(offboard)
        assert g.ack(M.MAV_CMD_DO_SET_MODE).result == M.MAV_RESULT_ACCEPTED
        assert mode_of(g.heartbeat_msg(lambda hb: mode_of(hb) is offboard)) is offboard
    finally:
        g.set_mode(FlightMode.POSCTL)
        assert g.ack(M.MAV_CMD_DO_SET_MODE).result == M.MAV_RESULT_ACCEPTED


# --- bad input over real sockets (docs/RELIABILITY.md's rows; the in-process cases in
# test_bad_input.py go through each variant, these show it at the running autopilot) -------------

POS_YAW_MASK = 0b0000_1001_1111_1000  # position + yaw used; velocity, accel, yaw rate ignored


def raw_target(g: Gcs, x, y, z, vx=NAN, vy=NAN, vz=NAN, yaw=0.0, mask=POS_YAW_MASK) -> None:
    g.send(g.mav.set_position_target_local_ned_encode(
        0, VEHICLE_SYS, 1, M.MAV_FRAME_LOCAL_NED, mask, x, y, z, vx, vy, vz, NAN, NAN, NAN,
        yaw, NAN))


def offboard_switch(g: Gcs) -> int:
    """DO_SET_MODE OFFBOARD's result: ACCEPTED only with a live target stream (a target accepted
    within the last 0.5 s), so it shows whether the targets just sent counted."""
    g.set_mode(FlightMode.OFFBOARD)
    return g.ack(M.MAV_CMD_DO_SET_MODE).result


def back_to_posctl(g: Gcs) -> None:
    g.set_mode(FlightMode.POSCTL)
    assert g.ack(M.MAV_CMD_DO_SET_MODE).result == M.MAV_RESULT_ACCEPTED


def test_nan_in_a_used_target_field_is_refused_and_in_an_ignored_one_accepted_over_udp(gcs):
    """NaN z with the position used: refused with its STATUSTEXT and not even a stream (the
    OFFBOARD switch is DENIED). NaN in every field the type_mask ignores (PX4's "not set"):
    accepted (the switch is ACCEPTED)."""
    g = gcs
    raw_target(g, 0.0, 0.0, NAN)
    assert "not finite" in wait_text(g, "Position target refused")[1]
    assert offboard_switch(g) == M.MAV_RESULT_DENIED
    try:
        raw_target(g, 0.0, 0.0, -1.0)                     # velocity, accel, yaw rate NaN
        raw_target(g, NAN, NAN, NAN, vx=0.5, vy=0.0, vz=0.0, yaw=NAN,
                   mask=0b0000_1101_1100_0111)            # velocity used, the rest NaN
        assert offboard_switch(g) == M.MAV_RESULT_ACCEPTED
        said = [m.text for m in g.collect(QUIET_S, lambda m: m.get_type() == "STATUSTEXT")]
        assert not [t for t in said if "refused" in t], said
    finally:
        back_to_posctl(g)


def test_non_finite_command_params_are_denied_and_nan_in_unused_ones_accepted_over_udp(gcs):
    g = gcs
    g.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, NAN)
    assert g.ack(M.MAV_CMD_COMPONENT_ARM_DISARM).result == M.MAV_RESULT_DENIED
    assert "param1 is nan" in wait_text(g, "COMPONENT_ARM_DISARM refused")[1]
    g.command_int(M.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, z=math.inf,
                  frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT)
    assert g.ack(M.MAV_CMD_NAV_TAKEOFF).result == M.MAV_RESULT_DENIED
    # MAVSDK sends NaN for the parameters a command does not use
    g.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                   NAN, NAN, NAN, NAN, NAN, NAN)
    assert g.ack(M.MAV_CMD_REQUEST_MESSAGE).result == M.MAV_RESULT_ACCEPTED
    g.command_long(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                   px4_modes.MAIN_POSCTL, NAN, NAN, NAN, NAN, NAN)
    assert g.ack(M.MAV_CMD_DO_SET_MODE).result == M.MAV_RESULT_ACCEPTED
    hb = g.heartbeat_msg()
    assert not armed(hb) and mode_of(hb) is FlightMode.POSCTL


@pytest.mark.parametrize("name, value, default", [("MIS_TAKEOFF_ALT", NAN, 2.5),
                                                  ("MPC_LAND_SPEED", -math.inf, 0.7)])
def test_param_set_to_a_non_finite_value_is_refused_with_the_value_echoed_over_udp(
        gcs, name, value, default):
    g = gcs
    g.param_set(name, value)
    assert param_value(g, name).param_value == pytest.approx(default, rel=1e-7)  # float32
    assert "finite" in wait_text(g, name)[1]
    g.send(g.mav.param_request_read_encode(VEHICLE_SYS, 1, name.encode(), -1))
    assert param_value(g, name).param_value == pytest.approx(default, rel=1e-7)


def test_the_geofence_refuses_targets_and_a_takeoff_beyond_it_over_udp(gcs):
    """GF_MAX_HOR_DIST 10 m and GF_MAX_VER_DIST 5 m set over the link: a target 11.3 m from
    home is refused (and is no stream: the OFFBOARD switch is DENIED), one on the fence
    counts; a NAV_TAKEOFF to 6 m is DENIED by the fence."""
    g = gcs
    try:
        for name, value in (("GF_MAX_HOR_DIST", 10.0), ("GF_MAX_VER_DIST", 5.0)):
            g.param_set(name, value)
            assert param_value(g, name).param_value == value
        raw_target(g, 8.0, 8.0, -1.0)
        assert "GF_MAX_HOR_DIST" in wait_text(g, "Position target refused")[1]
        assert offboard_switch(g) == M.MAV_RESULT_DENIED
        # a NAV_TAKEOFF refused a moment ago (an earlier test) holds back this one's text for
        # REJECT_TEXT_INTERVAL_S of wall time: let that pass
        g.collect(REJECT_TEXT_INTERVAL_S + 0.1)
        g.command_int(M.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, z=6.0,
                      frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT)
        assert g.ack(M.MAV_CMD_NAV_TAKEOFF).result == M.MAV_RESULT_DENIED
        assert "GF_MAX_VER_DIST" in wait_text(g, "GF_MAX_VER_DIST")[1]
        raw_target(g, 6.0, 8.0, -5.0)                     # on the fence: accepted
        assert offboard_switch(g) == M.MAV_RESULT_ACCEPTED
    finally:
        back_to_posctl(g)
        for name in ("GF_MAX_HOR_DIST", "GF_MAX_VER_DIST"):
            g.param_set(name, 0.0)
            assert param_value(g, name).param_value == 0.0


def test_unknown_and_unhandled_messages_get_no_answer_and_unknown_commands_one_over_udp(gcs):
    """A frame with an id no dialect knows and an unhandled MANUAL_CONTROL: no answer at all,
    and the vehicle answers what comes next; an unknown command: UNSUPPORTED with its
    STATUSTEXT."""
    g = gcs
    g.collect(QUIET_S)                                   # whatever earlier tests left in flight
    frame = bytearray(g.mav.system_time_encode(1, 2).pack(g.mav))
    frame[7:10] = (40000).to_bytes(3, "little")
    g.ep.send(bytes(frame), g.address)
    g.send(g.mav.manual_control_encode(VEHICLE_SYS, 0, 0, 500, 0, 0))
    answers = g.collect(QUIET_S, lambda m: m.get_type() in ("COMMAND_ACK", "STATUSTEXT"))
    assert answers == [], answers
    g.command_long(31999)
    assert g.ack(31999).result == M.MAV_RESULT_UNSUPPORTED
    assert wait_text(g, "31999")
    g.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert g.ack(M.MAV_CMD_REQUEST_MESSAGE).result == M.MAV_RESULT_ACCEPTED


# --- a whole flight over the link -------------------------------------------------------------


def test_full_flight_takeoff_offboard_loss_land_disarm(tmp_path):
    t_start = time.monotonic()
    p = start_pair(tmp_path, speed=4.0)
    g = Gcs(p.gcs_address)
    try:
        g.heartbeat()
        g.heartbeat_msg(timeout_s=5.0)
        g.wait_type("LOCAL_POSITION_NED")
        # a hold of 8 s of simulation time (2 s wall) so that a 1 Hz heartbeat surely shows it
        g.param_set("COM_FAIL_ACT_T", 8.0)
        assert param_value(g, "COM_FAIL_ACT_T").param_value == 8.0

        g.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        assert g.ack(M.MAV_CMD_COMPONENT_ARM_DISARM).result == M.MAV_RESULT_ACCEPTED
        g.command_long(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN)
        assert g.ack(M.MAV_CMD_NAV_TAKEOFF).result == M.MAV_RESULT_ACCEPTED

        # climbs to MIS_TAKEOFF_ALT, then loiters in the air
        g.wait_type("LOCAL_POSITION_NED", lambda m: abs(m.z + 2.5) < 0.2 and abs(m.vz) < 0.2,
                    timeout_s=15.0)
        g.heartbeat_msg(lambda hb: mode_of(hb) is FlightMode.LOITER and armed(hb),
                        timeout_s=5.0)
        g.wait_type("EXTENDED_SYS_STATE",
                    lambda m: m.landed_state == M.MAV_LANDED_STATE_IN_AIR, timeout_s=5.0)

        # offboard: a 25 Hz stream to (1, 1, -3), then the switch
        target = (1.0, 1.0, -3.0)
        stream_targets(g, M.MAV_FRAME_LOCAL_NED, seconds=0.3, xyz=target)
        g.target(*target)   # one just before the switch, as MAVSDK's Offboard.start sends: a
        g.set_mode(FlightMode.OFFBOARD)   # loaded host may pause this script past the window
        acked = reached = offboard_seen = None
        asks = 1
        asked = time.monotonic()
        deadline = time.monotonic() + 15.0
        next_t = time.monotonic()
        while reached is None or offboard_seen is None:  # heartbeats come at 1 Hz wall time
            assert time.monotonic() < deadline, (acked, reached, offboard_seen, asks)
            now = time.monotonic()
            if now >= next_t:
                g.target(*target)
                next_t = max(next_t + 0.04, now)  # after a pause: on at 25 Hz, no burst
            for m in g.poll(0.01):
                kind = m.get_type()
                if kind == "COMMAND_ACK" and m.command == M.MAV_CMD_DO_SET_MODE:
                    acked = m.result
                    assert acked == M.MAV_RESULT_ACCEPTED
                if kind == "HEARTBEAT" and mode_of(m) is FlightMode.OFFBOARD:
                    offboard_seen = m
                elif (kind == "STATUSTEXT" and "offboard" in m.text.lower()
                        and "lost" in m.text.lower()):
                    # a loaded host paused this script past COM_OF_LOSS_T (1 s of simulated
                    # time, 0.25 s of wall time at 4x): the vehicle rightly went to AUTO.LOITER
                    # (the hold of COM_FAIL_ACT_T). Ask again, as MAVSDK's Offboard.start
                    # would, and start the wait for OFFBOARD and the target over.
                    offboard_seen = reached = None
                    asked = -math.inf
                if (kind == "LOCAL_POSITION_NED" and offboard_seen is not None
                        and math.dist((m.x, m.y, m.z), target) < 0.1
                        and math.hypot(m.vx, m.vy, m.vz) < 0.1):
                    reached = m
            if offboard_seen is None and time.monotonic() - asked > 1.5:
                g.target(*target)   # no OFFBOARD heartbeat 1.5 s (a heartbeat and a half)
                g.set_mode(FlightMode.OFFBOARD)  # after the ask, or the stream was lost
                asks += 1
                asked = time.monotonic()
        assert acked == M.MAV_RESULT_ACCEPTED

        # stop the stream: loss (COM_OF_LOSS_T 1 s), hold (COM_FAIL_ACT_T), then land
        lost = g.wait_type("STATUSTEXT", lambda m: "offboard" in m.text.lower()
                           and "lost" in m.text.lower(), timeout_s=5.0)
        assert "8 s" in lost.text and "AUTO.LAND" in lost.text
        # the hold in LOITER, then LAND: 8 s on the vehicle's clock (a loaded host runs the pair
        # below its 4x, so the wall time it takes is not the figure); heartbeats come at 1 Hz
        # of wall time, up to 4 s of vehicle time after the switch they show
        seen = g.collect_until(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem()
                               == VEHICLE_SYS and mode_of(m) is FlightMode.LAND, timeout_s=20.0)
        assert any(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == VEHICLE_SYS
                   and mode_of(m) is FlightMode.LOITER for m in seen)
        clock_ms = [m.time_boot_ms for m in seen if m.get_type() == "LOCAL_POSITION_NED"]
        held_s = (clock_ms[-1] - clock_ms[0]) / 1e3
        assert 8.0 - 0.05 <= held_s <= 8.0 + 4.0 + 0.05, held_s
        g.wait_type("EXTENDED_SYS_STATE",
                    lambda m: m.landed_state == M.MAV_LANDED_STATE_LANDING, timeout_s=3.0)
        g.heartbeat_msg(lambda hb: not armed(hb), timeout_s=15.0)
        g.wait_type("EXTENDED_SYS_STATE",
                    lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND, timeout_s=3.0)
        last = g.wait_type("LOCAL_POSITION_NED")
        assert abs(last.z) < 0.05 and math.hypot(last.x - 1.0, last.y - 1.0) < 0.2
        texts = [m.text for m in g.heard if m.get_type() == "STATUSTEXT"]
        assert any("Failsafe" in t and "AUTO.LAND" in t for t in texts), texts
    finally:
        g.close()
        p.stop()
    wall = time.monotonic() - t_start
    print(f"full flight over the link: {wall:.1f} s wall")
    assert wall < 45.0


def test_link_due_is_every_stream_whose_period_divides_the_tick():
    """``Link.due`` (the planned schedule, with and without its table of one cycle) against
    the definition, across period changes: the ids whose period divides the tick, in
    ``periods``' order."""
    import random

    from autopilot.gcs_server import DUE_TABLE_MAX, Link
    rng = random.Random(7)
    link = Link("gcs", None)
    for msg_id, period in ((32, 10), (31, 10), (30, 50), (1, 500), (245, 250), (242, 1000)):
        link.set_period(msg_id, period)
    odd = (7919, 7907)  # coprime, far apart: a cycle too long for the table
    assert odd[0] * odd[1] // 10 > DUE_TABLE_MAX

    def expected(tick):
        return tuple(m for m, p in link.periods.items() if p > 0 and tick % p == 0)

    for change in range(12):
        ticks = list(range(0, 3000)) + [rng.randrange(10**9) for _ in range(500)]
        assert [link.due(t) for t in ticks] == [expected(t) for t in ticks], change
        if change == 5:
            link.set_period(9001, odd[0])
            link.set_period(9002, odd[1])
            assert link._schedule is None
            link.due(0)
            assert link._schedule[2] is None  # no table: computed at each due tick
        else:
            link.set_period(rng.choice(list(link.periods)), rng.choice((0, 1, 3, 10, 25, 500)))
    assert Link("api", None).due(0) == ()  # nothing streams
