"""Property-based fuzzing of the message handling on both sides of the links (hypothesis).

Four targets, each bounded to a few seconds in the suite:

- ``Codec.parse`` (every datagram either process receives): random bytes, and valid frames
  mutated (bytes flipped, cut, repeated, glued to garbage). It never raises; intact frames
  come back exactly (message id, bytes, fields); every message returned is a MAVLink 2 frame.
- ``GroundStationServer.handle`` in-process (a fake endpoint captures what it sends): random
  well-formed messages of every type it handles, with random field values (NaN, ±inf, extreme
  integers, random names and addresses). It never raises, no handler fails inside
  (``rejected['handler error']`` stays absent: handle's own guard would hide it otherwise),
  every COMMAND_LONG / COMMAND_INT addressed to the vehicle gets exactly one COMMAND_ACK of
  that command (none when addressed elsewhere), and the commander still steps afterwards with
  a finite setpoint.
- the plant's actuator path: random HIL_ACTUATOR_CONTROLS through ``Codec.parse`` and
  ``Codec.decode_actuators`` never raise and give back what was sent (16 controls as float32,
  the stamp, the armed flag); ``Codec.decode_actuators_datagram`` (what ``sitl_plant.process``
  reads each step) gives the same, and None, never an exception, for a mutated one.
- the autopilot's state path: ``Codec.decode_state_datagram`` on flyable ODOMETRY (+ HIL_SENSOR),
  any frame, and their mutations is None or exactly ``parse`` + ``decode_odometry``.

A longer run for maintainers (same properties, more examples, no time limit per example)::

    FUZZ_EXAMPLES=100000 PYTHONPATH=. python -m pytest -q --timeout 0 tests/test_fuzz.py

``FUZZ_EXAMPLES`` sets ``max_examples`` of every property (default 400: about 1 s each, the
same examples every run, nothing written). With it set, the examples are fresh random ones each
run and hypothesis keeps the failing ones it finds in ``.hypothesis/`` and replays them first
(100,000 examples: roughly half an hour per property on one core).
"""

from __future__ import annotations

import dataclasses
import math
import os
import struct

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as M

from autopilot.codec import Codec
from autopilot.control.types import VehicleState

from test_bad_input import Bench

LONG_RUN = "FUZZ_EXAMPLES" in os.environ
EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "400"))
# the suite's run: a fixed sequence of examples (repeatable, no database written); a long run:
# fresh random examples every time, failures kept in .hypothesis/ and replayed first
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=not LONG_RUN,
                database=settings.default.database if LONG_RUN else None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

INT_RANGES = {"uint8_t": (0, 2**8 - 1), "int8_t": (-2**7, 2**7 - 1),
              "uint16_t": (0, 2**16 - 1), "int16_t": (-2**15, 2**15 - 1),
              "uint32_t": (0, 2**32 - 1), "int32_t": (-2**31, 2**31 - 1),
              "uint64_t": (0, 2**64 - 1), "int64_t": (-2**63, 2**63 - 1)}

# floats as MAVLink carries them: float32 (any, NaN and ±inf included) for "float"
FLOAT32 = st.floats(width=32, allow_nan=True, allow_infinity=True)
DOUBLE = st.floats(allow_nan=True, allow_infinity=True)


def field_strategy(ftype: str, length: int, name: str, overrides: dict):
    if name in overrides:
        return overrides[name]
    if ftype == "char":
        return st.binary(max_size=max(length, 1)).map(lambda b: b[:max(length, 1)])
    if ftype == "float":
        base = FLOAT32
    elif ftype == "double":
        base = DOUBLE
    else:
        lo, hi = INT_RANGES[ftype]
        base = st.integers(lo, hi)
    if length:
        return st.lists(base, min_size=length, max_size=length)
    return base


