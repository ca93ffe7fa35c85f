"""Bad input from ground stations: refused with a reason, counted, and without effect.

Two halves:

- in-process (``server`` fixture): a ``GroundStationServer`` over a fake endpoint that captures
  what would be sent; every case of NaN/±inf in a position target or a command, the geofence,
  unhandled message types and messages addressed to someone else, checked against the
  counters (``server.rejected``, ``server.ignored``, ``server.ignored_types``) and the
  commander's state.
- over real UDP against a running pair (``hover`` fixture: the seed scenario in OFFBOARD on its
  onboard trajectory, ``--speed 1``): garbage datagrams of every kind and a flood of more than
  10,000 datagrams per second, while the vehicle keeps tracking within the seed's 1 mm, both
  processes stay alive and the codec's receive-error counter (SYS_STATUS ``errors_comm``)
  grows.
- over real UDP against a pair that flies a ground station's targets (``holding``: the seed in
  OFFBOARD holding its start point, no onboard trajectory): a flood of refused commands (every
  one ACKed and counted, the STATUSTEXTs bounded) and finite but absurd targets (refused,
  counted, no effect), the vehicle within 1 mm.
"""

from __future__ import annotations

import contextlib
import math
import os
import socket
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as M

from autopilot import geofence, px4_modes
from autopilot.codec import PX4_SITL_HOME, Codec
from autopilot.commander import Commander
from autopilot.gcs_server import REJECT_TEXT_INTERVAL_S, GroundStationServer, Link
from autopilot.params import Parameters, build_table
from autopilot.px4_modes import FlightMode
from autopilot.udp import UdpEndpoint, wait_readable
from autopilot.airframe import load_airframe
from sitl_plant.scenario import load_scenario
from sitl.supervisor import Pair

NAN, INF = float("nan"), float("inf")
ME_SYS, ME_COMP = 255, 190
VEHICLE_SYS = 1
POS_YAW_MASK = 0b0000_1001_1111_1000  # position + yaw used; velocity, accel, yaw rate ignored
VEL_MASK = 0b0000_1101_1100_0111      # velocity used; position, accel, yaw, yaw rate ignored


# --- in-process ------------------------------------------------------------------------------


class FakeEndpoint:
    """Stands in for a ``UdpEndpoint``: keeps every datagram sent."""

    def __init__(self) -> None:
        self.sent: list[tuple[bytes, tuple]] = []

    def send(self, data: bytes, peer) -> bool:
        self.sent.append((bytes(data), peer))
        return True


class Bench:
    """A server, its commander and parameters, one link with a fake endpoint, and a ground
    station (pymavlink, system 255) whose frames go through the autopilot's own parser."""

    addr = ("127.0.0.1", 14550)

    def __init__(self) -> None:
        c = load_scenario("ground").controller
        self.params = Parameters(build_table(c, VEHICLE_SYS))
        self.commander = Commander(self.params, c.mass_kg * c.gravity_m_s2, FlightMode.POSCTL,
                                   False)
        self.codec = Codec(VEHICLE_SYS, 1)
        self.endpoint = FakeEndpoint()
        self.link = Link("gcs", self.endpoint, [])
        self.server = GroundStationServer(self.codec, self.commander, self.params, [self.link],
                                          c.attitude_hz, 50.0, PX4_SITL_HOME)
        self.mav = M.MAVLink(None, srcSystem=ME_SYS, srcComponent=ME_COMP)
        self.parser = Codec(ME_SYS, ME_COMP)

    def send(self, msg) -> list:
        """Hand ``msg`` to the server as the process would; return what it answered (but the
        HEARTBEAT a new peer is greeted with)."""
        before = len(self.endpoint.sent)
        for m in self.codec.parse(bytes(msg.pack(self.mav))):
            self.server.handle(self.link, m, self.addr)
        out = []
        for data, _peer in self.endpoint.sent[before:]:
            out.extend(m for m in self.parser.parse(data) if m.get_type() != "HEARTBEAT")
        return out

    def command_long(self, command, *p, **kw):
        p = list(p) + [0.0] * (7 - len(p))
        return self.send(self.mav.command_long_encode(kw.get("ts", VEHICLE_SYS),
                                                      kw.get("tc", 1), command, 0, *p))

    def command_int(self, command, p1=0.0, p2=0.0, p3=0.0, p4=0.0, x=0, y=0, z=0.0,
                    frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT):
        return self.send(self.mav.command_int_encode(VEHICLE_SYS, 1, frame, command, 0, 0,
                                                     p1, p2, p3, p4, x, y, z))

    def a_second_later(self) -> None:
        """As if REJECT_TEXT_INTERVAL_S of wall time had passed since every refusal's last
        STATUSTEXT (the rationing clock is the wall clock)."""
        for key in self.server._reject_text_s:
            self.server._reject_text_s[key] -= 2.0 * REJECT_TEXT_INTERVAL_S

    def target(self, x=0.0, y=0.0, z=-1.0, vx=NAN, vy=NAN, vz=NAN, afx=NAN, afy=NAN, afz=NAN,
               yaw=0.0, yaw_rate=NAN, mask=POS_YAW_MASK, frame=M.MAV_FRAME_LOCAL_NED, ts=1,
               tc=1):
        return self.send(self.mav.set_position_target_local_ned_encode(
            0, ts, tc, frame, mask, x, y, z, vx, vy, vz, afx, afy, afz, yaw, yaw_rate))


def acks(replies) -> list:
    return [m for m in replies if m.get_type() == "COMMAND_ACK"]


def texts(replies) -> list[str]:
    """The STATUSTEXTs among ``replies``, chunks (same non-zero id) joined."""
    out, chunked = [], {}
    for m in replies:
        if m.get_type() != "STATUSTEXT":
            continue
        if m.id == 0:
            out.append(m.text)
        elif m.id in chunked:
            out[chunked[m.id]] += m.text
        else:
            chunked[m.id] = len(out)
            out.append(m.text)
    return out


@pytest.fixture
def bench():
    return Bench()


def accepted_targets(b: Bench) -> int:
    return b.commander.targets.received


def test_good_targets_are_accepted_with_nan_in_ignored_fields(bench):
    b = bench
    assert b.target() == []           # velocity, accel, yaw rate ignored and sent as NaN
    assert b.target(x=NAN, y=NAN, z=NAN, vx=1.0, vy=0.0, vz=0.0, yaw=NAN, mask=VEL_MASK) == []
    assert accepted_targets(b) == 2
    assert b.server.rejected == {}


