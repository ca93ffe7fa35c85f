"""``Codec._pack_lean`` frames every message byte for byte as pymavlink's ``msg.pack`` does
(issue 17: the encoders' framing without pymavlink's Python CRC)."""

from __future__ import annotations

import math
import random

from pymavlink.dialects.v20 import common as mavlink2

from autopilot.codec import PX4_SITL_HOME, Codec, GeoPoint
from autopilot.control.types import PositionSetpoint


def _reference(codec: Codec, msg) -> bytes:
    """pymavlink's own framing with the codec's ids and sequence number (as ``Codec._pack``)."""
    frame = bytes(msg.pack(codec._mav))
    codec._mav.seq = (codec._mav.seq + 1) % 256
    return frame


def _random_fields(rng: random.Random, msgtype) -> list:
    """Constructor arguments of ``msgtype`` within its wire types, zeros and NaN included."""
    sample = msgtype.unpacker.unpack(bytes(msgtype.unpacker.size))
    lengths = msgtype.lengths
    out = []
    for name, order in zip(msgtype.fieldnames, msgtype.orders):
        tip, length = sum(lengths[:order]), lengths[order]
        fmt = msgtype.fieldtypes[msgtype.fieldnames.index(name)]

        def one():
            if fmt == "float":
                return rng.choice([0.0, -0.0, math.nan, rng.uniform(-1e6, 1e6)])
            if fmt == "double":
                return rng.choice([0.0, rng.uniform(-1e9, 1e9)])
            bits = {"uint8_t": 8, "int8_t": 8, "uint16_t": 16, "int16_t": 16, "uint32_t": 32,
                    "int32_t": 32, "uint64_t": 64, "int64_t": 64}[fmt.split("[")[0]]
            if fmt.startswith("u"):
                return rng.choice([0, rng.randrange(2 ** bits)])
            return rng.choice([0, rng.randrange(-2 ** (bits - 1), 2 ** (bits - 1))])
        if fmt == "char":
            out.append(bytes(rng.choice(b"abcXYZ_") for _ in range(rng.randrange(length + 1))))
        elif length > 1 or isinstance(sample[tip], bytes):
            out.append([one() for _ in range(length)])
        else:
            out.append(one())
    return out


def test_every_message_type_frames_as_pymavlink():
    rng = random.Random(17)
    lean, ref = Codec(3, 1), Codec(3, 1)
    checked = 0
    for msgtype in mavlink2.mavlink_map.values():
        fmts = [t.split("[")[0] for t in msgtype.fieldtypes]
        if not set(fmts) <= {"float", "double", "char", "uint8_t", "int8_t", "uint16_t",
                             "int16_t", "uint32_t", "int32_t", "uint64_t", "int64_t"}:
            continue
        for _ in range(4):
            fields = _random_fields(rng, msgtype)
            assert lean._pack_lean(msgtype(*fields)) == _reference(ref, msgtype(*fields)), \
                msgtype.msgname
            checked += 1
    assert checked > 400
    for _ in range(300):  # the sequence number wraps the same way
        msg = mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)
        assert lean._pack_lean(msg) == _reference(ref, msg)  # the message is left as it was


def test_encoders_match_pymavlink_framing():
    """The telemetry and target encoders that frame through ``_pack_lean``, against the same
    message framed by pymavlink."""
    lean = Codec(1, 1)
    rng = random.Random(5)
    for i in range(200):
        q = [rng.uniform(-1, 1) for _ in range(4)]
        norm = math.sqrt(sum(x * x for x in q))
        q = tuple(x / norm for x in q)
        w = tuple(rng.uniform(-3, 3) for _ in range(3))
        p = tuple(rng.uniform(-50, 50) for _ in range(3))
        v = tuple(rng.uniform(-5, 5) for _ in range(3))
        sp = PositionSetpoint(p, v, (math.nan, 0.0, 1.0), rng.uniform(-3, 3))
        home = GeoPoint(47.0, 8.0, 400.0) if i % 2 else PX4_SITL_HOME
        seq = lean._mav.seq
        for data in (lean.encode_attitude(i, q, w),
                     lean.encode_global_position_int(i, p, v, q, home),
                     lean.encode_attitude_target(i, q, w, 0.5),
                     lean.encode_set_position_target_local_ned(i, 1, 1, sp),
                     lean.encode_home_position(home, p, i),
                     lean.encode_sys_status(7, 0, 12000, 90, 0, i),
                     lean.encode_heartbeat()):
            msgs = Codec(9, 9).parse(data)
            assert len(msgs) == 1
            msg = msgs[0]
            assert msg.get_seq() == seq
            ref = Codec(1, 1)
            ref._mav.seq = seq
            assert data == bytes(msg.pack(ref._mav))  # rebuilt from its fields by pymavlink
            seq = (seq + 1) % 256