def message_strategy(msg_id: int, overrides: dict | None = None):
    """Any well-formed message of ``msg_id``: each field drawn over its whole wire type."""
    cls = M.mavlink_map[msg_id]
    overrides = overrides or {}
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))  # (wire order)
    fields = [field_strategy(t, lengths[name], name, overrides) for name, t in
              zip(cls.fieldnames, cls.fieldtypes)]
    return st.tuples(*fields).map(lambda values: cls(*values))


def pack(msg, sys_id=255, comp_id=190) -> bytes:
    mav = M.MAVLink(None, srcSystem=sys_id, srcComponent=comp_id)
    return bytes(msg.pack(mav))


# --- (a) Codec.parse -------------------------------------------------------------------------

SAMPLE_IDS = (M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_COMMAND_LONG,
              M.MAVLINK_MSG_ID_COMMAND_INT, M.MAVLINK_MSG_ID_PARAM_SET,
              M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED, M.MAVLINK_MSG_ID_ODOMETRY,
              M.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS, M.MAVLINK_MSG_ID_STATUSTEXT,
              M.MAVLINK_MSG_ID_TIMESYNC)
ANY_FRAME = st.sampled_from(SAMPLE_IDS).flatmap(message_strategy).map(pack)


def same_fields(a, b) -> bool:
    def norm(v):
        if isinstance(v, float):
            return "nan" if math.isnan(v) else v
        if isinstance(v, (list, tuple)):
            return [norm(x) for x in v]
        return v
    return all(norm(getattr(a, f)) == norm(getattr(b, f)) for f in a.get_fieldnames())


@FUZZ
@given(st.binary(max_size=2048))
def test_parse_never_raises_on_random_bytes(data):
    codec = Codec(1, 1)
    for msg in codec.parse(data):
        assert msg.get_msgbuf()[0] == M.PROTOCOL_MARKER_V2


@FUZZ
@given(st.lists(ANY_FRAME, min_size=1, max_size=4))
def test_intact_frames_round_trip(frames):
    codec = Codec(1, 1)
    reference = M.MAVLink(None)
    got = codec.parse(b"".join(frames))
    assert [bytes(m.get_msgbuf()) for m in got] == frames
    for frame, msg in zip(frames, got):
        [expected] = reference.parse_buffer(frame)
        assert msg.get_msgId() == expected.get_msgId() and same_fields(msg, expected)
    assert codec.rx_errors == 0


MUTATION = st.one_of(
    st.tuples(st.just("flip"), st.integers(0, 400), st.integers(1, 255)),
    st.tuples(st.just("cut"), st.integers(0, 400), st.just(0)),
    st.tuples(st.just("insert"), st.integers(0, 400), st.integers(0, 255)),
    st.tuples(st.just("repeat"), st.integers(0, 400), st.integers(2, 50)),
)


def mutate(frame: bytes, mutations) -> bytes:
    data = bytearray(frame)
    for kind, pos, arg in mutations:
        if not data:
            break
        i = pos % len(data)
        if kind == "flip":
            data[i] ^= arg
        elif kind == "cut":
            del data[i:]
        elif kind == "insert":
            data.insert(i, arg)
        else:
            data[:] = data * arg
    return bytes(data)


@FUZZ
@given(ANY_FRAME, st.lists(MUTATION, min_size=1, max_size=4), st.binary(max_size=40),
       st.binary(max_size=40))
def test_parse_never_raises_on_mutated_frames(frame, mutations, before, after):
    codec = Codec(1, 1)
    data = before + mutate(frame, mutations) + after
    msgs = codec.parse(data)
    for msg in msgs:
        assert msg.get_msgbuf()[0] == M.PROTOCOL_MARKER_V2
    if bytes(data) != frame and not msgs:
        assert codec.rx_errors >= 1 or not data  # dropped input is counted


# --- (b) GroundStationServer.handle ------------------------------------------------------------