@pytest.mark.parametrize("field", ["x", "y", "z", "yaw"])
@pytest.mark.parametrize("value", [NAN, INF, -INF])
def test_a_non_finite_used_target_field_is_refused_without_effect(bench, field, value):
    b = bench
    before = accepted_targets(b)
    replies = b.target(**{field: value})
    assert accepted_targets(b) == before
    assert not b.commander._target_times  # not even the stream's liveness
    assert b.server.rejected == {"target_nonfinite": 1}
    [text] = texts(replies)
    assert field in text and "not finite" in text


@pytest.mark.parametrize("field", ["vx", "afy", "yaw_rate"])
def test_non_finite_velocity_accel_and_yaw_rate_are_refused_when_used(bench, field):
    b = bench
    b.target(**{field: INF}, mask=0)  # everything used
    assert b.server.rejected == {"target_nonfinite": 1}
    assert accepted_targets(b) == 0
    b.target(**{field: INF}, mask=POS_YAW_MASK)  # the same value in an ignored field: fine
    assert accepted_targets(b) == 1


def test_force_set_targets_are_checked_on_the_raw_force_fields(bench):
    b = bench
    force = 0b0000_1110_0011_1111  # FORCE_SET with afx..afz used, yaw ignored
    b.target(x=NAN, y=NAN, z=NAN, afx=NAN, afy=0.0, afz=0.0, yaw=NAN, mask=force)
    assert b.server.rejected == {"target_nonfinite": 1}


def test_refused_targets_are_reported_at_most_once_a_second_but_all_counted(bench):
    b = bench
    replies = []
    for _ in range(50):
        replies += b.target(z=NAN)
    assert b.server.rejected["target_nonfinite"] == 50
    assert len(texts(replies)) == 1
    b.a_second_later()
    [text] = texts(b.target(z=NAN))
    assert "(51 refused)" in text


@pytest.mark.parametrize("case", [
    ("arm param1 NaN", M.MAV_CMD_COMPONENT_ARM_DISARM, (NAN,)),
    ("arm param1 inf", M.MAV_CMD_COMPONENT_ARM_DISARM, (INF,)),
    ("arm param2 inf", M.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, INF)),
    ("mode param1 NaN", M.MAV_CMD_DO_SET_MODE, (NAN, 3.0)),
    ("mode param2 NaN", M.MAV_CMD_DO_SET_MODE, (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, NAN)),
    ("mode param3 -inf", M.MAV_CMD_DO_SET_MODE, (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4.0, -INF)),
    ("takeoff alt inf", M.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, NAN, NAN, NAN, INF)),
    ("request message NaN", M.MAV_CMD_REQUEST_MESSAGE, (NAN,)),
    ("set interval NaN", M.MAV_CMD_SET_MESSAGE_INTERVAL, (M.MAVLINK_MSG_ID_ATTITUDE, NAN)),
    ("set interval inf id", M.MAV_CMD_SET_MESSAGE_INTERVAL, (INF, 1000.0)),
    ("get interval NaN", M.MAV_CMD_GET_MESSAGE_INTERVAL, (NAN,)),
], ids=lambda c: c[0])
def test_a_non_finite_used_command_param_is_denied_with_a_reason(bench, case):
    _, command, p = case
    b = bench
    periods = dict(b.link.periods)
    mode, armed = b.commander.mode, b.commander.armed
    replies = b.command_long(command, *p)
    [ack] = acks(replies)
    assert (ack.command, ack.result) == (command, M.MAV_RESULT_DENIED)
    [text] = texts(replies)
    assert "refused: param" in text and ("nan" in text or "inf" in text), text
    assert b.server.rejected["command_nonfinite"] == 1
    assert (b.commander.mode, b.commander.armed, b.link.periods) == (mode, armed, periods)


def test_command_int_takeoff_with_an_infinite_z_is_denied(bench):
    [ack] = acks(bench.command_int(M.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, z=INF))
    assert ack.result == M.MAV_RESULT_DENIED
    assert bench.server.rejected["command_nonfinite"] == 1


def test_nan_in_unused_command_params_stays_accepted(bench):
    """MAVSDK sends NaN for every parameter a command does not use."""
    b = bench
    custom = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    for command, p in ((M.MAV_CMD_DO_SET_MODE, (custom, px4_modes.MAIN_AUTO,
                                                px4_modes.SUB_AUTO_LOITER, NAN, NAN, NAN, NAN)),
                       (M.MAV_CMD_DO_SET_MODE, (custom, px4_modes.MAIN_POSCTL, NAN)),
                       (M.MAV_CMD_REQUEST_MESSAGE, (M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, NAN,
                                                    NAN, NAN, NAN, NAN, NAN)),
                       (M.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, NAN, NAN, NAN, NAN, NAN, NAN)),
                       (M.MAV_CMD_GET_HOME_POSITION, (NAN,) * 7)):
        [ack] = acks(b.command_long(command, *p))
        assert ack.result == M.MAV_RESULT_ACCEPTED, (command, p)
    # an unknown command is unsupported whatever its params hold
    [ack] = acks(b.command_long(31999, NAN, INF))
    assert ack.result == M.MAV_RESULT_UNSUPPORTED
    assert "command_nonfinite" not in b.server.rejected


def test_a_flood_of_refused_commands_is_acked_and_counted_but_explained_once_a_second(bench):
    """Every refused command gets its COMMAND_ACK and is counted; the STATUSTEXT (to every
    peer) goes out once per reason and REJECT_TEXT_INTERVAL_S, then carries the count."""
    b = bench
    n = 200
    replies = []
    for _ in range(n):
        replies += b.command_long(31999)                                     # unknown
        replies += b.command_int(31998)                                      # unknown
        replies += b.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, NAN)       # non-finite
        replies += b.command_long(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                  px4_modes.MAIN_AUTO, px4_modes.SUB_AUTO_MISSION)  # unsupported
    got = [(a.command, a.result) for a in acks(replies)]
    assert got == [(31999, M.MAV_RESULT_UNSUPPORTED), (31998, M.MAV_RESULT_UNSUPPORTED),
                   (M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_DENIED),
                   (M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_UNSUPPORTED)] * n
    assert b.server.rejected == {"command": 4 * n, "command_nonfinite": n}
    said = texts(replies)
    assert len(said) == 3, said          # one per reason: unknown, arm param1, AUTO.MISSION
    assert "31999" in said[0] and "param1" in said[1] and "AUTO.MISSION" in said[2], said
    b.a_second_later()
    [text] = texts(b.command_int(31997))
    assert f"({2 * n + 1} refused)" in text, text
    [text] = texts(b.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, INF))
    assert f"({n + 1} refused)" in text, text
    # a refusal for another reason is not held back by the flood
    [text] = texts(b.command_long(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN))
    assert "arm first" in text
    assert not b.commander.armed and b.commander.mode is FlightMode.POSCTL


