"""The MAVLink codec: round trips in our conventions, type_mask semantics, robust parsing."""

import math

import numpy as np
import pytest
from pymavlink.dialects.v10 import common as mavlink1
from pymavlink.dialects.v20 import common as mavlink2

from autopilot import codec as cd
from autopilot import quaternion as quat
from autopilot.codec import Codec
from autopilot.control.types import PositionSetpoint, VehicleState


def f32(values):
    return tuple(float(np.float32(v)) for v in values)


def one(codec, data):
    msgs = codec.parse(data)
    assert len(msgs) == 1, msgs
    return msgs[0]


@pytest.fixture
def plant():
    return Codec(1, 1)


@pytest.fixture
def autopilot():
    return Codec(1, 191)


STATE = VehicleState(position_m=(12.345678901, -3.3333333333, -10.1),
                     velocity_m_s=(0.123456789, -1.1, 2.7182818),
                     attitude=quat.from_euler_zyx(0.1, -0.2, 0.3),
                     body_rate_rad_s=(0.31415926535, -0.01, 1e-5))


def test_constants_match_mavlink():
    assert (cd.POSITION_IGNORE, cd.VELOCITY_IGNORE, cd.ACCEL_IGNORE) == (0b111, 0b111000,
                                                                          0b111000000)
    assert (cd.FORCE_SET, cd.YAW_IGNORE, cd.YAW_RATE_IGNORE) == (512, 1024, 2048)
    assert cd.HIL_SENSOR_ACCEL_GYRO == 0b111111


def test_quaternion_order_conversion():
    q = (0.1, 0.2, 0.3, 0.9)
    assert cd.xyzw_to_wxyz(q) == (0.9, 0.1, 0.2, 0.3)
    assert cd.wxyz_to_xyzw(cd.xyzw_to_wxyz(q)) == q


def test_odometry_round_trip(plant, autopilot):
    data = plant.encode_odometry(123_456_789_012, STATE)
    assert data[0] == 0xFD  # MAVLink 2
    msg = one(autopilot, data)
    assert msg.get_type() == "ODOMETRY"
    assert msg.frame_id == msg.child_frame_id == mavlink2.MAV_FRAME_LOCAL_NED
    assert list(msg.q) == pytest.approx([STATE.attitude[3], *STATE.attitude[:3]], abs=1e-7)
    assert math.isnan(msg.pose_covariance[0]) and math.isnan(msg.velocity_covariance[0])
    assert msg.get_srcSystem() == 1 and msg.get_srcComponent() == 1

    t_usec, state = Codec.decode_odometry(msg)
    assert t_usec == 123_456_789_012
    assert state.position_m == f32(STATE.position_m)
    assert state.velocity_m_s == f32(STATE.velocity_m_s)
    assert state.body_rate_rad_s == f32(STATE.body_rate_rad_s)
    assert state.attitude == pytest.approx(STATE.attitude, abs=1e-6)  # xyzw, not wxyz
    assert math.fsum(c * c for c in state.attitude) == pytest.approx(1.0, abs=1e-15)


def test_odometry_body_frame_velocity_is_rotated_to_ned(plant):
    mav = mavlink2.MAVLink(None, 1, 1)
    v_body = (1.0, 0.0, 0.0)
    att = quat.from_euler_zyx(0.0, 0.0, math.pi / 2)  # facing east
    msg = mav.odometry_encode(0, mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_BODY_FRD,
                              0, 0, 0, cd.xyzw_to_wxyz(att), *v_body, 0, 0, 0,
                              [math.nan] * 21, [math.nan] * 21)
    _, state = Codec.decode_odometry(one(plant, msg.pack(mav)))
    assert state.velocity_m_s == pytest.approx((0.0, 1.0, 0.0), abs=1e-6)


def test_sequence_number_advances(plant, autopilot):
    seqs = [one(autopilot, plant.encode_heartbeat()).get_seq() for _ in range(3)]
    assert seqs == [0, 1, 2]


