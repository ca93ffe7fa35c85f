"""The ground station's selective parse (issue 17): ``gcs lissajous`` builds only the messages it
reads; what it tracks and returns is what the full parse gives, over a real UDP link."""

from __future__ import annotations

import time

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from autopilot.codec import Codec, _plain_frames, parse_fast, parse_fast_selected
from autopilot.udp import UdpEndpoint
from gcs_tools.client import TRACKED_MESSAGES, Vehicle

WAIT_S = 2.0


def _telemetry(codec: Codec, t_ms: int) -> bytes:
    """A datagram as the autopilot streams it: wanted and unwanted messages interleaved."""
    return (codec.encode_attitude_quaternion(t_ms, (0.0, 0.0, 0.0, 1.0), (0.1, 0.2, 0.3))
            + codec.encode_servo_output_raw(t_ms * 1000, (0.5, 0.5, 0.5, 0.5), True)
            + codec.encode_local_position_ned(t_ms, (1.0, 2.0, -3.0), (0.1, 0.0, 0.0))
            + codec.encode_heartbeat())


def test_selected_messages_are_parse_fasts_and_the_others_their_senders():
    codec = Codec(1, mavlink2.MAV_COMP_ID_AUTOPILOT1)
    data = _telemetry(codec, 1234)
    full = parse_fast(data)
    items = parse_fast_selected(data, TRACKED_MESSAGES)
    assert len(items) == len(full) == 4
    for msg, item in zip(full, items):
        if msg.get_msgId() in TRACKED_MESSAGES:
            assert item.to_dict() == msg.to_dict()
            assert item.get_msgbuf() == msg.get_msgbuf()
            assert item.get_header().__dict__ == msg.get_header().__dict__
        else:
            assert item == (1, mavlink2.MAV_COMP_ID_AUTOPILOT1)
    # what parse_fast refuses, so does it: a bad CRC in a frame it would skip, a cut frame
    servo_at = len(codec.encode_attitude_quaternion(0, (0.0, 0.0, 0.0, 1.0), (0.0,) * 3))
    bad = bytearray(data)
    bad[servo_at + 12] ^= 0xFF
    assert parse_fast(bytes(bad)) is None and parse_fast_selected(bytes(bad), TRACKED_MESSAGES) is None
    assert parse_fast_selected(data[:-3], TRACKED_MESSAGES) is None
    assert parse_fast_selected(b"", TRACKED_MESSAGES) is None


_DATAGRAM = _telemetry(Codec(1, mavlink2.MAV_COMP_ID_AUTOPILOT1), 1234)


@settings(max_examples=400, deadline=None)
@given(at=st.integers(0, len(_DATAGRAM) - 1), value=st.integers(0, 255),
       cut=st.integers(0, len(_DATAGRAM)), wanted=st.sets(st.sampled_from(sorted(
           TRACKED_MESSAGES | {mavlink2.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW}))))
def test_selected_parse_refuses_what_the_frame_checks_refuse(at, value, cut, wanted):
    """Any byte of a telemetry datagram changed, the datagram cut anywhere, any wanted set:
    the one-pass parse is None exactly where ``_plain_frames`` (parse_fast's checks) is None,
    and otherwise gives parse_fast's messages for the wanted ids, senders for the others."""
    data = bytearray(_DATAGRAM)
    data[at] = value
    data = bytes(data[:cut])
    items = parse_fast_selected(data, wanted)
    if _plain_frames(data) is None:
        assert items is None
        return
    full = parse_fast(data)
    if items is None:  # a wanted frame that does not decode (pymavlink's bad frame)
        assert full is None or any(m.get_msgId() in wanted for m in full)
        return
    assert full is not None and len(items) == len(full)
    for msg, item in zip(full, items):
        if msg.get_msgId() in wanted:
            assert item.get_msgbuf() == msg.get_msgbuf() and item.to_dict() == msg.to_dict()
        else:
            assert item == (msg.get_srcSystem(), msg.get_srcComponent())


def test_vehicle_with_wanted_tracks_the_same_and_hears_unwanted_frames():
    autopilot = UdpEndpoint("127.0.0.1", 0)
    codec = Codec(1, mavlink2.MAV_COMP_ID_AUTOPILOT1)
    vehicle = Vehicle(f"udpout:127.0.0.1:{autopilot.address[1]}", echo=None)
    try:
        vehicle.wanted = TRACKED_MESSAGES
        vehicle._next_heartbeat = time.monotonic() + 60.0  # nothing sent: the link is one way
        gcs_at = vehicle.endpoint.address

        def pump_until(predicate):
            deadline = time.monotonic() + WAIT_S
            got = []
            while not predicate(got) and time.monotonic() < deadline:
                got += vehicle.pump(0.05)
            return got

        autopilot.send(_telemetry(codec, 40), gcs_at)
        got = pump_until(lambda g: len(g) >= 3)
        assert sorted(m.get_msgId() for m in got) == sorted(
            [mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
             mavlink2.MAVLINK_MSG_ID_HEARTBEAT])  # SERVO_OUTPUT_RAW not built
        assert vehicle.vehicle_time_ms == 40 and vehicle.system_id == 1
        assert vehicle.local_position[:2] == (40, (1.0, 2.0, -3.0))  # float32 on the wire
        # a datagram of unwanted frames only still counts as the vehicle heard
        heard = vehicle.last_heard
        autopilot.send(codec.encode_servo_output_raw(60_000, (0.5,) * 4, True), gcs_at)
        assert pump_until(lambda g: vehicle.last_heard > heard) == []
        assert vehicle.last_heard > heard
        # a listener gets every message, as without ``wanted``
        seen = []
        vehicle.listeners.append(seen.append)
        autopilot.send(_telemetry(codec, 80), gcs_at)
        pump_until(lambda g: len(seen) >= 4)
        assert len(seen) == 4 and vehicle.vehicle_time_ms == 80
        # garbage still goes to the full parse and is counted
        errors = vehicle.codec.rx_errors
        vehicle.listeners.clear()
        autopilot.send(b"\xfd\x01garbage", gcs_at)
        deadline = time.monotonic() + WAIT_S
        while vehicle.codec.rx_errors == errors and time.monotonic() < deadline:
            vehicle.pump(0.05)
        assert vehicle.codec.rx_errors > errors
    finally:
        vehicle.close()
        autopilot.close()