def test_refused_parameter_requests_are_explained_once_a_second_per_parameter(bench):
    b = bench
    replies = []
    for _ in range(50):
        replies += b.send(b.mav.param_set_encode(VEHICLE_SYS, 1, b"NO_SUCH_PARAM", 1.0,
                                                 M.MAV_PARAM_TYPE_REAL32))
        replies += b.send(b.mav.param_set_encode(VEHICLE_SYS, 1, b"SMC_K1", 1e9,
                                                 M.MAV_PARAM_TYPE_REAL32))
    echoes = [m for m in replies if m.get_type() == "PARAM_VALUE"]
    assert len(echoes) == 50 and all(m.param_value == 2.0 for m in echoes)  # every set answered
    assert b.server.rejected == {"param": 100}
    said = texts(replies)
    assert len(said) == 2 and "NO_SUCH_PARAM" in said[0] and "SMC_K1" in said[1], said


# --- geofence --------------------------------------------------------------------------------


def test_geofence_pure_function():
    home = (1.0, 2.0, -0.5)
    assert geofence.violation(home, (100.0, 100.0, -90.0), 0.0, 0.0) is None  # off
    assert geofence.violation(home, (4.0, 6.0, -0.5), 5.0, 0.0) is None       # 5 m exactly
    assert "GF_MAX_HOR_DIST" in geofence.violation(home, (4.0, 6.1, -0.5), 5.0, 0.0)
    assert geofence.violation(home, (1.0, 2.0, -10.5), 0.0, 10.0) is None
    assert "GF_MAX_VER_DIST" in geofence.violation(home, (1.0, 2.0, -10.6), 0.0, 10.0)
    assert geofence.violation(home, (1.0, 2.0, 50.0), 0.0, 10.0) is None      # below: not fenced
    assert geofence.violation(home, (NAN, NAN, -0.5), 1.0, 1.0) is None       # no position
    assert "GF_MAX_VER_DIST" in geofence.violation(home, (NAN, NAN, -5.0), 1.0, 1.0)
    assert geofence.altitude_violation(2.5, 0.0) is None
    assert geofence.altitude_violation(2.5, 3.0) is None
    assert "GF_MAX_VER_DIST" in geofence.altitude_violation(3.5, 3.0)


def test_geofence_params_are_px4s_and_off_by_default(bench):
    for name in ("GF_MAX_HOR_DIST", "GF_MAX_VER_DIST"):
        spec = bench.params.spec(name)
        assert len(name) <= 16 and spec.default == 0.0 and spec.unit == "m"
        assert bench.params.get(name) == 0.0


def test_targets_outside_the_geofence_are_refused(bench):
    b = bench
    b.params.set("GF_MAX_HOR_DIST", 10.0)
    b.params.set("GF_MAX_VER_DIST", 5.0)
    assert b.target(x=6.0, y=8.0, z=-5.0) == []        # on the fence: accepted
    assert accepted_targets(b) == 1
    [text] = texts(b.target(x=8.0, y=8.0, z=-1.0))
    assert "GF_MAX_HOR_DIST" in text
    b.a_second_later()
    [text] = texts(b.target(z=-5.5))
    assert "GF_MAX_VER_DIST" in text
    # BODY_NED positions are local ones (PX4): fenced the same
    b.target(x=0.0, y=0.0, z=-6.0, frame=M.MAV_FRAME_BODY_NED)
    assert b.server.rejected == {"target_geofence": 3}
    assert accepted_targets(b) == 1


ABSURD_TARGETS = {   # finite, but no flight plan (the fence is off)
    "x 1e38 m": dict(x=1e38),
    "z -1e38 m": dict(z=-1e38),
    "10.001 km away": dict(x=6000.0, y=8000.0, z=-150.0),
    "20 km, z only": dict(x=NAN, y=NAN, z=-2e4, mask=POS_YAW_MASK | 0b11),
    "velocity 1e38 m/s": dict(vx=1e38, vy=0.0, vz=0.0, mask=POS_YAW_MASK & ~0b111000),
    "speed 101 m/s": dict(vx=0.0, vy=-101.0, vz=0.0, mask=POS_YAW_MASK & ~0b111000),
    "acceleration 1e38 m/s^2": dict(afx=0.0, afy=0.0, afz=-1e38,
                                    mask=POS_YAW_MASK & ~0b111000000),
    "body-frame velocity 1e38 m/s": dict(vx=1e38, vy=0.0, vz=0.0, frame=M.MAV_FRAME_BODY_NED,
                                         mask=POS_YAW_MASK & ~0b111000),
    "yaw 1e38 rad": dict(yaw=1e38),
    "yaw -1e4 rad": dict(yaw=-1e4),
}


def test_geofence_hard_limits_pure_function():
    home = (1.0, 2.0, -0.5)
    none3 = (NAN, NAN, NAN)
    assert geofence.MAX_TARGET_DISTANCE_M == 10_000.0
    assert geofence.out_of_range(home, (1.0, 2.0 + 10_000.0, -0.5), none3, none3) is None
    assert "from home" in geofence.out_of_range(home, (1.0, 2.0 + 10_000.1, -0.5), none3, none3)
    assert "from home" in geofence.out_of_range(home, (NAN, NAN, 1e38), none3, none3)
    assert geofence.out_of_range(home, none3, (60.0, 80.0, 0.0), none3) is None   # 100 m/s
    assert "speed" in geofence.out_of_range(home, none3, (60.0, 80.1, 0.0), none3)
    assert geofence.out_of_range(home, none3, none3, (0.0, 0.0, -100.0)) is None
    assert "acceleration" in geofence.out_of_range(home, none3, none3, (0.0, 0.0, -100.1))
    assert geofence.out_of_range(home, none3, none3, none3) is None
    assert geofence.out_of_range(home, none3, none3, none3, -2000.0 * math.pi) is None
    assert "yaw" in geofence.out_of_range(home, none3, none3, none3, 6284.0)
    assert geofence.out_of_range(home, none3, none3, none3, NAN) is None  # yaw not set
    assert geofence.altitude_out_of_range(10_000.0) is None
    assert "beyond" in geofence.altitude_out_of_range(1e30)