def test_hil_sensor_round_trip(plant, autopilot):
    data = plant.encode_hil_sensor(42, (0.1, -0.2, -9.80665), (0.01, 0.02, -0.03))
    s = Codec.decode_hil_sensor(one(autopilot, data))
    assert s.time_usec == 42
    assert s.specific_force_m_s2 == f32((0.1, -0.2, -9.80665))
    assert s.body_rate_rad_s == f32((0.01, 0.02, -0.03))
    assert s.fields_updated == 0b111111


@pytest.mark.parametrize("armed", [True, False])
def test_actuators_round_trip(plant, autopilot, armed):
    data = autopilot.encode_actuators(7_000, (0.1, 0.25, 0.5, 1.0), armed)
    t_usec, controls, armed_out = Codec.decode_actuators(one(plant, data))
    assert t_usec == 7_000 and armed_out is armed
    assert controls == f32((0.1, 0.25, 0.5, 1.0)) + (0.0,) * 12
    with pytest.raises(ValueError):
        autopilot.encode_actuators(0, [0.0] * 17, armed)


# PX4 SITL's motor scaling: f (fraction of thrust_max) -> 1000 + 1000 f us; 900 us disarmed
ROTORS = (0.2943, 0.0, 1.0, 0.5005)


def test_motor_output_constants_and_scaling_are_px4_sitls():
    assert (cd.PWM_MIN_US, cd.PWM_MAX_US, cd.PWM_DISARMED_US) == (1000, 2000, 900)
    assert cd.rotor_pwm_us(0.0) == 1000.0 and cd.rotor_pwm_us(1.0) == 2000.0
    assert cd.rotor_pwm_us(0.25) == 1250.0 and cd.pwm_us_rotor_fraction(1250.0) == 0.25
    np.testing.assert_allclose(cd.pwm_us_rotor_fraction(cd.rotor_pwm_us(np.array(ROTORS))),
                               ROTORS, atol=1e-12)


@pytest.mark.parametrize("armed", [True, False])
def test_servo_output_raw_round_trip(plant, autopilot, armed):
    """Whole us, rounded half up (PX4's lroundf), saturated at 1000 and 2000; 900 on every
    rotor while disarmed; the channels after the rotors 0; time_usec the low 32 bits."""
    stamp = (1 << 32) + 123_456  # past the uint32's wrap (71.6 min)
    data = autopilot.encode_servo_output_raw(stamp, ROTORS + (-0.2, 1.3, math.nan), armed)
    t_usec, port, raw = Codec.decode_servo_output_raw(one(plant, data))
    assert (t_usec, port, len(raw)) == (123_456, 0, 16)
    if armed:  # 1294.3 -> 1294, 1500.5 -> 1501; -0.2 and 1.3 saturate; NaN: output disabled
        assert raw[:7] == (1294, 1000, 2000, 1501, 1000, 2000, 900)
    else:
        assert raw[:7] == (900,) * 7
    assert raw[7:] == (0,) * 9
    with pytest.raises(ValueError):
        autopilot.encode_servo_output_raw(0, [0.0] * 17, armed)


@pytest.mark.parametrize("armed", [True, False])
def test_actuator_output_status_round_trip(plant, autopilot, armed):
    """The same scaling as a float32, neither rounded nor saturated: a command beyond
    [0, thrust_max] shows beyond [1000, 2000] us; ``active`` = the rotors."""
    stamp = (1 << 32) + 123_456
    data = autopilot.encode_actuator_output_status(stamp, ROTORS + (-0.2, 1.3), armed)
    msg = one(plant, data)
    t_usec, values = Codec.decode_actuator_output_status(msg)
    assert t_usec == stamp and msg.active == 6 and list(msg.actuator[6:]) == [0.0] * 26
    want = [1000.0 + 1000.0 * f for f in ROTORS + (-0.2, 1.3)] if armed else [900.0] * 6
    assert values == f32(want)
    with pytest.raises(ValueError):
        autopilot.encode_actuator_output_status(0, [0.0] * 33, armed)