ADDRESSES = st.sampled_from([1, 1, 1, 0, 2, 255])
COMPONENTS = st.sampled_from([1, 1, 0, 190])
KNOWN_COMMANDS = st.sampled_from([
    M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_NAV_TAKEOFF,
    M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_LOITER_UNLIM, M.MAV_CMD_REQUEST_MESSAGE,
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, M.MAV_CMD_GET_HOME_POSITION,
    M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_GET_MESSAGE_INTERVAL])
COMMANDS = st.one_of(KNOWN_COMMANDS, st.integers(0, 65535))
# a parameter value a handler looks at: small integers (message ids, modes, flags) as often as
# any float32
PARAM = st.one_of(FLOAT32, st.integers(-2, 300).map(float),
                  st.sampled_from([21196.0, 1.0, 0.0, -1.0,
                                   float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)]))
PARAM_NAMES = st.one_of(st.sampled_from([b"MIS_TAKEOFF_ALT", b"SMC_K1", b"COM_OBL_RC_ACT",
                                         b"GF_MAX_HOR_DIST", b"GF_MAX_VER_DIST", b"MAV_SYS_ID",
                                         b"SMC_ATT_LAW", b"NOPE"]),
                        st.binary(max_size=16))
ADDRESSED = {"target_system": ADDRESSES, "target_component": COMPONENTS}

HANDLED = st.one_of(
    message_strategy(M.MAVLINK_MSG_ID_COMMAND_LONG, {**ADDRESSED, "command": COMMANDS,
                                                     **{f"param{i}": PARAM for i in range(1, 8)}}),
    message_strategy(M.MAVLINK_MSG_ID_COMMAND_INT, {**ADDRESSED, "command": COMMANDS,
                                                    **{f"param{i}": PARAM for i in range(1, 5)},
                                                    "z": PARAM}),
    message_strategy(M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST, ADDRESSED),
    message_strategy(M.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
                     {**ADDRESSED, "param_id": PARAM_NAMES,
                      "param_index": st.one_of(st.integers(-2**15, 2**15 - 1),
                                               st.integers(-1, 40))}),
    message_strategy(M.MAVLINK_MSG_ID_PARAM_SET,
                     {**ADDRESSED, "param_id": PARAM_NAMES, "param_value": PARAM,
                      "param_type": st.sampled_from([M.MAV_PARAM_TYPE_REAL32,
                                                     M.MAV_PARAM_TYPE_INT32, 0, 255])}),
    message_strategy(M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST, ADDRESSED),
    message_strategy(M.MAVLINK_MSG_ID_MISSION_COUNT, ADDRESSED),
    message_strategy(M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL, ADDRESSED),
    message_strategy(M.MAVLINK_MSG_ID_TIMESYNC),
    message_strategy(M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
                     {**ADDRESSED, "coordinate_frame": st.sampled_from([1, 1, 8, 0, 7, 255]),
                      **{f: PARAM for f in ("x", "y", "z", "vx", "vy", "vz", "afx", "afy",
                                            "afz", "yaw", "yaw_rate")}}),
    message_strategy(M.MAVLINK_MSG_ID_HEARTBEAT),
    message_strategy(M.MAVLINK_MSG_ID_MANUAL_CONTROL),
)


def addressed_to_vehicle(msg) -> bool:
    return msg.target_system in (0, 1) and msg.target_component in (0, 1)


@FUZZ
@given(st.lists(HANDLED, min_size=1, max_size=8), st.booleans())
def test_handle_never_raises_and_acks_every_command_once(msgs, with_state):
    b = Bench()
    if with_state:  # a vehicle state: arming, takeoff and targets go further
        b.commander.update(0.0, VehicleState(), b.commander.hover_thrust_N)
    hover = b.commander.hover_thrust_N
    for i, msg in enumerate(msgs):
        replies = b.send(msg)
        acks = [m for m in replies if m.get_type() == "COMMAND_ACK"]
        if msg.get_type() in ("COMMAND_LONG", "COMMAND_INT"):
            expected = 1 if addressed_to_vehicle(msg) else 0
            assert len(acks) == expected, (msg, acks)
            assert all(a.command == msg.command for a in acks)
        else:
            assert acks == []
        assert "handler error" not in b.server.rejected, (msg, b.server.rejected)
        if with_state:
            sp = b.commander.update(0.002 * (i + 1), VehicleState(), hover)
            if sp is not None:
                values = (*sp.position_m, *sp.velocity_m_s, *sp.acceleration_m_s2)
                assert all(math.isfinite(v) for v in values), (msg, sp)