@pytest.mark.parametrize("case", list(ABSURD_TARGETS))
def test_finite_but_absurd_targets_are_refused_with_the_fence_off(bench, case):
    b = bench
    assert b.params.get("GF_MAX_HOR_DIST") == 0.0 and b.params.get("GF_MAX_VER_DIST") == 0.0
    replies = b.target(**ABSURD_TARGETS[case])
    assert accepted_targets(b) == 0
    assert not b.commander._target_times  # not even the stream's liveness
    assert b.server.rejected == {"target_range": 1}
    [text] = texts(replies)
    assert "Position target refused" in text and "beyond" in text, text


def test_targets_just_inside_the_hard_limits_are_accepted(bench):
    b = bench
    vel = POS_YAW_MASK & ~0b111000
    acc = POS_YAW_MASK & ~0b111000000
    assert b.target(x=6000.0, y=7999.0, z=-1.0) == []
    assert b.target(vx=0.0, vy=-99.0, vz=0.0, mask=vel) == []
    assert b.target(afx=0.0, afy=0.0, afz=-99.0, mask=acc) == []
    assert b.target(yaw=6283.0) == []  # an unwrapped heading of 1000 turns
    assert accepted_targets(b) == 4 and b.server.rejected == {}


def test_takeoff_to_an_absurd_altitude_is_denied_with_the_fence_off(bench):
    b = bench
    replies = b.command_int(M.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, z=1e30)
    [ack] = acks(replies)
    assert ack.result == M.MAV_RESULT_DENIED
    assert any("beyond" in t for t in texts(replies)), texts(replies)
    assert b.server.rejected == {"command": 1, "command_range": 1}


def test_takeoff_above_the_vertical_fence_is_denied(bench):
    b = bench
    b.params.set("GF_MAX_VER_DIST", 2.0)
    [ack] = acks(b.command_int(M.MAV_CMD_NAV_TAKEOFF, z=3.0))
    assert ack.result == M.MAV_RESULT_DENIED
    b.a_second_later()
    # no altitude: MIS_TAKEOFF_ALT (2.5 m) is above the fence too
    replies = b.command_long(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN)
    [ack] = acks(replies)
    assert ack.result == M.MAV_RESULT_DENIED
    assert any("GF_MAX_VER_DIST" in t for t in texts(replies))
    assert b.server.rejected["command_geofence"] == 2
    # within: the commander decides (here: denied as disarmed, not by the fence)
    b.a_second_later()
    replies = b.command_int(M.MAV_CMD_NAV_TAKEOFF, z=1.5)
    assert any("arm first" in t for t in texts(replies)), texts(replies)
    assert "GF_MAX_VER_DIST" not in " ".join(texts(replies))
    assert b.server.rejected["command_geofence"] == 2


# --- unhandled and misaddressed messages ------------------------------------------------------


def test_unhandled_and_unknown_message_types_are_counted_and_answered_with_nothing(bench):
    b = bench
    assert b.send(b.mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                         0)) == []
    assert b.send(b.mav.manual_control_encode(1, 0, 0, 500, 0, 0)) == []
    frame = bytearray(b.mav.system_time_encode(1, 2).pack(b.mav))
    frame[7:10] = (40000).to_bytes(3, "little")   # an id no dialect knows (CRC is then moot)
    for m in b.codec.parse(bytes(frame)):
        b.server.handle(b.link, m, b.addr)
    types = b.server.ignored_types
    assert types["HEARTBEAT"] == 1 and types["MANUAL_CONTROL"] == 1
    assert sum(types.values()) == 2 + (b.codec.rx_errors == 0)
    assert b.server.rejected == {}


def test_messages_for_another_system_or_component_are_counted_and_ignored(bench):
    b = bench
    assert b.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 21196.0, ts=7) == []
    assert b.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 21196.0, tc=191) == []
    assert b.target(ts=42) == [] and b.target(tc=100) == []
    assert b.send(b.mav.param_set_encode(9, 1, b"MIS_TAKEOFF_ALT", 5.0,
                                         M.MAV_PARAM_TYPE_REAL32)) == []
    assert b.server.ignored == 5
    assert not b.commander.armed and accepted_targets(b) == 0
    assert b.params.get("MIS_TAKEOFF_ALT") == 2.5
    # addressed to all (0) or to us: handled
    [ack] = acks(b.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, ts=0, tc=0))
    assert ack.result == M.MAV_RESULT_ACCEPTED


@pytest.mark.parametrize("value", [NAN, INF, -INF])
def test_param_set_to_a_non_finite_value_is_refused_with_the_value_echoed(bench, value):
    b = bench
    replies = b.send(b.mav.param_set_encode(VEHICLE_SYS, 1, b"MIS_TAKEOFF_ALT", value,
                                            M.MAV_PARAM_TYPE_REAL32))
    [echo] = [m for m in replies if m.get_type() == "PARAM_VALUE"]
    assert echo.param_value == 2.5 and b.params.get("MIS_TAKEOFF_ALT") == 2.5
    assert any("finite" in t for t in texts(replies))
    assert b.server.rejected == {"param": 1}


# --- over real UDP: garbage and a flood at a hovering vehicle ----------------------------------

WAIT_S = 15.0
TRACK_LIMIT_M = 1.0e-3
""""No effect" on the hovering or holding vehicle: its distance to the target stays within the
seed's 1 mm. Both flights are lockstep (the input cannot reach the physics' clock), so the
figure does not depend on the host's load: the seed's own worst after 3 s is 0.624 mm, and the
excursions measured during the bad input were 0.20-0.56 mm (garbage 0.20-0.55, flood 0.55,
refused commands 0.49, absurd targets 0.56). An input that moved the vehicle by 2x fails."""
SETTLED_MS = 4000  # the seed's trajectory is tracked within 1 mm from about 3 s on