def test_motor_output_fast_encoders_match_pymavlink_and_sign_when_signing():
    fast, ref = Codec(1, 1), Codec(1, 1)
    for i in range(300):  # past the 8-bit sequence number's wrap
        rotors = (0.001 * i, 0.3, 1.0 - 0.002 * i, 0.5)
        armed = i % 3 != 0
        raw = ([min(2000, max(1000, math.floor(1000 + 1000 * f + 0.5))) for f in rotors]
               if armed else [900] * 4)
        assert fast.encode_servo_output_raw(1_000 * i, rotors, armed) == ref._pack(
            ref._mav.servo_output_raw_encode(1_000 * i, 0, *raw, 0, 0, 0, 0))
        values = [1000 + 1000 * f for f in rotors] if armed else [900.0] * 4
        assert fast.encode_actuator_output_status(1_000 * i, rotors, armed) == ref._pack(
            ref._mav.actuator_output_status_encode(1_000 * i, 4, values + [0.0] * 28))
    c = _signed_codec()
    for data in (c.encode_servo_output_raw(1, ROTORS, True),
                 c.encode_actuator_output_status(1, ROTORS, True)):
        assert data[2] == mavlink2.MAVLINK_IFLAG_SIGNED
        assert len(Codec(1, 1).parse(data)) == 1


FULL = PositionSetpoint(position_m=(1.5, -2.0, -10.0), velocity_m_s=(0.5, 0.25, -0.125),
                        acceleration_m_s2=(0.1, 0.2, 0.3), yaw_rad=0.7)


def test_full_position_target_round_trip(plant, autopilot):
    data = plant.encode_set_position_target_local_ned(1234, 1, 191, FULL)
    msg = one(autopilot, data)
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    t_ms, sp, mask, frame = Codec.decode_position_target(msg)
    assert (t_ms, mask, frame) == (1234, cd.YAW_RATE_IGNORE, mavlink2.MAV_FRAME_LOCAL_NED)
    assert sp.position_m == f32(FULL.position_m)
    assert sp.velocity_m_s == f32(FULL.velocity_m_s)
    assert sp.acceleration_m_s2 == f32(FULL.acceleration_m_s2)
    assert sp.yaw_rad == f32([FULL.yaw_rad])[0]


@pytest.mark.parametrize("telemetry", [False, True])
def test_position_only_mask_gives_nan(plant, autopilot, telemetry):
    mask = cd.VELOCITY_IGNORE | cd.ACCEL_IGNORE | cd.YAW_IGNORE | cd.YAW_RATE_IGNORE
    if telemetry:  # POSITION_TARGET_LOCAL_NED goes through the same decoder
        data = autopilot.encode_position_target_local_ned(5, FULL, type_mask=mask)
    else:
        data = plant.encode_set_position_target_local_ned(5, 1, 191, FULL, type_mask=mask)
    _, sp, mask_out, _ = Codec.decode_position_target(one(plant, data))
    assert mask_out == mask
    assert sp.position_m == f32(FULL.position_m)
    assert all(math.isnan(v) for v in (*sp.velocity_m_s, *sp.acceleration_m_s2, sp.yaw_rad))


def test_nan_fields_set_the_mask(plant, autopilot):
    sp_in = PositionSetpoint((1.0, 2.0, math.nan), (math.nan,) * 3, (0.0, 0.0, 0.0), math.nan)
    _, sp, mask, _ = Codec.decode_position_target(
        one(autopilot, plant.encode_set_position_target_local_ned(0, 1, 1, sp_in)))
    assert mask == (mavlink2.POSITION_TARGET_TYPEMASK_Z_IGNORE | cd.VELOCITY_IGNORE
                    | cd.YAW_IGNORE | cd.YAW_RATE_IGNORE)
    assert sp.position_m[:2] == (1.0, 2.0) and math.isnan(sp.position_m[2])
    assert sp.acceleration_m_s2 == (0.0, 0.0, 0.0)