def test_signed_codec_keeps_pymavlink_framing():
    key = bytes(range(32))
    signed = Codec(1, 1, signing_key=key)
    data = signed.encode_attitude(5, (0.0, 0.0, 0.0, 1.0), (0.1, 0.2, 0.3))
    assert data[2] & mavlink2.MAVLINK_IFLAG_SIGNED
    msgs = Codec(9, 9, signing_key=key).parse(data)
    assert [m.get_type() for m in msgs] == ["ATTITUDE"]


def test_fast_encoders_equal_the_pymavlink_messages():
    """ATTITUDE, GLOBAL_POSITION_INT, ATTITUDE_TARGET and SET_POSITION_TARGET_LOCAL_NED packed
    in wire order equal pymavlink's encoding of the same fields (pymavlink's framing, ``_pack``)."""
    from autopilot import quaternion as quat
    from autopilot.codec import xyzw_to_wxyz
    fast, ref = Codec(2, 1), Codec(2, 1)
    mav = ref._mav
    rng = random.Random(11)
    for i in range(300):
        q = [rng.uniform(-1, 1) for _ in range(4)]
        norm = math.sqrt(sum(x * x for x in q))
        q = tuple(x / norm for x in q)
        w = tuple(rng.uniform(-3, 3) for _ in range(3))
        p = tuple(rng.uniform(-500, 500) for _ in range(3))
        v = tuple(rng.uniform(-400, 400) for _ in range(3))  # beyond int16 cm/s: clamped
        ms = rng.randrange(2 ** 32)
        roll, pitch, yaw = quat.to_euler_zyx(q)
        assert fast.encode_attitude(ms, q, w) == ref._pack(
            mav.attitude_encode(ms, roll, pitch, yaw, *w))
        home = PX4_SITL_HOME
        lat, lon, alt = home.to_global(p)
        heading = math.degrees(yaw) % 360.0

        def i16(x):
            return max(-32768, min(32767, round(x)))
        assert fast.encode_global_position_int(ms, p, v, q, home) == ref._pack(
            mav.global_position_int_encode(ms, round(lat * 1e7), round(lon * 1e7),
                                           round(alt * 1e3), round(-p[2] * 1e3),
                                           i16(v[0] * 100), i16(v[1] * 100), i16(v[2] * 100),
                                           int(round(heading * 100)) % 36000))
        thrust = rng.choice([0.0, rng.random()])
        assert fast.encode_attitude_target(ms, q, w, thrust) == ref._pack(
            mav.attitude_target_encode(ms, 0, list(xyzw_to_wxyz(q)), *w, thrust))
        a = (rng.choice([math.nan, 0.5]), 0.0, rng.uniform(-9, 9))
        sp = PositionSetpoint(p, v, a, rng.choice([math.nan, 1.0]))
        frame = rng.choice([mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_BODY_NED])
        mask = Codec.type_mask_of(sp)
        assert fast.encode_set_position_target_local_ned(ms, 7, 3, sp, coordinate_frame=frame) \
            == ref._pack(mav.set_position_target_local_ned_encode(
                ms, 7, 3, frame, mask, *Codec._target_fields(sp)))


def test_true_odometry_equals_encode_odometry():
    """The plant's lean ODOMETRY (the sensor world's first frame) against the codec's, random
    states, the sequence number wrapping; a signed codec takes the codec's own."""
    from autopilot.codec import encode_true_odometry
    from autopilot.control.types import VehicleState
    fast, ref = Codec(1, 0), Codec(1, 0)
    rng = random.Random(3)
    for i in range(600):
        q = [rng.uniform(-1, 1) for _ in range(4)]
        state = VehicleState(tuple(rng.uniform(-1e3, 1e3) for _ in range(3)),
                             tuple(rng.uniform(-50, 50) for _ in range(3)), tuple(q),
                             tuple(rng.choice([0.0, rng.uniform(-9, 9)]) for _ in range(3)))
        t = rng.randrange(2 ** 40)
        assert encode_true_odometry(fast, t, state) == ref.encode_odometry(t, state)
    signed = Codec(1, 0, signing_key=bytes(32))
    data = encode_true_odometry(signed, 5, VehicleState())
    assert data[2] & mavlink2.MAVLINK_IFLAG_SIGNED