class Monitor(threading.Thread):
    """Listens to the vehicle on the offboard-API link (the bad input goes to the ground-station
    link, so a flood of new addresses there never evicts this listener) and records, per
    LOCAL_POSITION_NED, (wall time, time_boot_ms, distance to the POSITION_TARGET_LOCAL_NED of
    the same time_boot_ms), and the latest SYS_STATUS errors_comm (the codec's rx_errors)."""

    def __init__(self, address) -> None:
        super().__init__(daemon=True)
        self.address = address
        self.ep = UdpEndpoint("127.0.0.1", 0)
        self.codec = Codec(ME_SYS, ME_COMP)
        self.mav = M.MAVLink(None, srcSystem=ME_SYS, srcComponent=ME_COMP)
        self.samples: list[tuple[float, int, float]] = []
        self.errors_comm: int | None = None
        self.texts: list[str] = []
        self.lock = threading.Lock()
        self.stop_event = threading.Event()
        self._pos: dict[int, tuple] = {}
        self._tgt: dict[int, tuple] = {}

    def heartbeat(self) -> None:
        self.ep.send(bytes(self.mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID,
                                                     0, 0, 0).pack(self.mav)), self.address)

    def run(self) -> None:
        next_hb = 0.0
        while not self.stop_event.is_set():
            now = time.monotonic()
            if now >= next_hb:
                self.heartbeat()
                next_hb = now + 0.5
            if not wait_readable([self.ep], 0.05):
                continue
            while (got := self.ep.recv()) is not None:
                wall = time.monotonic()
                for m in self.codec.parse(got[0]):
                    self._note(m, wall)

    def _note(self, m, wall: float) -> None:
        kind = m.get_type()
        if kind == "LOCAL_POSITION_NED":
            self._pos[m.time_boot_ms] = ((m.x, m.y, m.z), wall)
        elif kind == "POSITION_TARGET_LOCAL_NED":
            self._tgt[m.time_boot_ms] = (m.x, m.y, m.z)
        elif kind == "SYS_STATUS":
            with self.lock:
                self.errors_comm = m.errors_comm
        elif kind == "STATUSTEXT":
            with self.lock:
                self.texts.append(m.text)
        for ms in [t for t in self._pos if t in self._tgt]:
            (pos, at), tgt = self._pos.pop(ms), self._tgt.pop(ms)
            with self.lock:
                self.samples.append((at, ms, math.dist(pos, tgt)))
        if len(self._pos) > 100:
            self._pos.clear()

    def close(self) -> None:
        self.stop_event.set()
        self.join(timeout=2.0)
        self.ep.close()

    def since(self, wall: float) -> list[tuple[float, int, float]]:
        with self.lock:
            return [s for s in self.samples if s[0] >= wall]

    def wait_errors_comm(self, pred, timeout_s=WAIT_S) -> int:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                value = self.errors_comm
            if value is not None and pred(value):
                return value
            time.sleep(0.05)
        raise AssertionError(f"errors_comm {value} never satisfied the condition")

    def latest_ms(self) -> int:
        with self.lock:
            return self.samples[-1][1] if self.samples else 0

    def wait_sim_ms(self, ms: int, timeout_s=WAIT_S) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                if self.samples and self.samples[-1][1] >= ms:
                    return
            time.sleep(0.05)
        raise AssertionError(f"simulation time never reached {ms} ms")


@contextlib.contextmanager
def hovering_pair(data_dir, onboard: bool = True):
    """The seed in OFFBOARD at real time (--speed 1), with a Monitor on its offboard-API link,
    settled (tracking within 1 mm): (pair, monitor). ``onboard``: flying its onboard
    trajectory; else holding its start point for the ground station's targets (none come: an
    accepted target would move it)."""
    extra = ["--onboard-trajectory"] if onboard else []
    pair = Pair("seed", speed=1, plant_port=0, gcs_port=0, gcs_remote="none", duration_s=300.0,
                autopilot_extra=[*extra, "--no-log"], data_dir=str(data_dir), echo=False)
    mon = Monitor(pair.api_address)
    mon.start()
    try:
        mon.wait_sim_ms(SETTLED_MS)
        mon.wait_errors_comm(lambda v: True)
        yield pair, mon
    finally:
        mon.close()
        pair.stop()


@pytest.fixture(scope="module")
def hover(tmp_path_factory):
    """One hovering pair for the module's garbage cases."""
    with hovering_pair(tmp_path_factory.mktemp("bad_input")) as running:
        yield running


def gcs_frames() -> dict[str, bytes]:
    """One frame of each kind the garbage cases start from (system 255 -> vehicle 1)."""
    mav = M.MAVLink(None, srcSystem=ME_SYS, srcComponent=ME_COMP)
    hb = bytes(mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                    0).pack(mav))
    arm = bytes(mav.command_long_encode(VEHICLE_SYS, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                        0.0, 21196.0, 0, 0, 0, 0, 0).pack(mav))
    target = bytes(mav.set_position_target_local_ned_encode(
        0, VEHICLE_SYS, 1, M.MAV_FRAME_LOCAL_NED, POS_YAW_MASK, 5.0, 5.0, -10.0,
        NAN, NAN, NAN, NAN, NAN, NAN, 0.0, NAN).pack(mav))
    return {"heartbeat": hb, "disarm": arm, "target": target}


def mavlink1_frame() -> bytes:
    from pymavlink.dialects.v10 import common as M1
    mav1 = M1.MAVLink(None, srcSystem=ME_SYS, srcComponent=ME_COMP)
    return bytes(mav1.command_long_encode(VEHICLE_SYS, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                          0.0, 21196.0, 0, 0, 0, 0, 0).pack(mav1))