def test_telemetry_round_trips(plant, autopilot):
    t, p, v = Codec.decode_local_position_ned(
        one(plant, autopilot.encode_local_position_ned(9, (1.1, 2.2, -3.3), (0.1, 0.0, -0.2))))
    assert (t, p, v) == (9, f32((1.1, 2.2, -3.3)), f32((0.1, 0.0, -0.2)))
    msg = one(plant, autopilot.encode_attitude_quaternion(10, STATE.attitude, (0.1, 0.2, 0.3)))
    assert msg.q1 == pytest.approx(STATE.attitude[3], abs=1e-7)  # scalar first on the wire
    t, att, rate = Codec.decode_attitude_quaternion(msg)
    assert t == 10 and att == pytest.approx(STATE.attitude, abs=1e-6)
    assert rate == f32((0.1, 0.2, 0.3))


def test_two_messages_in_one_datagram(plant, autopilot):
    data = plant.encode_odometry(1, STATE) + plant.encode_hil_sensor(2, (0, 0, -9.8), (0, 0, 0))
    msgs = autopilot.parse(data)
    assert [m.get_type() for m in msgs] == ["ODOMETRY", "HIL_SENSOR"]
    assert autopilot.rx_errors == 0


def test_parse_never_raises_on_corrupt_input(plant, autopilot):
    rng = np.random.default_rng(3)
    good = plant.encode_odometry(1, STATE)

    bad_crc = bytearray(good)
    bad_crc[12] ^= 0xFF  # a payload byte (the header is 10 bytes)
    assert autopilot.parse(bytes(bad_crc)) == []
    assert autopilot.rx_errors == 1

    mav1 = mavlink1.MAVLink(None, 1, 1)
    v1_frame = mav1.heartbeat_encode(2, 0, 0, 0, 4).pack(mav1)
    assert v1_frame[0] == 0xFE
    assert autopilot.parse(bytes(v1_frame)) == []  # valid, but our links are MAVLink 2 only
    assert autopilot.rx_errors == 2

    corrupt = [b"", good[:5], good[:-1], b"\xfd", b"\xfe\xff", b"\x00" * 40,
               bytes(rng.integers(0, 256, 300, dtype=np.uint8))]
    corrupt += [bytes(rng.integers(0, 256, n, dtype=np.uint8)) for n in range(1, 64)]
    for data in corrupt:
        assert autopilot.parse(data) == []
    assert autopilot.rx_errors > 2

    # a truncated frame does not swallow the next datagram
    errors = autopilot.rx_errors
    assert autopilot.parse(good[:20]) == []
    assert [m.get_type() for m in autopilot.parse(good)] == ["ODOMETRY"]
    assert autopilot.rx_errors == errors + 1


# --- the fast path (``codec.parse_fast`` and the fast encoders) against pymavlink's ------------

def _summary(msgs):
    return [(m.get_type(), bytes(m.get_msgbuf()), m.get_seq(), m.get_srcSystem(),
             m.get_srcComponent(), repr(m.to_dict())) for m in msgs]


def _signed_codec():
    c = Codec(1, 1)
    c._mav.signing.secret_key = bytes(range(32))
    c._mav.signing.sign_outgoing = True
    c._mav.signing.timestamp = 1
    return c


def _frame(msg_id, payload, crc_extra, incompat=0, seq=7):
    """A hand-built MAVLink 2 frame (CRC with ``crc_extra``)."""
    header = bytes((0xFD, len(payload), incompat, 0, seq, 1, 1, msg_id & 0xFF,
                    (msg_id >> 8) & 0xFF, msg_id >> 16))
    body = header + payload
    return body + cd._CRC.pack(cd.frame_crc(body[1:], crc_extra))