# --- (c) the plant's actuator decode path -----------------------------------------------------

CONTROLS = st.lists(FLOAT32, min_size=16, max_size=16)


@FUZZ
@given(st.integers(0, 2**64 - 1), CONTROLS, st.integers(0, 255), st.integers(0, 2**64 - 1),
       st.lists(MUTATION, max_size=2))
def test_actuator_messages_decode_as_sent_and_mutations_never_raise(stamp, controls, mode,
                                                                     flags, mutations):
    frame = pack(M.MAVLink_hil_actuator_controls_message(stamp, controls, mode, flags), 1, 1)
    plant = Codec(1, 200)
    [msg] = plant.parse(frame)
    got_stamp, got, armed = Codec.decode_actuators(msg)
    assert got_stamp == stamp and armed == bool(mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    sent32 = struct.unpack("<16f", struct.pack("<16f", *controls))
    assert [("nan" if math.isnan(x) else x) for x in got] == \
        [("nan" if math.isnan(x) else x) for x in sent32]
    for m in plant.parse(mutate(frame, mutations)):
        if m.get_msgId() == M.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
            _, values, _ = Codec.decode_actuators(m)
            assert len(values) == 16
    # the plant's per-step decoder: the same values, and None (never an exception) for any
    # mutation, or the same as the general path when the mutation left a valid frame
    assert same_decoded(Codec.decode_actuators_datagram(frame), Codec.decode_actuators(msg))
    mutated = mutate(frame, mutations)
    fast = Codec.decode_actuators_datagram(mutated)
    if fast is not None:
        [m] = plant.parse(mutated)
        assert same_decoded(fast, Codec.decode_actuators(m))


def same_decoded(a, b) -> bool:
    """Decoded tuples (and the dataclasses in them) equal, NaN equal to NaN."""
    def norm(v):
        if dataclasses.is_dataclass(v):
            return norm(dataclasses.astuple(v))
        if isinstance(v, float):
            return "nan" if math.isnan(v) else v
        if isinstance(v, (list, tuple)):
            return [norm(x) for x in v]
        return v
    return norm(a) == norm(b)


# ODOMETRY as the plant sends it (frames the autopilot flies on), and a HIL_SENSOR to follow
FLYABLE_ODOMETRY = message_strategy(M.MAVLINK_MSG_ID_ODOMETRY, {
    "frame_id": st.just(M.MAV_FRAME_LOCAL_NED),
    "child_frame_id": st.sampled_from([M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD])}).map(pack)
HIL_SENSOR = message_strategy(M.MAVLINK_MSG_ID_HIL_SENSOR).map(pack)


@FUZZ
@given(st.one_of(FLYABLE_ODOMETRY, ANY_FRAME), st.one_of(st.just(b""), HIL_SENSOR, ANY_FRAME),
       st.lists(MUTATION, max_size=2), st.booleans())
def test_the_state_decoder_never_raises_and_agrees_with_the_general_path(frame, second,
                                                                          mutations, mutated):
    """``decode_state_datagram`` (the autopilot's per-step decoder) on any datagram: None, or
    exactly what ``parse`` + ``decode_odometry`` give for its ODOMETRY."""
    data = frame + second
    if mutated:
        data = mutate(data, mutations)
    fast = Codec.decode_state_datagram(data)
    if fast is not None:
        msgs = Codec(1, 1).parse(data)
        assert msgs[0].get_msgId() == M.MAVLINK_MSG_ID_ODOMETRY
        assert same_decoded(fast, Codec.decode_odometry(msgs[0]))