def garbage_cases() -> dict[str, list[bytes]]:
    """Datagrams the autopilot must drop (counting them) without effect: each case a list."""
    import random
    rng = random.Random(6)
    f = gcs_frames()
    bad_crc = bytearray(f["disarm"])
    bad_crc[-1] ^= 0x5A
    corrupt = bytearray(f["disarm"])
    corrupt[12] ^= 0xFF   # a payload byte: the CRC no longer matches
    oversized_frame = bytes([0xFD, 255, 0, 0, 0, ME_SYS, ME_COMP, 76, 0, 0]) + bytes(300)
    return {
        "random bytes": [rng.randbytes(rng.randrange(1, 300)) for _ in range(50)],
        "bad CRC": [bytes(bad_crc)] * 20,
        "corrupt payload": [bytes(corrupt)] * 20,
        "truncated": [f["disarm"][:n] for n in (1, 5, 10, 11, 20, len(f["disarm"]) - 1)],
        "oversized frame": [oversized_frame] * 5,
        "65 kB datagram": [rng.randbytes(65_000), b"\xfd" * 65_000,
                           f["disarm"][:-1] * (65_000 // len(f["disarm"]))],
        "zero length": [b""] * 20,
        "MAVLink 1": [mavlink1_frame()] * 20,
        "unknown id": [f["heartbeat"][:7] + (44444).to_bytes(3, "little")
                       + f["heartbeat"][10:]] * 5,
    }


def assert_alive(pair) -> None:
    for child in pair.children():
        assert child.proc.poll() is None, f"{child.name} exited with {child.proc.returncode}"


def max_error_since(mon: Monitor, wall: float, until_ms: int) -> tuple[float, int]:
    mon.wait_sim_ms(until_ms)
    samples = mon.since(wall)
    assert samples, "no telemetry during the window"
    return max(s[2] for s in samples), len(samples)


@pytest.mark.parametrize("case", list(garbage_cases()))
def test_garbage_datagrams_are_counted_and_change_nothing(hover, case):
    pair, mon = hover
    datagrams = garbage_cases()[case]
    errors_before = mon.wait_errors_comm(lambda v: True)
    start = time.monotonic()
    with self_socket() as sock:
        for d in datagrams:
            sock.sendto(d, pair.gcs_address)
        worst, n = max_error_since(mon, start, mon.latest_ms() + 1000)
    assert_alive(pair)
    assert worst < TRACK_LIMIT_M, f"{case}: tracking error {worst * 1e3:.3f} mm"
    with mon.lock:
        texts = list(mon.texts)
    assert not any("Disarm" in t or "disarm" in t for t in texts), texts
    if case != "unknown id":
        # every case but one is counted in the codec's rx_errors (SYS_STATUS errors_comm); an
        # unknown id is a well-formed frame: counted in server.ignored_types (unit test above)
        mon.wait_errors_comm(lambda v: v > errors_before, timeout_s=5.0)
    print(f"{case}: {len(datagrams)} datagrams, worst tracking error {worst * 1e3:.3f} mm "
          f"over {n} samples")


class self_socket:
    """A plain UDP socket of the test's own, closed on exit."""

    def __enter__(self) -> socket.socket:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        return self.sock

    def __exit__(self, *exc) -> None:
        self.sock.close()


FLOOD_S = 2.0
FLOOD_SENDERS = 4
FLOOD_RATE = 12_000  # paced: the 10,000/s with a margin (FLOOD_RATE=0 env: unpaced)
FLOOD_COUNT = round(FLOOD_RATE * FLOOD_S)   # every one is sent, however long it takes
FLOOD_MIN_RATE = 5_000
"""The premise, not the claim: the sender kept up a flood. It reached 11 940-11 995/s alone and
with three CPU hogs beside the pair on 2 cores; half the issue's 10 000/s is the floor."""

FLOOD_SCRIPT = r"""
import json, math, random, socket, sys, time
from pymavlink.dialects.v10 import common as M1
from pymavlink.dialects.v20 import common as M
host, port, count, senders = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
rate = float(sys.argv[5])  # datagrams per second; 0: as fast as the loop goes
nan = math.nan
rng = random.Random(10_000)
mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
mav1 = M1.MAVLink(None, srcSystem=255, srcComponent=190)
hb = bytes(mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(mav))
disarm = bytes(mav.command_long_encode(1, 1, 400, 0, 0.0, 21196.0, 0, 0, 0, 0, 0).pack(mav))
nan_target = bytes(mav.set_position_target_local_ned_encode(
    0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b0000_1001_1111_1000, nan, 0.0, -1.0,
    nan, nan, nan, nan, nan, nan, 0.0, nan).pack(mav))
other = bytes(mav.command_long_encode(2, 1, 400, 0, 0.0, 21196.0, 0, 0, 0, 0, 0).pack(mav))
v1 = bytes(mav1.command_long_encode(1, 1, 400, 0, 0.0, 21196.0, 0, 0, 0, 0, 0).pack(mav1))
bad_crc = disarm[:-1] + bytes([disarm[-1] ^ 1])
mix = [rng.randbytes(40), rng.randbytes(200), v1, bad_crc, hb, nan_target, other, b"",
       disarm[:15]]
socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(senders)]
sent = lost = 0
start = time.monotonic()
while sent < count:
    if rate and sent >= rate * (time.monotonic() - start):
        time.sleep(0.001)
        continue
    for _ in range(min(100, count - sent)):
        try:
            socks[sent % senders].sendto(mix[sent % len(mix)], (host, port))
        except OSError:
            lost += 1
        sent += 1
print(json.dumps({"sent": sent, "lost": lost, "seconds": time.monotonic() - start}))
"""
"""The flood, as a process of its own (so that it competes with the pair for the CPU as a
real sender would, and not with the test's listener for the GIL): ``senders`` sockets in turn,
``count`` datagrams at ``rate`` per second (0: as fast as the loop goes), a mix of random
bytes, MAVLink 1, bad-CRC and truncated frames, empty datagrams, ground-station HEARTBEATs, NaN
targets and commands for another system. Prints {"sent", "lost" (send errors), "seconds"}."""


@pytest.fixture
def fresh_hover(tmp_path):
    """As ``hover``, a pair of its own (the flood saturates SYS_STATUS errors_comm at 65535)."""
    with hovering_pair(tmp_path) as running:
        yield running


def cpu_s(pid: int) -> float:
    """CPU time (user + system) process ``pid`` has used, s (Linux /proc)."""
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def sim_speed(samples) -> float:
    """Simulated seconds per wall second over telemetry ``samples`` (wall, time_boot_ms, _)."""
    (w0, ms0, _), (w1, ms1, _) = samples[0], samples[-1]
    return (ms1 - ms0) / 1e3 / (w1 - w0)


def test_a_flood_of_datagrams_leaves_tracking_intact_and_the_loop_running(fresh_hover):
    import json
    import subprocess
    import sys
    pair, mon = fresh_hover
    errors_before = mon.wait_errors_comm(lambda v: True)
    ap = pair.autopilot.proc.pid
    quiet_start, cpu0 = time.monotonic(), cpu_s(ap)
    mon.wait_sim_ms(mon.latest_ms() + 1000)  # one simulated second before the flood
    quiet = mon.since(quiet_start)
    start, cpu1 = time.monotonic(), cpu_s(ap)
    proc = subprocess.run([sys.executable, "-c", FLOOD_SCRIPT, pair.gcs_address[0],
                           str(pair.gcs_address[1]), str(FLOOD_COUNT), str(FLOOD_SENDERS),
                           os.environ.get("FLOOD_RATE", str(FLOOD_RATE))],
                          capture_output=True, text=True, timeout=FLOOD_S + 60.0)
    end, cpu2 = time.monotonic(), cpu_s(ap)
    load_quiet, load_flood = (cpu1 - cpu0) / (start - quiet_start), (cpu2 - cpu1) / (end - start)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    during = [s for s in mon.since(start) if s[0] <= end]
    worst, _ = max_error_since(mon, start, mon.latest_ms() + 1000)
    assert_alive(pair)
    rate = out["sent"] / out["seconds"]
    sp_quiet = sim_speed(quiet)
    sp_flood = sim_speed(during) if len(during) > 1 else 0.0
    print(f"flood: {out['sent']} datagrams ({out['lost']} send errors) from {FLOOD_SENDERS} "
          f"sockets in {out['seconds']:.2f} s = {rate:.0f}/s; worst tracking error "
          f"{worst * 1e3:.3f} mm; loop rate (sim s per wall s) {sp_quiet:.3f} before, "
          f"{sp_flood:.3f} during; telemetry samples {len(quiet)} in 1 s before, "
          f"{len(during)} in {end - start:.2f} s during; autopilot CPU {load_quiet:.0%} before, "
          f"{load_flood:.0%} during")
    assert out["sent"] == FLOOD_COUNT and rate >= FLOOD_MIN_RATE
    assert worst < TRACK_LIMIT_M
    mon.wait_errors_comm(lambda v: v > errors_before, timeout_s=5.0)
    # The loop went on through the flood: its clock advanced while the datagrams came. Its
    # rate in wall time is the host's, not the autopilot's: 0.97-1.00 x real time alone
    # (1.00 before), 0.07-0.70 with three CPU hogs beside it (0.45-0.75 before), so no floor on
    # it holds on a loaded host; that the flood cannot starve the simulator link is the budget
    # of the next test.
    assert len(during) >= 2 and during[-1][1] > during[0][1], "the clock stood still"


def test_the_ground_station_link_is_read_at_most_64_datagrams_per_wake_up(tmp_path):
    """The autopilot's loop hands each wake-up's ground-station datagrams to the server 64 at
    most, then goes back to waiting on both links, so a flood never keeps a state from the
    plant waiting behind it. In-process: the process object on real sockets, its loop not
    running; 300 ground-station HEARTBEATs queued, one ``drain_link`` handles 64."""
    from autopilot import process as process_mod
    from autopilot.process import AutopilotProcess
    assert process_mod.GCS_DATAGRAMS_PER_WAKE == 64   # docs/RELIABILITY.md
    plant = UdpEndpoint()
    proc = AutopilotProcess(load_airframe("seed"), 0, plant.address, ("127.0.0.1", 0), None,
                            ("127.0.0.1", 0), None, 50, True, False, tmp_path, None)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        link = proc.links[0]
        mav = M.MAVLink(None, srcSystem=ME_SYS, srcComponent=ME_COMP)
        hb = bytes(mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                        0).pack(mav))
        for _ in range(300):
            sender.sendto(hb, link.endpoint.address)
        assert wait_readable([link.endpoint], WAIT_S)
        proc.drain_link(link)
        assert proc.server.received == 64
        left = 0
        while link.endpoint.recv() is not None:
            left += 1
        assert left == 300 - 64   # still queued for the next wake-up (loopback drops none)
    finally:
        sender.close()
        for link_ in proc.links:
            link_.endpoint.close()
        proc.sim.close()
        plant.close()


# --- over real UDP: refused commands and absurd targets at a vehicle that flies targets --------

COMMAND_WINDOW = 32   # commands in flight at once: a flood, yet within the socket's buffer
ABSURD_S = 1.5        # how long the absurd targets stream, at 50 Hz


@pytest.fixture(scope="module")
def holding(tmp_path_factory):
    """The seed in OFFBOARD holding its start point, waiting for targets (no onboard
    trajectory, so an accepted target would move it): (pair, monitor)."""
    with hovering_pair(tmp_path_factory.mktemp("holding"), onboard=False) as running:
        yield running


class Station:
    """A ground station of the test's own on the ground-station link: ``gcs_tools``' client
    (GCS HEARTBEATs, STATUSTEXT chunks joined) sending raw pymavlink frames, keeping every
    COMMAND_ACK and every STATUSTEXT with its arrival time (wall clock)."""

    def __init__(self, address) -> None:
        from gcs_tools.client import Vehicle
        host, port = address
        self.vehicle = Vehicle(f"udpout:{host}:{port}", echo=None)
        self.mav = M.MAVLink(None, srcSystem=ME_SYS, srcComponent=ME_COMP)
        self.acks: list = []
        self.texts: list[tuple[float, str]] = []

    def close(self) -> None:
        self.vehicle.close()

    def send(self, msg) -> None:
        self.vehicle.send(bytes(msg.pack(self.mav)))

    def poll(self, timeout_s: float) -> None:
        seen = len(self.vehicle.statustexts)
        for m in self.vehicle.pump(timeout_s):
            if m.get_type() == "COMMAND_ACK":
                self.acks.append(m)
        now = time.monotonic()
        self.texts += [(now, t) for t in self.vehicle.statustexts[seen:]]

    def texts_since(self, wall: float, needle: str = "") -> list[str]:
        return [t for at, t in self.texts if at >= wall and needle in t]

    def wait_text(self, needle: str, since: float, timeout_s: float = WAIT_S) -> str:
        deadline = time.monotonic() + timeout_s
        while not (found := self.texts_since(since, needle)):
            assert time.monotonic() < deadline, f"no STATUSTEXT with {needle!r}"
            self.poll(0.05)
        return found[0]

    def quiet_until_rationing_ends(self) -> None:
        """Listen until REJECT_TEXT_INTERVAL_S has passed since the last STATUSTEXT arrived
        (the vehicle sent it no later), so the next refusal of any reason is explained."""
        if self.texts:
            end = self.texts[-1][0] + REJECT_TEXT_INTERVAL_S
            while (left := end - time.monotonic()) > 0:
                self.poll(min(left, 0.05))

    def fresh_heartbeat(self):
        self.vehicle.heartbeat_msg = None
        self.vehicle.wait_heartbeat(WAIT_S)
        return self.vehicle.heartbeat_msg


def assert_still_holding_in_offboard(st: Station, mon: Monitor) -> None:
    hb = st.fresh_heartbeat()
    assert px4_modes.decode_custom_mode(hb.custom_mode) == FlightMode.OFFBOARD.value
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    with mon.lock:
        said = list(mon.texts)
    assert not any("ffboard" in t or "isarm" in t for t in said), said


def test_a_flood_of_bad_commands_gets_every_ack_and_a_bounded_number_of_statustexts(holding):
    """1500 refused commands (COMMAND_LONG and COMMAND_INT, unknown ids and a NaN arm), as fast
    as the vehicle answers: 1500 COMMAND_ACKs to the sender, every one counted, at most one
    STATUSTEXT per reason a second, and the vehicle holds its point."""
    pair, mon = holding
    st = Station(pair.gcs_address)
    try:
        st.vehicle.wait_heartbeat(WAIT_S)
        frames = [st.mav.command_long_encode(VEHICLE_SYS, 1, 31999, 0, *[0.0] * 7),
                  st.mav.command_int_encode(VEHICLE_SYS, 1, 0, 31998, 0, 0, 0, 0, 0, 0, 0, 0,
                                            0.0),
                  st.mav.command_long_encode(VEHICLE_SYS, 1, M.MAV_CMD_COMPONENT_ARM_DISARM,
                                             0, NAN, *[0.0] * 6)]
        n = 1500
        start = time.monotonic()
        deadline = start + WAIT_S
        sent = 0
        while len(st.acks) < n:
            assert time.monotonic() < deadline, f"{len(st.acks)} ACKs for {sent} commands"
            while sent < n and sent - len(st.acks) < COMMAND_WINDOW:
                st.send(frames[sent % len(frames)])
                sent += 1
            st.poll(0.05)
        flood_s = time.monotonic() - start
        st.poll(0.05)
        n_acks = len(st.acks)
        got = sorted((a.command, a.result) for a in st.acks)
        assert got == sorted([(31999, M.MAV_RESULT_UNSUPPORTED),
                              (31998, M.MAV_RESULT_UNSUPPORTED),
                              (M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_DENIED)] * (n // 3))
        assert all((a.target_system, a.target_component) == (ME_SYS, ME_COMP) for a in st.acks)
        during = st.texts_since(start)
        bound = 2 * (math.floor(flood_s / REJECT_TEXT_INTERVAL_S) + 1)  # two reasons
        assert 2 <= len(during) <= bound, during
        assert st.texts_since(start, "unsupported") and st.texts_since(start, "param1")
        # every one was counted: the next text of each reason carries its running count
        st.quiet_until_rationing_ends()
        probe = time.monotonic()
        st.send(st.mav.command_int_encode(VEHICLE_SYS, 1, 0, 31997, 0, 0, 0, 0, 0, 0, 0, 0, 0.0))
        st.send(frames[2])
        unknown = st.wait_text("unsupported", probe)
        arm = st.wait_text("param1", probe)
        assert f"({2 * n // 3 + 1} refused)" in unknown, unknown
        assert f"({n // 3 + 1} refused)" in arm, arm
        worst, samples = max_error_since(mon, start, mon.latest_ms() + 1000)
        assert_alive(pair)
        assert_still_holding_in_offboard(st, mon)
    finally:
        st.close()
    print(f"bad commands: {n} in {flood_s:.2f} s ({n / flood_s:.0f}/s), {n_acks} ACKs, "
          f"{len(during)} STATUSTEXTs during the flood (bound {bound}); then {unknown!r}, "
          f"{arm!r}; worst tracking error {worst * 1e3:.3f} mm over {samples} samples")
    assert worst < TRACK_LIMIT_M


def test_finite_but_absurd_targets_are_refused_over_udp_and_change_nothing(holding):
    """Every case of ABSURD_TARGETS in turn at 50 Hz for ABSURD_S, the geofence off: refused
    (no target accepted, so no offboard stream that could be lost), counted, explained at most
    once a second, and the vehicle holds its point within 1 mm."""
    pair, mon = holding
    st = Station(pair.gcs_address)
    try:
        st.vehicle.wait_heartbeat(WAIT_S)
        frames = []
        for case in ABSURD_TARGETS.values():
            f = dict(x=0.0, y=0.0, z=-1.0, vx=NAN, vy=NAN, vz=NAN, afx=NAN, afy=NAN, afz=NAN,
                     yaw=0.0, yaw_rate=NAN, mask=POS_YAW_MASK, frame=M.MAV_FRAME_LOCAL_NED)
            f.update(case)
            frames.append(st.mav.set_position_target_local_ned_encode(
                0, VEHICLE_SYS, 1, f["frame"], f["mask"], f["x"], f["y"], f["z"], f["vx"],
                f["vy"], f["vz"], f["afx"], f["afy"], f["afz"], f["yaw"], f["yaw_rate"]))
        start = next_send = time.monotonic()
        sent = 0
        while (now := time.monotonic()) < start + ABSURD_S:
            if now >= next_send:
                st.send(frames[sent % len(frames)])
                sent += 1
                next_send += 0.02
            st.poll(max(0.0, min(next_send - time.monotonic(), 0.02)))
        flood_s = time.monotonic() - start
        st.poll(0.05)
        during = st.texts_since(start, "Position target refused")
        assert 1 <= len(during) <= math.floor(flood_s / REJECT_TEXT_INTERVAL_S) + 1, during
        assert len(st.texts_since(start)) == len(during), st.texts_since(start)
        st.quiet_until_rationing_ends()
        probe = time.monotonic()
        st.send(frames[0])
        sent += 1
        text = st.wait_text("Position target refused", probe)
        assert f"({sent} refused)" in text, text   # every one counted
        worst, samples = max_error_since(mon, start, mon.latest_ms() + 1000)
        assert_alive(pair)
        assert_still_holding_in_offboard(st, mon)
    finally:
        st.close()
    print(f"absurd targets: {sent} in {flood_s:.2f} s, {len(during)} STATUSTEXTs during, then "
          f"{text!r}; worst tracking error {worst * 1e3:.3f} mm over {samples} samples")
    assert worst < TRACK_LIMIT_M