def _odd_datagrams(plant):
    good = plant.encode_odometry(1, STATE)
    hil = plant.encode_hil_sensor(2, (0.0, 0.0, -9.8), (0.1, 0.2, 0.3))
    bad_crc = bytearray(good)
    bad_crc[12] ^= 0xFF
    mav1 = mavlink1.MAVLink(None, 1, 1)
    v1 = bytes(mav1.heartbeat_encode(2, 0, 0, 0, 4).pack(mav1))
    signed = _signed_codec().encode_heartbeat()
    hb = mavlink2.MAVLink_heartbeat_message
    full_hb = hb.unpacker.pack(6, 8, 2, 0, 4, 3)  # last byte non-zero: nothing trimmed
    flagged = _frame(hb.id, full_hb, hb.crc_extra, incompat=0x02)
    unknown = _frame(60000, b"\x01\x02\x03", 0)
    too_long = _frame(hb.id, full_hb + b"\x05\x06", hb.crc_extra)  # extra bytes: cut off
    empty = _frame(hb.id, b"", hb.crc_extra)  # all zeros trimmed to nothing
    return {
        "plain": good + hil, "bad_crc": bytes(bad_crc), "bad_crc_second": hil + bytes(bad_crc),
        "v1": v1, "v2_then_v1": good + v1, "signed": signed, "good_then_signed": good + signed,
        "flagged": flagged, "unknown_id": unknown, "unknown_after_good": good + unknown,
        "truncated": good + hil[:-3], "short_header": good + b"\xfd\x05",
        "garbage": b"\x00\x01" + good,
        "trailing_garbage": good + b"\x55", "too_long": too_long, "empty_payload": empty,
        "empty": b"", "one_byte": b"\xfd",
    }


def test_fast_parse_is_pymavlink_parse_for_every_odd_datagram(plant):
    for name, data in _odd_datagrams(plant).items():
        fast, slow = Codec(1, 191), Codec(1, 191)
        got, want = fast.parse(data), slow._parse_slow(data)
        assert _summary(got) == _summary(want), name
        # one departure from pymavlink: an empty datagram is counted (pymavlink sees nothing)
        assert fast.rx_errors == slow.rx_errors + (name == "empty"), name


def test_fast_parse_takes_only_the_plain_case(plant):
    odd = _odd_datagrams(plant)
    assert [m.get_type() for m in cd.parse_fast(odd["plain"])] == ["ODOMETRY", "HIL_SENSOR"]
    assert [m.get_type() for m in cd.parse_fast(odd["too_long"])] == ["HEARTBEAT"]
    assert [m.get_type() for m in cd.parse_fast(odd["empty_payload"])] == ["HEARTBEAT"]
    for name in ("bad_crc", "bad_crc_second", "v1", "v2_then_v1", "signed", "good_then_signed",
                 "flagged", "unknown_id", "unknown_after_good", "truncated", "short_header",
                 "garbage", "trailing_garbage", "empty", "one_byte"):
        assert cd.parse_fast(odd[name]) is None, name


def test_fast_parse_restores_trimmed_zeros(plant, autopilot):
    """MAVLink 2 trims trailing zero bytes; the fast path pads them back as pymavlink does."""
    data = plant.encode_hil_sensor(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), sensor_id=0)
    assert len(data) < 12 + mavlink2.MAVLink_hil_sensor_message.unpacker.size
    (msg,) = autopilot.parse(data)
    assert (msg.time_usec, msg.xacc, msg.fields_updated, msg.id) == (0, 0.0, 0b111111, 0)
    assert _summary([msg]) == _summary(Codec(1, 1)._parse_slow(data))


def test_every_message_type_decodes_as_pymavlink_decodes_it():
    """Each message of the dialect, all fields zero (payload trimmed to one byte) and all
    fields 0x01 bytes: the fast path's generic layout against pymavlink's decode."""
    for msg_id, msgtype in mavlink2.mavlink_map.items():
        size = msgtype.unpacker.size
        for payload in (bytes(size), b"\x01" * size):
            trimmed = payload.rstrip(b"\x00") or payload[:1]
            data = _frame(msg_id, trimmed, msgtype.crc_extra)
            got = cd.parse_fast(data)
            want = Codec(1, 1)._parse_slow(data)
            assert got is not None and len(want) == 1, msgtype.msgname
            assert _summary(got) == _summary(want), msgtype.msgname


def test_fast_encoders_match_pymavlink_across_sequence_wrap():
    fast, ref = Codec(1, 1), Codec(1, 1)
    for i in range(300):  # past the 8-bit sequence number's wrap
        t = 2_000 * i
        att = quat.from_euler_zyx(0.001 * i, -0.002 * i, 0.003 * i)
        st = VehicleState((0.01 * i, -1e-3 * i, -2.5), (0.1, -0.2 * i, 0.0), att, (i, 0.0, -i))
        assert fast.encode_odometry(t, st) == ref._pack(ref._mav.odometry_encode(
            t, mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_LOCAL_NED, *st.position_m,
            cd.xyzw_to_wxyz(att), *st.velocity_m_s, *st.body_rate_rad_s,
            cd._UNKNOWN_COVARIANCE, cd._UNKNOWN_COVARIANCE, reset_counter=0,
            estimator_type=mavlink2.MAV_ESTIMATOR_TYPE_NAIVE, quality=100))
        assert fast.encode_hil_sensor(t, (0.0, 0.0, -i), st.body_rate_rad_s, i % 3) == \
            ref._pack(ref._mav.hil_sensor_encode(t, 0.0, 0.0, -i, *st.body_rate_rad_s, 0.0, 0.0,
                                                 0.0, 0.0, 0.0, 0.0, 0.0,
                                                 cd.HIL_SENSOR_ACCEL_GYRO, id=i % 3))
        controls = [0.001 * i, 0.0, 0.5, -0.25][:1 + i % 4]
        padded = [float(c) for c in controls] + [0.0] * (16 - len(controls))
        assert fast.encode_actuators(t, controls, i % 2 == 0, lockstep=i % 3 == 0) == \
            ref._pack(ref._mav.hil_actuator_controls_encode(
                t, padded, mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if i % 2 == 0 else 0,
                1 if i % 3 == 0 else 0))


def test_a_signing_codec_still_signs_the_fast_messages(autopilot):
    c = _signed_codec()
    for data in (c.encode_odometry(1, STATE), c.encode_hil_sensor(1, (0, 0, 0), (0, 0, 0)),
                 c.encode_actuators(1, (0.5,), True)):
        assert data[2] == mavlink2.MAVLINK_IFLAG_SIGNED
        assert len(data) == 12 + data[1] + mavlink2.MAVLINK_SIGNATURE_BLOCK_LEN
        assert len(autopilot.parse(data)) == 1  # unchecked signature: accepted, as before


def test_crc_implementations_agree():
    from pymavlink.dialects.v20.common import _x25crc_slow
    rng = np.random.default_rng(5)
    for n in (0, 1, 2, 17, 100, 255, 300):
        data = bytes(rng.integers(0, 256, n, dtype=np.uint8))
        want = _x25crc_slow(data).crc
        assert cd._mcrf4xx_python(data) == want
        assert cd._mcrf4xx(data, 0xFFFF) == want
        ref = _x25crc_slow(data)
        ref.accumulate(bytes((91,)))
        assert cd.frame_crc(data, 91) == ref.crc


# --- the per-step decoders (``decode_state_datagram``, ``decode_actuators_datagram``) ---------

def test_state_datagram_decodes_as_parse_and_decode_odometry(plant, autopilot):
    for i in range(50):
        att = quat.from_euler_zyx(0.05 * i, -0.01 * i, 0.02 * i)
        st = VehicleState((0.1 * i, -0.2, -1.0 - i), (0.01 * i, 0.5, -0.3), att, (i, -i, 0.5))
        data = plant.encode_odometry(2000 * i, st) + plant.encode_hil_sensor(
            2000 * i, (0.0, 0.0, -9.8), st.body_rate_rad_s)
        want = Codec.decode_odometry(autopilot.parse(data)[0])
        assert Codec.decode_state_datagram(data) == want
        assert Codec.decode_state_datagram(plant.encode_odometry(2000 * i, st)) == want


def test_state_datagram_refuses_what_the_general_path_must_handle(plant):
    odd = _odd_datagrams(plant)
    assert Codec.decode_state_datagram(odd["plain"]) is not None
    for name in ("bad_crc", "bad_crc_second", "v1", "v2_then_v1", "signed", "good_then_signed",
                 "flagged", "unknown_id", "unknown_after_good", "truncated", "short_header",
                 "garbage", "trailing_garbage", "empty", "one_byte", "too_long"):
        assert Codec.decode_state_datagram(odd[name]) is None, name
    good = plant.encode_odometry(1, STATE)
    assert Codec.decode_state_datagram(good + good) is None  # two states: the general path
    hb = plant.encode_heartbeat()
    assert Codec.decode_state_datagram(hb + good) is None
    assert Codec.decode_state_datagram(good + hb) is None
    # an ODOMETRY decode_odometry refuses: None here, the ValueError on the general path
    mav = plant._mav
    nan_q = plant._pack(mav.odometry_encode(
        1, mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_LOCAL_NED, 0.0, 0.0, 0.0,
        [math.nan, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, cd._UNKNOWN_COVARIANCE,
        cd._UNKNOWN_COVARIANCE))
    assert Codec.decode_state_datagram(nan_q) is None
    with pytest.raises(ValueError):
        Codec.decode_odometry(Codec(1, 1).parse(nan_q)[0])


def test_state_datagram_takes_every_odometry_decode_odometry_takes(plant, autopilot):
    """The one-pass decoder on what the plant never sends but the wire allows: a velocity in
    BODY_FRD, a payload trimmed of its trailing zeros, one longer than the message; and None
    for a damaged or flagged HIL_SENSOR behind a good ODOMETRY (the general path's)."""
    mav = plant._mav
    att = quat.from_euler_zyx(0.3, -0.2, 0.1)
    cov = cd._UNKNOWN_COVARIANCE
    hil = plant.encode_hil_sensor(1, (0.0, 0.0, -9.8), (0.1, 0.2, 0.3))
    cases = {
        "body_frd": plant._pack(mav.odometry_encode(
            7, mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_BODY_FRD, 1.0, 2.0, 3.0,
            list(cd.xyzw_to_wxyz(att)), 0.5, -0.25, 2.0, 0.1, 0.2, 0.3, cov, cov)),
        "trimmed": plant._pack(mav.odometry_encode(  # quality 0 ...: zeros cut off the wire
            8, mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_LOCAL_NED, 1.0, 2.0, 3.0,
            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0.0] * 21, [0.0] * 21,
            estimator_type=0, quality=0)),
    }
    odo = mavlink2.MAVLink_odometry_message
    full = odo.unpacker.pack(9, 1.0, 2.0, 3.0, 1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3, 0.0, 0.0,
                             0.0, *cov, *cov, mavlink2.MAV_FRAME_LOCAL_NED,
                             mavlink2.MAV_FRAME_LOCAL_NED, 0, 0, 100)
    cases["too_long"] = _frame(odo.id, full + b"\x05\x06", odo.crc_extra)
    assert len(cases["trimmed"]) < 12 + odo.unpacker.size < len(cases["too_long"])
    for name, data in cases.items():
        for tail in (b"", hil):
            want = Codec.decode_odometry(autopilot.parse(data + tail)[0])
            assert Codec.decode_state_datagram(data + tail) == want, name
    good = plant.encode_odometry(1, STATE)
    bad_hil = bytearray(hil)
    bad_hil[14] ^= 0xFF
    mag = plant._pack(mav.hil_sensor_encode(1, 0.0, 0.0, -9.8, 0.0, 0.0, 0.0, 0.2, 0.0, 0.4,
                                            0.0, 0.0, 0.0, 0.0, cd.HIL_SENSOR_ACCEL_GYRO
                                            | mavlink2.HIL_SENSOR_UPDATED_XMAG))
    # a HIL_SENSOR whose fields_updated is itself cut short on the wire (its high bytes zero):
    # nothing flagged is the plain datagram, a flag past accel and gyro is the sensor world's
    quiet = plant._pack(mav.hil_sensor_encode(1, 0.0, 0.0, -9.8, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                              0.0, 0.0, 0.0, 25.0, 0))
    warm = plant._pack(mav.hil_sensor_encode(1, 0.0, 0.0, -9.8, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                             0.0, 0.0, 0.0, 25.0,
                                             mavlink2.HIL_SENSOR_UPDATED_TEMPERATURE))
    assert len(quiet) < len(hil) < len(warm)  # every one trimmed into its flags
    assert Codec.decode_state_datagram(good + quiet) == Codec.decode_state_datagram(good)
    for name, data in (("bad_crc_hil", good + bytes(bad_hil)), ("mag", good + mag),
                       ("flag_trimmed", good + warm),
                       ("three", good + hil + hil), ("short_hil", good + hil[:-1]),
                       ("hil_then_byte", good + hil + b"\x00"),
                       ("wrong_frame", plant._pack(mav.odometry_encode(
                           1, mavlink2.MAV_FRAME_LOCAL_FRD, mavlink2.MAV_FRAME_LOCAL_NED,
                           0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                           cov, cov)))):
        assert Codec.decode_state_datagram(data) is None, name
    assert Codec.decode_state_datagram(good + hil) == Codec.decode_odometry(
        autopilot.parse(good)[0])


def test_four_rotor_actuators_are_pymavlinks_bytes():
    """The reply at every step (four controls, the rest padded) is the frame pymavlink packs,
    for every sign, NaN, infinity, subnormal and the armed and lockstep bits."""
    values = (0.0, -0.0, 1.0, -1.0, math.nan, math.inf, -math.inf, 1e-45, 3.4e38, 0.123456789)
    ours, ref = Codec(1, 1), Codec(1, 1)
    rng = np.random.default_rng(17)
    for i in range(400):
        controls = tuple(float(values[j]) for j in rng.integers(0, len(values), 4))
        armed, lockstep = bool(i & 1), bool(i & 2)
        stamp = (0, 1, 2000, 2**63 - 1)[i % 4]
        want = ref._pack(ref._mav.hil_actuator_controls_encode(
            stamp, list(controls) + [0.0] * 12,
            mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0,
            mavlink2.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP if lockstep else 0))
        assert ours.encode_actuators(stamp, controls, armed, lockstep=lockstep) == want, i


def test_actuators_datagram_decodes_as_parse_and_decode_actuators(plant, autopilot):
    for armed in (True, False):
        data = autopilot.encode_actuators(4000, (0.1, 0.2, 0.3, 0.4), armed, lockstep=True)
        want = Codec.decode_actuators(plant.parse(data)[0])
        assert Codec.decode_actuators_datagram(data) == want
    data = autopilot.encode_actuators(4000, (0.0,) * 4, False)  # zeros trimmed off the wire
    assert Codec.decode_actuators_datagram(data) == Codec.decode_actuators(plant.parse(data)[0])
    assert Codec.decode_actuators_datagram(data + data) is None
    assert Codec.decode_actuators_datagram(autopilot.encode_heartbeat()) is None
    assert Codec.decode_actuators_datagram(data[:-1]) is None
