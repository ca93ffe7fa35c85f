"""The link codec: the one module through which every MAVLink message of the project is
encoded and decoded, and the only place where quaternion order is converted.

Wire format: MAVLink 2 (``pymavlink.dialects.v20.common``). Our conventions (see
``autopilot.quaternion`` and ``autopilot.control.types``): positions (m) and velocities (m/s) in
the local NED frame, body rates (rad/s) and specific force (m/s²) in the body FRD frame,
attitudes as scalar-LAST unit quaternions (x, y, z, w) body FRD -> NED. MAVLink carries
quaternions scalar-FIRST (w, x, y, z); ``xyzw_to_wxyz`` / ``wxyz_to_xyzw`` convert.

Precision: every float field of these messages is a float32 on the wire (24-bit significand:
about 1 µm at 10 m, 1e-7 relative). An encode -> ``parse`` -> decode round trip returns each
float as the float32 rounding of the input (a Python float holding that value); quaternions are
renormalised after decoding, so they come back unit-norm and within ~1e-7 of the input instead.
Timestamps (uint64 µs, uint32 ms) are exact. The integer fields quantise: HIL_GPS and
HIL_STATE_QUATERNION carry positions as degE7 (~1.1 cm north, ~0.75 cm east at PX4's home, 47°)
and mm (altitude), velocities as cm/s, HIL_GPS's accuracies as cm, HIL_STATE_QUATERNION's
acceleration as mG.

Decoders take messages returned by ``Codec.parse`` and return plain tuples of floats.
"""

from __future__ import annotations

import math
import operator
import struct
from collections.abc import Sequence
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from autopilot import quaternion as quat
from autopilot import signing
from autopilot.control.types import PositionSetpoint, VehicleState
from autopilot.estimation.samples import (BaroSample, GpsSample, ImuSample, MagSample,
                                          MocapSample, SensorFrame)
from autopilot.quaternion import Quat
from autopilot.vec import Vec3

# --- POSITION_TARGET_TYPEMASK bits (a set bit means "ignore this field") ------------------------
POSITION_IGNORE = (mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE
                   | mavlink2.POSITION_TARGET_TYPEMASK_Y_IGNORE
                   | mavlink2.POSITION_TARGET_TYPEMASK_Z_IGNORE)            # 0b111
VELOCITY_IGNORE = (mavlink2.POSITION_TARGET_TYPEMASK_VX_IGNORE
                   | mavlink2.POSITION_TARGET_TYPEMASK_VY_IGNORE
                   | mavlink2.POSITION_TARGET_TYPEMASK_VZ_IGNORE)           # 0b111000
ACCEL_IGNORE = (mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE
                | mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE
                | mavlink2.POSITION_TARGET_TYPEMASK_AZ_IGNORE)              # 0b111000000
FORCE_SET = mavlink2.POSITION_TARGET_TYPEMASK_FORCE_SET                     # 512: afx.. are forces
YAW_IGNORE = mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE                   # 1024
YAW_RATE_IGNORE = mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE         # 2048

# Per-axis ignore bits of position, velocity and acceleration, x y z order.
_POS_BITS = (mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE, mavlink2.POSITION_TARGET_TYPEMASK_Y_IGNORE,
             mavlink2.POSITION_TARGET_TYPEMASK_Z_IGNORE)
_VEL_BITS = (mavlink2.POSITION_TARGET_TYPEMASK_VX_IGNORE, mavlink2.POSITION_TARGET_TYPEMASK_VY_IGNORE,
             mavlink2.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
_ACC_BITS = (mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE, mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE,
             mavlink2.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
_SETPOINT_BITS = sum(_POS_BITS + _VEL_BITS + _ACC_BITS) | FORCE_SET
"""A type_mask without any of these uses position, velocity and acceleration whole."""

HIL_SENSOR_ACCEL_GYRO = (mavlink2.HIL_SENSOR_UPDATED_XACC | mavlink2.HIL_SENSOR_UPDATED_YACC
                         | mavlink2.HIL_SENSOR_UPDATED_ZACC | mavlink2.HIL_SENSOR_UPDATED_XGYRO
                         | mavlink2.HIL_SENSOR_UPDATED_YGYRO | mavlink2.HIL_SENSOR_UPDATED_ZGYRO)
# HIL_SENSOR_UPDATED_FLAGS of the other parts, as PX4's simulator_mavlink groups them
# (SensorSource: ACCEL 0b111, GYRO 0b111000, MAG 0b111000000, BARO 0b1101000000000): a part is
# taken only when all of its bits are set. An ImuSample is accel and gyro together.
HIL_SENSOR_IMU = HIL_SENSOR_ACCEL_GYRO                                     # 0b111111
HIL_SENSOR_MAG = (mavlink2.HIL_SENSOR_UPDATED_XMAG | mavlink2.HIL_SENSOR_UPDATED_YMAG
                  | mavlink2.HIL_SENSOR_UPDATED_ZMAG)                      # 0b111000000
HIL_SENSOR_BARO = (mavlink2.HIL_SENSOR_UPDATED_ABS_PRESSURE
                   | mavlink2.HIL_SENSOR_UPDATED_PRESSURE_ALT
                   | mavlink2.HIL_SENSOR_UPDATED_TEMPERATURE)              # 0b1101000000000

# ODOMETRY's estimator_type: a motion-capture pose (MOCAP where the dialect has it, as PX4's
# receiver routes MOCAP to vehicle_mocap_odometry) and the onboard estimate (AUTOPILOT: what
# PX4's ODOMETRY stream sends for its EKF2 output).
MOCAP_ESTIMATOR_TYPE = getattr(mavlink2, "MAV_ESTIMATOR_TYPE_MOCAP",
                               mavlink2.MAV_ESTIMATOR_TYPE_VISION)
ESTIMATE_ESTIMATOR_TYPE = getattr(mavlink2, "MAV_ESTIMATOR_TYPE_AUTOPILOT",
                                  mavlink2.MAV_ESTIMATOR_TYPE_NAIVE)
# ODOMETRY's covariances: the upper-right triangle of a 6x6 matrix, row-major (21 floats); the
# diagonal (x, y, z, roll, pitch, yaw variances; or vx .. yawspeed) sits at these indices.
COVARIANCE_DIAGONAL = (0, 6, 11, 15, 18, 20)
GRAVITY_M_S2 = 9.80665  # PX4's CONSTANTS_ONE_G: HIL_STATE_QUATERNION's mG
UINT16_UNKNOWN = 65535  # HIL_GPS eph, epv, vel, cog: "unknown"

HIL_ACTUATOR_CHANNELS = 16
_ODOMETRY = mavlink2.MAVLink_odometry_message
_HIL_SENSOR = mavlink2.MAVLink_hil_sensor_message
_HIL_GPS = mavlink2.MAVLink_hil_gps_message
_HIL_STATE_QUATERNION = mavlink2.MAVLink_hil_state_quaternion_message
_ESTIMATOR_STATUS = mavlink2.MAVLink_estimator_status_message
_HIL_ACTUATOR_CONTROLS = mavlink2.MAVLink_hil_actuator_controls_message
_LOCAL_POSITION_NED = mavlink2.MAVLink_local_position_ned_message
_ATTITUDE_QUATERNION = mavlink2.MAVLink_attitude_quaternion_message
_POSITION_TARGET_LOCAL_NED = mavlink2.MAVLink_position_target_local_ned_message
# issue 17, second round: the 10 Hz telemetry and the 50 Hz target, framed without pymavlink
_SET_POSITION_TARGET_LOCAL_NED = mavlink2.MAVLink_set_position_target_local_ned_message
_ATTITUDE = mavlink2.MAVLink_attitude_message
_GLOBAL_POSITION_INT = mavlink2.MAVLink_global_position_int_message
_ATTITUDE_TARGET = mavlink2.MAVLink_attitude_target_message
_DEBUG_VECT = mavlink2.MAVLink_debug_vect_message
_NAMED_VALUE_FLOAT = mavlink2.MAVLink_named_value_float_message
_SERVO_OUTPUT_RAW = mavlink2.MAVLink_servo_output_raw_message
_ACTUATOR_OUTPUT_STATUS = mavlink2.MAVLink_actuator_output_status_message
_NAN = math.nan

# --- the motors as PX4 SITL reports them (SERVO_OUTPUT_RAW, ACTUATOR_OUTPUT_STATUS) -------------
# PX4 SITL's output module (pwm_out_sim, parameter group PWM_MAIN) maps a motor's thrust command
# f in [0, 1] to [-1, 1] (FunctionMotors), then linearly onto [PWM_MAIN_MINn, PWM_MAIN_MAXn] =
# [1000, 2000] µs, rounded to whole µs and saturated at both ends (MixingOutput::
# output_limit_calc_single); disarmed, every output holds PWM_MAIN_DISn = 900 µs. The rotor
# order is PX4's quad X (``autopilot.mixer``): output 1 front right, 2 rear left, 3 front left,
# 4 rear right. Here f is the rotor command sent to the plant as a fraction of the vehicle's
# thrust_max_N (HIL_ACTUATOR_CONTROLS controls[0:4]).
PWM_MIN_US = 1000        # f = 0: zero thrust (PX4 SITL PWM_MAIN_MINn default)
PWM_MAX_US = 2000        # f = 1: thrust_max_N (PWM_MAIN_MAXn default)
PWM_DISARMED_US = 900    # disarmed (PWM_MAIN_DISn default)
SERVO_OUTPUT_CHANNELS = 16
ACTUATOR_OUTPUT_CHANNELS = 32
_UNKNOWN_COVARIANCE = (_NAN,) + (0.0,) * 20  # ODOMETRY: NaN first element = unknown


# --- the fast path's framing ---------------------------------------------------------------------
# pymavlink's parser walks a datagram through per-byte-state Python code and its encoder builds a
# message object per frame; at 500 Hz each way that is a good part of a lockstep step. The fast
# path below frames, checks and unpacks exactly as pymavlink does (same CRC, same field order,
# same objects) for the plain case, and hands anything else to pymavlink (see ``Codec.parse``).

_V2_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sys, comp, id
_V2_HEADER_LEN = 10
_CRC_LEN = 2
_CRC = struct.Struct("<H")


def _mcrf4xx_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0x8408 if crc & 1 else crc >> 1
        table.append(crc)
    return tuple(table)


_MCRF4XX_TABLE = _mcrf4xx_table()


def _mcrf4xx_python(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX (MAVLink's x25 checksum), table driven."""
    table = _MCRF4XX_TABLE
    for b in data:
        crc = (crc >> 8) ^ table[(crc ^ b) & 0xFF]
    return crc


try:  # the C implementation pymavlink itself uses when it is installed
    from fastcrc import crc16 as _fastcrc16
    _mcrf4xx = _fastcrc16.mcrf4xx
except Exception:  # noqa: BLE001 - optional accelerator
    _mcrf4xx = _mcrf4xx_python


def frame_crc(data: bytes, crc_extra: int) -> int:
    """A MAVLink frame's checksum: CRC-16/MCRF4XX over ``data`` (the frame after its magic byte,
    up to its CRC), then the message's CRC_EXTRA byte."""
    return _mcrf4xx(bytes((crc_extra,)), _mcrf4xx(data, 0xFFFF))


class _Layout:
    """How pymavlink's ``MAVLink.decode`` turns one message type's payload into its fields:
    the unpacked tuple's item (an int) or items (a slice: an array, as a list) per field, in
    ``fieldnames`` order, NUL-terminated strings stripped."""

    __slots__ = ("type", "crc_extra_byte", "unpacker", "size", "pick", "arrays", "strings")

    def __init__(self, msgtype) -> None:
        self.type = msgtype
        self.crc_extra_byte = bytes((msgtype.crc_extra,))
        self.unpacker = msgtype.unpacker
        self.size = msgtype.unpacker.size
        lengths = msgtype.lengths
        sample = msgtype.unpacker.unpack(bytes(self.size))  # the item types of the format
        if sum(lengths) == len(lengths):  # no arrays: field i is t[orders[i]]
            picks = list(msgtype.orders)
        else:  # decode's tip and length per field; a char array is one bytes item
            picks = []
            for order in msgtype.orders:
                tip, length = sum(lengths[:order]), lengths[order]
                single = length == 1 or isinstance(sample[tip], bytes)
                picks.append(tip if single else slice(tip, tip + length))
        # the fields as a tuple in one C call; arrays (tuples from their slice) become lists
        self.pick = (operator.itemgetter(*picks) if len(picks) > 1
                     else lambda t, k=picks[0]: (t[k],))
        self.arrays = tuple(i for i, p in enumerate(picks) if isinstance(p, slice))
        self.strings = any(isinstance(x, bytes) for x in sample)

    def fields(self, payload: bytes) -> list:
        """The constructor arguments, as pymavlink's decode builds them (may raise)."""
        out = list(self.pick(self.unpacker.unpack(payload)))
        for i in self.arrays:
            out[i] = list(out[i])
        if self.strings:
            out = [x.rstrip(b"\x00") if isinstance(x, bytes) else x for x in out]
        return out


_LAYOUTS: dict[int, _Layout | None] = {}


def _layout(msg_id: int) -> _Layout | None:
    if msg_id not in _LAYOUTS:
        msgtype = mavlink2.mavlink_map.get(msg_id)
        _LAYOUTS[msg_id] = None if msgtype is None else _Layout(msgtype)
    return _LAYOUTS[msg_id]


def _plain_frames(data: bytes) -> list[tuple[_Layout, int, bytes]] | None:
    """(layout, frame start, payload padded to the message's size) of each frame of a datagram
    made only of intact, unsigned MAVLink 2 frames of known messages; None for anything else
    (garbage, MAVLink 1, a signed or flagged frame, an unknown id, a bad CRC, a truncated
    frame, an empty datagram). The checks of ``parse_fast`` and of the fast decoders."""
    n = len(data)
    i = 0
    out = []
    layouts = _LAYOUTS
    crc16 = _mcrf4xx
    while i < n:
        if n - i < _V2_HEADER_LEN + _CRC_LEN or data[i] != mavlink2.PROTOCOL_MARKER_V2:
            return None
        mlen, incompat = data[i + 1], data[i + 2]
        end = i + _V2_HEADER_LEN + mlen + _CRC_LEN
        if incompat != 0 or end > n:
            return None
        msg_id = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        layout = layouts.get(msg_id) or _layout(msg_id)
        if layout is None:
            return None
        crc = data[end - 2] | data[end - 1] << 8
        if crc16(layout.crc_extra_byte, crc16(data[i + 1:end - 2], 0xFFFF)) != crc:
            return None  # (frame_crc, inlined)
        payload = data[i + _V2_HEADER_LEN:end - 2]
        size = layout.size
        if len(payload) < size:  # MAVLink 2 trims trailing zero bytes: restore them
            payload += bytes(size - len(payload))
        out.append((layout, i, payload[:size]))
        i = end
    return out or None


def parse_fast(data: bytes) -> list[mavlink2.MAVLink_message] | None:
    """The messages of a datagram made only of intact, unsigned MAVLink 2 frames of known
    messages, decoded exactly as pymavlink decodes them; None for anything else (see
    ``_plain_frames``): ``Codec.parse`` then gives the whole datagram to pymavlink."""
    frames = _plain_frames(data)
    if frames is None:
        return None
    out = []
    for layout, i, payload in frames:
        try:
            msg = layout.type(*layout.fields(payload))
        except Exception:  # noqa: BLE001 - pymavlink's decode calls this a bad frame
            return None
        magic, mlen, incompat, compat, seq, sys_id, comp_id, id_low, id_high = \
            _V2_HEADER.unpack_from(data, i)
        end = i + _V2_HEADER_LEN + mlen + _CRC_LEN
        msgbuf = bytearray(data[i:end])
        msg._signed = False
        msg._msgbuf = msgbuf
        msg._payload = msgbuf[6:-2]  # sic: what pymavlink's decode stores
        msg._crc = data[end - 2] | data[end - 1] << 8
        msg._header = mavlink2.MAVLink_header(id_low | id_high << 16, incompat, compat, mlen,
                                              seq, sys_id, comp_id)
        out.append(msg)
    return out


def xyzw_to_wxyz(q: Sequence[float]) -> tuple[float, float, float, float]:
    """Scalar-last (x, y, z, w), ours, -> scalar-first (w, x, y, z), MAVLink's."""
    return (float(q[3]), float(q[0]), float(q[1]), float(q[2]))


def wxyz_to_xyzw(q: Sequence[float]) -> Quat:
    """Scalar-first (w, x, y, z), MAVLink's, -> scalar-last (x, y, z, w), ours."""
    return (float(q[1]), float(q[2]), float(q[3]), float(q[0]))


def _vec3(v: Sequence[float]) -> Vec3:
    return (float(v[0]), float(v[1]), float(v[2]))


def _odometry(time_usec, frame_id, child_frame_id, x, y, z, q_wxyz, vx, vy, vz, rollspeed,
              pitchspeed, yawspeed) -> tuple[int, VehicleState]:
    """ODOMETRY's fields -> (time_usec, VehicleState); see ``Codec.decode_odometry``."""
    if frame_id != mavlink2.MAV_FRAME_LOCAL_NED:
        raise ValueError(f"ODOMETRY frame_id {frame_id} is not MAV_FRAME_LOCAL_NED")
    attitude = quat.normalize(wxyz_to_xyzw(q_wxyz))
    velocity = (float(vx), float(vy), float(vz))
    if child_frame_id == mavlink2.MAV_FRAME_BODY_FRD:
        velocity = quat.rotate(attitude, velocity)
    elif child_frame_id != mavlink2.MAV_FRAME_LOCAL_NED:
        raise ValueError(f"ODOMETRY child_frame_id {child_frame_id} not supported")
    return time_usec, VehicleState(
        position_m=(float(x), float(y), float(z)),
        velocity_m_s=velocity,
        attitude=attitude,
        body_rate_rad_s=(float(rollspeed), float(pitchspeed), float(yawspeed)))


def _round_int(x: float) -> int:
    return int(round(float(x)))


def _clamp_u16(x: float, top: int = 65535) -> int:
    return max(0, min(top, _round_int(x)))


def _cm_known(x_m: float) -> int:
    """A length or speed in m (m/s) -> uint16 cm (cm/s); non-finite -> 65535 ("unknown"), a
    finite value saturates at 65534 so that it never reads as unknown."""
    x = float(x_m)
    return _clamp_u16(x * 100.0, UINT16_UNKNOWN - 1) if math.isfinite(x) else UINT16_UNKNOWN


def _cm_m(x_cm: int) -> float:
    """uint16 cm -> m; 65535 ("unknown") -> NaN."""
    return _NAN if x_cm == UINT16_UNKNOWN else x_cm / 100.0


def covariance_21(diagonal: Sequence[float], off_diagonal: float = 0.0) -> tuple[float, ...]:
    """An ODOMETRY covariance (21 floats: the upper-right triangle of the 6x6 matrix,
    row-major) with ``diagonal`` (6,) on its diagonal (x, y, z, roll, pitch, yaw variances in
    m² and rad², or vx .. yawspeed in (m/s)² and (rad/s)²) and ``off_diagonal`` elsewhere (0.0:
    uncorrelated axes; PX4's ODOMETRY stream sends NaN there)."""
    if len(diagonal) != 6:
        raise ValueError(f"a 6x6 covariance has 6 diagonal elements, got {len(diagonal)}")
    out = [float(off_diagonal)] * 21
    for i, v in zip(COVARIANCE_DIAGONAL, diagonal):
        out[i] = float(v)
    return tuple(out)


def covariance_21_diagonal(covariance: Sequence[float]) -> tuple[float, ...]:
    """The diagonal (6,) of an ODOMETRY covariance (21 floats, see ``covariance_21``)."""
    return tuple(float(covariance[i]) for i in COVARIANCE_DIAGONAL)


def _sigma(a: float, b: float, c: float) -> float:
    """The 1σ (m or rad) of the largest of three variances: NaN when one is NaN (unknown);
    ValueError for a negative one."""
    if a != a or b != b or c != c:
        return _NAN
    if a < 0.0 or b < 0.0 or c < 0.0:
        raise ValueError(f"negative variance in {(a, b, c)}")
    return math.sqrt(max(a, b, c))


def _hil_sensor_parts(time_usec, xacc, yacc, zacc, xgyro, ygyro, zgyro, xmag, ymag, zmag,
                      abs_pressure, pressure_alt, temperature, fields_updated, imu_dt_s
                      ) -> tuple[ImuSample | None, MagSample | None, BaroSample | None]:
    """HIL_SENSOR's fields -> its parts; see ``Codec.decode_hil_sensor_frame``."""
    imu = mag = baro = None
    if fields_updated & HIL_SENSOR_IMU == HIL_SENSOR_IMU:
        imu = ImuSample(time_usec, (float(xacc), float(yacc), float(zacc)),
                        (float(xgyro), float(ygyro), float(zgyro)), float(imu_dt_s))
    if fields_updated & HIL_SENSOR_MAG == HIL_SENSOR_MAG:
        mag = MagSample(time_usec, (float(xmag), float(ymag), float(zmag)))
    if fields_updated & HIL_SENSOR_BARO == HIL_SENSOR_BARO:
        baro = BaroSample(time_usec, float(abs_pressure), float(pressure_alt),
                          float(temperature))
    return imu, mag, baro


def _hil_gps(time_usec, lat, lon, alt, eph, epv, vn, ve, vd, fix_type, satellites,
             home: "GeoPoint") -> GpsSample:
    """HIL_GPS's fields -> GpsSample; see ``Codec.decode_hil_gps``."""
    return GpsSample(time_usec, home.to_local(lat / 1e7, lon / 1e7, alt / 1e3),
                     (vn / 100.0, ve / 100.0, vd / 100.0), _cm_m(eph), _cm_m(epv),
                     fix_type, satellites)


def _mocap(time_usec, frame_id, x, y, z, q_wxyz, pose_covariance) -> MocapSample:
    """A motion-capture ODOMETRY's fields -> MocapSample; see ``Codec.decode_mocap_odometry``."""
    if frame_id != mavlink2.MAV_FRAME_LOCAL_FRD:
        raise ValueError(f"motion-capture ODOMETRY frame_id {frame_id} is not "
                         f"MAV_FRAME_LOCAL_FRD")
    c = pose_covariance
    return MocapSample(time_usec, (float(x), float(y), float(z)),
                       quat.normalize(wxyz_to_xyzw(q_wxyz)),
                       _sigma(c[0], c[6], c[11]), _sigma(c[15], c[18], c[20]))


_ODOMETRY_UNPACK = _ODOMETRY.unpacker.unpack
_HIL_SENSOR_UNPACK = _HIL_SENSOR.unpacker.unpack
_HIL_GPS_UNPACK = _HIL_GPS.unpacker.unpack
_FRAME_LOCAL_NED = mavlink2.MAV_FRAME_LOCAL_NED
_FRAME_LOCAL_FRD = mavlink2.MAV_FRAME_LOCAL_FRD
_FRAME_BODY_FRD = mavlink2.MAV_FRAME_BODY_FRD
# decode_state_datagram's constants: a MAVLink 2 frame's least length (header + CRC), the
# message ids as they sit in the header (3 bytes, little-endian), the CRC_EXTRA bytes, sizes
_FRAME_MIN = _V2_HEADER_LEN + _CRC_LEN
_MAGIC_V2 = mavlink2.PROTOCOL_MARKER_V2
_ODOMETRY_ID3 = _ODOMETRY.id.to_bytes(3, "little")
_HIL_SENSOR_ID3 = _HIL_SENSOR.id.to_bytes(3, "little")
_ODOMETRY_EXTRA = bytes((_ODOMETRY.crc_extra,))
_HIL_SENSOR_EXTRA = bytes((_HIL_SENSOR.crc_extra,))
_ODOMETRY_SIZE = _ODOMETRY.unpacker.size
_HIL_ACTUATOR_CONTROLS_4 = struct.Struct("<QQ4f48xB")  # time, flags, 4 controls, 12 x 0.0, mode
_HIL_ACTUATOR_CONTROLS_FRAME_4 = struct.Struct("<BBBBBBBHB" + _HIL_ACTUATOR_CONTROLS_4.format[1:])
_ODOMETRY_HEAD = struct.Struct("<Q13f")  # time_usec, x y z, q (w x y z), vx vy vz, rates
_HIL_SENSOR_SIZE = _HIL_SENSOR.unpacker.size


def _sim_parts(data: bytes) -> tuple | None:
    """The unpacked fields (wire order) of a sensor-world datagram's parts: (truth ODOMETRY,
    HIL_SENSOR, HIL_GPS, motion-capture ODOMETRY), None for a part not sent; None for a
    datagram ``Codec.decode_sim_datagram`` does not take (see there)."""
    frames = _plain_frames(data)
    if frames is None or len(frames) > 4:
        return None
    truth = sensor = gps = mocap = None
    for layout, _, payload in frames:
        msgtype = layout.type
        if msgtype is _ODOMETRY:
            f = _ODOMETRY_UNPACK(payload)
            frame_id = f[56]
            if frame_id == _FRAME_LOCAL_NED and truth is None:
                truth = f
            elif frame_id == _FRAME_LOCAL_FRD and mocap is None:
                mocap = f
            else:
                return None
        elif msgtype is _HIL_SENSOR and sensor is None:
            sensor = _HIL_SENSOR_UNPACK(payload)
        elif msgtype is _HIL_GPS and gps is None:
            gps = _HIL_GPS_UNPACK(payload)
        else:
            return None
    return truth, sensor, gps, mocap


def _sim_decode(parts: tuple, imu_dt_s: float, home: "GeoPoint"
                ) -> tuple[int | None, VehicleState | None, SensorFrame]:
    """``_sim_parts``' fields -> (stamp or None, truth or None, SensorFrame), through the same
    helpers as the message decoders (wire orders: see ``encode_odometry``, ``encode_sensor_frame``,
    ``encode_hil_gps``). Raises ValueError as they do."""
    t, s, g, m = parts
    state = None if t is None else _odometry(t[0], t[56], t[57], t[1], t[2], t[3], t[4:8], t[8],
                                             t[9], t[10], t[11], t[12], t[13])[1]
    if s is None:
        imu = mag = baro = None
    else:  # time, acc 3, gyro 3, mag 3, abs_pressure, diff_pressure, pressure_alt, temp, flags
        imu, mag, baro = _hil_sensor_parts(s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], s[8],
                                           s[9], s[10], s[12], s[13], s[14], imu_dt_s)
    # HIL_GPS: time, lat, lon, alt, eph, epv, vel, vn, ve, vd, cog, fix_type, satellites, ...
    gps = None if g is None else _hil_gps(g[0], g[1], g[2], g[3], g[4], g[5], g[7], g[8], g[9],
                                          g[11], g[12], home)
    mocap = None if m is None else _mocap(m[0], m[56], m[1], m[2], m[3], m[4:8], m[14:35])
    stamp = s[0] if s is not None else (None if t is None else t[0])
    return stamp, state, SensorFrame(imu, mag, baro, gps, mocap)


@dataclass(frozen=True, slots=True)
class GeoPoint:
    """The local NED frame's origin on the WGS84 ellipsoid: latitude, longitude (deg), AMSL (m).

    ``to_global`` maps a local NED position to (lat deg, lon deg, alt m AMSL) with the
    equirectangular approximation PX4's map_projection uses near its origin (error below 1 mm
    within 100 m); ``to_local`` is its exact inverse (the same approximation, solved for the
    position: ``to_local(*to_global(p)) == p`` to rounding, below 1e-9 m within 1 km).
    """

    lat_deg: float
    lon_deg: float
    alt_m: float
    EARTH_RADIUS_M = 6371000.0

    def to_global(self, position_m: Sequence[float]) -> tuple[float, float, float]:
        north, east, down = float(position_m[0]), float(position_m[1]), float(position_m[2])
        r = self.EARTH_RADIUS_M
        lat = self.lat_deg + math.degrees(north / r)
        lon = self.lon_deg + math.degrees(east / (r * math.cos(math.radians(self.lat_deg))))
        return lat, lon, self.alt_m - down

    def to_local(self, lat_deg: float, lon_deg: float, alt_m: float
                 ) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt m AMSL) -> the local NED position (north, east, down) in m
        around this origin: the inverse of ``to_global``."""
        r = self.EARTH_RADIUS_M
        north = math.radians(float(lat_deg) - self.lat_deg) * r
        east = math.radians(float(lon_deg) - self.lon_deg) * (
            r * math.cos(math.radians(self.lat_deg)))
        return north, east, self.alt_m - float(alt_m)


# PX4 SITL's default home (Zurich airfield, PX4_HOME_LAT/LON/ALT).
PX4_SITL_HOME = GeoPoint(47.397742, 8.545594, 488.0)

TRUTH_POSITION_NAME = "GT_POS"
"""DEBUG_VECT name of the ground-truth position (NED, m, float32) the autopilot sends beside
HIL_STATE_QUATERNION (whose degE7 is 1.1 cm) when it flies on its estimator."""


@dataclass(frozen=True, slots=True)
class HilSensor:
    """A decoded HIL_SENSOR: IMU sample at ``time_usec``.

    specific_force_m_s2 : (3,) FRD, accelerometer reading (non-gravitational acceleration)
    body_rate_rad_s : (3,) FRD, gyro reading
    fields_updated : HIL_SENSOR_UPDATED_FLAGS bitmap as received
    """

    time_usec: int
    specific_force_m_s2: Vec3
    body_rate_rad_s: Vec3
    fields_updated: int


class Codec:
    """Encoder/decoder for one MAVLink 2 endpoint (system_id, component_id).

    Encoding uses one ``MAVLink`` object whose sequence number advances by one per encoded
    frame. Decoding uses a separate robust parser, fed one UDP datagram at a time by ``parse``.
    ``rx_errors`` counts receive error events (a run of bad prefix bytes, bad CRC, unknown id,
    truncated frame, MAVLink 1 frame, any parser exception): one datagram can add several.

    signing_key : a 32-byte MAVLink 2 signing key (``autopilot.signing``): every frame encoded
    is then signed (link id ``link_id``, timestamps from the wall clock in 10 µs units since
    2015, strictly increasing) and the fast unsigned encoders are bypassed. None (the default):
    unsigned, byte for byte as without this option. ``parse`` never checks signatures: it
    returns signed frames (whole, signature block included, in ``get_msgbuf()``) and
    ``autopilot.signing.SigningGate`` decides on them.
    """

    def __init__(self, system_id: int, component_id: int, signing_key: bytes | None = None,
                 link_id: int = 0) -> None:
        self.system_id = system_id
        self.component_id = component_id
        self._mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._parser = mavlink2.MAVLink(None)
        self._parser.robust_parsing = True
        self.rx_errors = 0
        self.signing_key = signing_key
        if signing_key is not None:
            if len(signing_key) != 32:
                raise ValueError("a MAVLink signing key is 32 bytes")
            sign = self._mav.signing
            sign.secret_key = bytes(signing_key)
            sign.sign_outgoing = True
            sign.link_id = link_id
            sign.timestamp = signing.timestamp_now()

    # --- framing -------------------------------------------------------------------------------

    def _pack(self, msg: mavlink2.MAVLink_message) -> bytes:
        if self.signing_key is not None:  # keep the signing clock on the wall clock, monotonic
            sign = self._mav.signing
            sign.timestamp = max(sign.timestamp, signing.timestamp_now())
        frame = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        return bytes(frame)

    def _pack_lean(self, msg: mavlink2.MAVLink_message) -> bytes:
        """``_pack``, byte for byte, without pymavlink's framing: the payload as the message's
        own ``pack`` builds it (its struct call), framed by ``_pack_payload`` (the CRC in C).
        Signed links take ``_pack`` (issue 17: the telemetry and target encoders)."""
        if self._mav.signing.sign_outgoing:
            return self._pack(msg)
        msg._pack = _payload_only  # the generated pack() ends in self._pack(mav, extra, payload)
        try:
            payload = msg.pack(self._mav)
        finally:
            del msg._pack  # the message stays pymavlink's
        return self._pack_payload(type(msg), payload)  # its type: a field may be named "id"

    def _pack_payload(self, msgtype, payload: bytes) -> bytes:
        """Frame ``payload`` (``msgtype.unpacker.pack`` of the fields in wire order) as
        ``msg.pack`` and ``_pack`` do: trailing zeros trimmed (one byte kept), header with this
        endpoint's ids and sequence number, CRC with the message's CRC_EXTRA. Unsigned only
        (callers check ``_plain``)."""
        mav = self._mav
        plen = len(payload.rstrip(b"\x00")) or min(1, len(payload))
        msg_id = msgtype.id
        frame = _V2_HEADER.pack(mavlink2.PROTOCOL_MARKER_V2, plen, 0, 0, mav.seq, mav.srcSystem,
                                mav.srcComponent, msg_id & 0xFFFF, msg_id >> 16) + payload[:plen]
        mav.seq = (mav.seq + 1) % 256
        return frame + _CRC.pack(frame_crc(frame[1:], msgtype.crc_extra))

    def _plain(self) -> bool:
        """Frames go out unsigned (the fast encoders apply)."""
        return not self._mav.signing.sign_outgoing

    def parse(self, data: bytes) -> list[mavlink2.MAVLink_message]:
        """The valid MAVLink 2 messages of one datagram, in order. Never raises.

        Each datagram is parsed on its own: bytes of a frame left incomplete at its end are
        discarded (counted as an error), so they cannot corrupt the next datagram. Bad data
        (garbage, bad CRC) and MAVLink 1 frames, and empty datagrams, are counted in
        ``rx_errors`` and dropped. A well-formed frame of a message id this dialect does not
        know is returned (as pymavlink's UNKNOWN_<id>) for the caller to count.

        A datagram of intact, unsigned frames of known messages (every datagram of a healthy
        link) takes ``parse_fast``; any other goes whole through pymavlink's parser, so what is
        returned and counted is pymavlink's in every case.
        """
        data = bytes(data)
        if not data:  # a zero-length datagram: nothing to parse, but not nothing to count
            self.rx_errors += 1
            return []
        try:
            fast = parse_fast(data)
        except Exception:  # noqa: BLE001 - never trust the fast path with the odd case
            fast = None
        if fast is not None:
            return fast
        return self._parse_slow(data)

    def _parse_slow(self, data: bytes) -> list[mavlink2.MAVLink_message]:
        p = self._parser
        out: list[mavlink2.MAVLink_message] = []
        try:
            for msg in p.parse_buffer(data) or ():
                if msg.get_type() == "BAD_DATA":
                    self.rx_errors += 1
                elif msg.get_msgbuf()[0] != mavlink2.PROTOCOL_MARKER_V2:
                    self.rx_errors += 1  # MAVLink 1: this project's links are MAVLink 2 only
                else:
                    out.append(msg)
            if p.buf_len() > 0:
                self.rx_errors += 1  # truncated frame at the end of the datagram
        except Exception:  # noqa: BLE001 - network input must never take the process down
            self.rx_errors += 1
        finally:
            if p.buf_len() > 0:
                p.buf = bytearray()
                p.buf_index = 0
                p.expected_length = mavlink2.HEADER_LEN_V1 + 2
        return out

    # --- HEARTBEAT -----------------------------------------------------------------------------

    def encode_heartbeat(self, type: int = mavlink2.MAV_TYPE_QUADROTOR,
                         autopilot: int = mavlink2.MAV_AUTOPILOT_GENERIC, base_mode: int = 0,
                         custom_mode: int = 0,
                         system_status: int = mavlink2.MAV_STATE_ACTIVE) -> bytes:
        """HEARTBEAT (#0). base_mode: MAV_MODE_FLAG bits; system_status: MAV_STATE."""
        return self._pack_lean(self._mav.heartbeat_encode(type, autopilot, base_mode, custom_mode,
                                                          system_status))

    # --- ODOMETRY: the plant's state for the autopilot -----------------------------------------

    def encode_odometry(self, time_usec: int, state) -> bytes:
        """ODOMETRY (#331) from a ``VehicleState``/``PlantState``-like ``state``.

        state.position_m (3,) NED, state.velocity_m_s (3,) NED, state.attitude (x, y, z, w)
        body FRD -> NED, state.body_rate_rad_s (3,) FRD.

        Frames: ``frame_id`` is the frame of the pose, ``child_frame_id`` the frame of the
        linear velocity (the field doc: "Coordinate frame of reference for the velocity in
        free space (twist) data", as in ROS REP 147). We send the velocity in NED, so
        ``frame_id = child_frame_id = MAV_FRAME_LOCAL_NED``; sending NED velocity labelled
        BODY_FRD would be a lie. q (w, x, y, z) rotates body FRD to NED. rollspeed, pitchspeed,
        yawspeed are the body rates about the FRD axes (roll/pitch/yaw rates are body-axis
        rates by MAVLink convention, as in ATTITUDE). Covariances unknown (NaN first element),
        reset_counter 0, estimator MAV_ESTIMATOR_TYPE_NAIVE (ground truth), quality 100.
        """
        p, v, w = state.position_m, state.velocity_m_s, state.body_rate_rad_s
        if self._plain():
            # the same fields as below, packed in wire order: bytes identical to pymavlink's
            q = xyzw_to_wxyz(state.attitude)
            return self._pack_payload(_ODOMETRY, _ODOMETRY.unpacker.pack(
                int(time_usec), float(p[0]), float(p[1]), float(p[2]), *q,
                float(v[0]), float(v[1]), float(v[2]), float(w[0]), float(w[1]), float(w[2]),
                *_UNKNOWN_COVARIANCE, *_UNKNOWN_COVARIANCE, mavlink2.MAV_FRAME_LOCAL_NED,
                mavlink2.MAV_FRAME_LOCAL_NED, 0, mavlink2.MAV_ESTIMATOR_TYPE_NAIVE, 100))
        return self._pack_lean(self._mav.odometry_encode(
            int(time_usec), mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_LOCAL_NED,
            float(p[0]), float(p[1]), float(p[2]), xyzw_to_wxyz(state.attitude),
            float(v[0]), float(v[1]), float(v[2]), float(w[0]), float(w[1]), float(w[2]),
            _UNKNOWN_COVARIANCE, _UNKNOWN_COVARIANCE,
            reset_counter=0, estimator_type=mavlink2.MAV_ESTIMATOR_TYPE_NAIVE, quality=100))

    @staticmethod
    def decode_odometry(msg) -> tuple[int, VehicleState]:
        """ODOMETRY -> (time_usec, VehicleState) in our frames; quaternion renormalised.

        Accepts frame_id LOCAL_NED and a velocity (child_frame_id) in LOCAL_NED or BODY_FRD,
        the latter rotated to NED with the message's attitude. Raises ValueError for other
        frames and for an invalid quaternion (e.g. NaN = attitude unknown).
        """
        return _odometry(msg.time_usec, msg.frame_id, msg.child_frame_id, msg.x, msg.y, msg.z,
                         msg.q, msg.vx, msg.vy, msg.vz, msg.rollspeed, msg.pitchspeed,
                         msg.yawspeed)

    @staticmethod
    def decode_state_datagram(data: bytes) -> tuple[int, VehicleState] | None:
        """The plant's datagram (ODOMETRY, alone or followed by an IMU-only HIL_SENSOR) ->
        what ``decode_odometry`` gives for its ODOMETRY, without building message objects: the
        autopilot's receive path at every step. None for any other datagram, and for an
        ODOMETRY that ``decode_odometry`` would refuse: the caller then takes ``parse``.

        It never drops sensor data silently: a datagram with anything more (HIL_GPS, a
        motion-capture ODOMETRY, a second frame of any kind) or whose HIL_SENSOR flags more
        than accel and gyro (a magnetometer or barometer sample) is None here; the sensor
        world's datagrams are ``decode_sim_datagram``'s."""
        # One pass over the bytes, no frame list (the checks of ``_plain_frames`` for these
        # two frames, in line): the ODOMETRY first, intact; then nothing, or an intact
        # IMU-only HIL_SENSOR ending the datagram. Both CRCs are checked (a damaged part is
        # the general path's, which counts it in rx_errors: SYS_STATUS errors_comm).
        n = len(data)
        if n < _FRAME_MIN or data[0] != _MAGIC_V2 or data[2] or data[7:10] != _ODOMETRY_ID3:
            return None
        end = _FRAME_MIN + data[1]
        if end > n or _mcrf4xx(_ODOMETRY_EXTRA, _mcrf4xx(data[1:end - 2], 0xFFFF)) != (
                data[end - 2] | data[end - 1] << 8):
            return None
        if end != n:  # a second frame: an IMU-only HIL_SENSOR, the datagram's last
            if n - end < _FRAME_MIN or data[end] != _MAGIC_V2 or data[end + 2] or \
                    data[end + 7:end + 10] != _HIL_SENSOR_ID3 or \
                    _FRAME_MIN + data[end + 1] != n - end or \
                    _mcrf4xx(_HIL_SENSOR_EXTRA, _mcrf4xx(data[end + 1:n - 2], 0xFFFF)) != (
                        data[n - 2] | data[n - 1] << 8):
                return None
            # fields_updated (uint32 at payload offset 60) read in the datagram: the wire trims
            # trailing zeros, so its high bytes (all of them, if none is set) may be missing,
            # as the plant's accel-and-gyro flags always are (0x3F, one byte)
            flags_at = end + _V2_HEADER_LEN + 60
            top = flags_at + 4 if flags_at + 4 < n - 2 else n - 2
            if int.from_bytes(data[flags_at:top], "little") & ~HIL_SENSOR_ACCEL_GYRO:
                return None  # a magnetometer or barometer sample: the sensor world's
        if end - _FRAME_MIN < _ODOMETRY_SIZE:  # trailing zeros trimmed on the wire
            payload = data[_V2_HEADER_LEN:end - 2]
            payload += bytes(_ODOMETRY_SIZE - len(payload))
            base = 0
        else:
            payload, base = data, _V2_HEADER_LEN
        # only the fields flown (wire order, see encode_odometry), not the covariances
        if payload[base + 228] != _FRAME_LOCAL_NED:  # frame_id (child_frame_id next)
            return None
        f = _ODOMETRY_HEAD.unpack_from(payload, base)
        # ``_odometry``'s operations, in its order (struct gives floats: float() is identity)
        qw, qx, qy, qz = f[4], f[5], f[6], f[7]
        norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        if not norm > 0.0 or not math.isfinite(norm):
            return None
        attitude = (qx / norm, qy / norm, qz / norm, qw / norm)
        velocity = (f[8], f[9], f[10])
        child = payload[base + 229]
        if child == _FRAME_BODY_FRD:
            velocity = quat.rotate(attitude, velocity)
        elif child != _FRAME_LOCAL_NED:
            return None
        return f[0], VehicleState((f[1], f[2], f[3]), velocity, attitude, (f[11], f[12], f[13]))

    # --- HIL_SENSOR: an IMU sample --------------------------------------------------------------

    def encode_hil_sensor(self, time_usec: int, specific_force_m_s2: Sequence[float],
                          body_rate_rad_s: Sequence[float], sensor_id: int = 0) -> bytes:
        """HIL_SENSOR (#107): accel (m/s², FRD) and gyro (rad/s, FRD); mag, pressure and
        temperature fields are zero and not flagged (fields_updated = accel and gyro bits)."""
        a, w = specific_force_m_s2, body_rate_rad_s
        if self._plain():
            # the same fields as below, packed in wire order: bytes identical to pymavlink's
            return self._pack_payload(_HIL_SENSOR, _HIL_SENSOR.unpacker.pack(
                int(time_usec), float(a[0]), float(a[1]), float(a[2]),
                float(w[0]), float(w[1]), float(w[2]), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                HIL_SENSOR_ACCEL_GYRO, sensor_id))
        return self._pack_lean(self._mav.hil_sensor_encode(
            int(time_usec), float(a[0]), float(a[1]), float(a[2]),
            float(w[0]), float(w[1]), float(w[2]), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
            HIL_SENSOR_ACCEL_GYRO, id=sensor_id))

    @staticmethod
    def decode_hil_sensor(msg) -> HilSensor:
        """HIL_SENSOR -> HilSensor (accel and gyro as sent; check ``fields_updated``)."""
        return HilSensor(msg.time_usec, (float(msg.xacc), float(msg.yacc), float(msg.zacc)),
                         (float(msg.xgyro), float(msg.ygyro), float(msg.zgyro)),
                         msg.fields_updated)

    # --- the sensor world: HIL_SENSOR (IMU, mag, baro), HIL_GPS, motion-capture ODOMETRY -------

    def encode_sensor_frame(self, time_usec: int, frame: SensorFrame,
                            home: GeoPoint = PX4_SITL_HOME, sensor_id: int = 0) -> bytes:
        """The sensor samples of one attitude tick as the plant sends them (one UDP datagram,
        the frames concatenated in this order, each present part once):

        - HIL_SENSOR (#107) when frame.imu, frame.mag or frame.baro is present, stamped
          ``time_usec`` (the tick's time; the samples' own stamps and imu.dt_s are not carried):
          xacc.. = imu.specific_force_m_s2 (m/s², FRD), xgyro.. = imu.body_rate_rad_s (rad/s,
          FRD), xmag.. = mag.field_gauss (gauss, FRD), abs_pressure = baro.pressure_hPa (hPa),
          pressure_alt = baro.altitude_m (m AMSL), temperature = baro.temperature_degC (°C),
          diff_pressure 0; ``fields_updated`` = exactly the bits of the parts present
          (HIL_SENSOR_IMU, HIL_SENSOR_MAG, HIL_SENSOR_BARO: PX4's groups), an absent part's
          fields zero;
        - HIL_GPS (#113) when frame.gps is present (``encode_hil_gps``);
        - ODOMETRY (#331) when frame.mocap is present (``encode_mocap_odometry``).

        An empty frame gives b"". Precision: see ``decode_sim_datagram``.
        """
        out = []
        imu, mag, baro = frame.imu, frame.mag, frame.baro
        if imu is not None or mag is not None or baro is not None:
            flags = 0
            a = w = m = (0.0, 0.0, 0.0)
            pressure = altitude = temperature = 0.0
            if imu is not None:
                flags |= HIL_SENSOR_IMU
                a, w = _vec3(imu.specific_force_m_s2), _vec3(imu.body_rate_rad_s)
            if mag is not None:
                flags |= HIL_SENSOR_MAG
                m = _vec3(mag.field_gauss)
            if baro is not None:
                flags |= HIL_SENSOR_BARO
                pressure, altitude = float(baro.pressure_hPa), float(baro.altitude_m)
                temperature = float(baro.temperature_degC)
            # HIL_SENSOR's wire order is its field order
            fields = (int(time_usec), *a, *w, *m, pressure, 0.0, altitude, temperature, flags)
            if self._plain():
                out.append(self._pack_payload(_HIL_SENSOR, _HIL_SENSOR.unpacker.pack(
                    *fields, sensor_id)))
            else:
                out.append(self._pack_lean(self._mav.hil_sensor_encode(*fields, id=sensor_id)))
        if frame.gps is not None:
            out.append(self.encode_hil_gps(frame.gps, home))
        if frame.mocap is not None:
            out.append(self.encode_mocap_odometry(frame.mocap))
        return b"".join(out)

    def encode_hil_gps(self, gps: GpsSample, home: GeoPoint = PX4_SITL_HOME,
                       gps_id: int = 0) -> bytes:
        """HIL_GPS (#113) of a GPS fix, in the units PX4's simulator_mavlink reads:
        time_usec = gps.time_usec; lat, lon (degE7) and alt (mm AMSL) of gps.position_m (NED
        around ``home``, ``GeoPoint.to_global``); eph, epv = gps.eph_m, gps.epv_m in cm (PX4:
        ``eph * 1e-2f // cm -> m``; non-finite: 65535 = unknown; at most 65534); vn, ve, vd =
        gps.velocity_m_s in cm/s (NED, saturated to int16); vel = the ground (horizontal)
        speed in cm/s; cog = the course over ground atan2(ve, vn) in cdeg 0..35999, 65535
        (unknown) when vel is 0 (still); fix_type; satellites_visible; id ``gps_id``; yaw 0
        (not available). Raises ValueError for a non-finite position or velocity."""
        lat, lon, alt = home.to_global(gps.position_m)
        vn, ve, vd = _vec3(gps.velocity_m_s)
        vel = _cm_known(math.hypot(vn, ve))
        cog = (UINT16_UNKNOWN if vel == 0
               else _round_int(math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0) % 36000)
        fields = (int(gps.time_usec), _round_int(lat * 1e7), _round_int(lon * 1e7),
                  _round_int(alt * 1e3), _cm_known(gps.eph_m), _cm_known(gps.epv_m), vel,
                  _clamp_i16(vn * 100.0), _clamp_i16(ve * 100.0), _clamp_i16(vd * 100.0), cog,
                  max(0, min(255, int(gps.fix_type))), max(0, min(255, int(gps.satellites))))
        if self._plain():  # wire order: the fields above, then fix_type, satellites, id, yaw
            return self._pack_payload(_HIL_GPS, _HIL_GPS.unpacker.pack(*fields, gps_id, 0))
        return self._pack_lean(self._mav.hil_gps_encode(fields[0], fields[11], *fields[1:11],
                                                        fields[12], id=gps_id, yaw=0))

    def encode_mocap_odometry(self, mocap: MocapSample) -> bytes:
        """ODOMETRY (#331) of a motion-capture pose, as PX4's receiver takes one into
        vehicle_mocap_odometry: time_usec = mocap.time_usec (the capture time); frame_id
        MAV_FRAME_LOCAL_FRD (the arena frame, here aligned with NED), child_frame_id
        MAV_FRAME_BODY_FRD; x, y, z = position_m (m); q = attitude as (w, x, y, z) body FRD ->
        arena; vx .. yawspeed NaN (not measured); pose_covariance = the position variances
        position_sigma_m² (m²) and the attitude variances attitude_sigma_rad² (rad²) on its
        diagonal (``covariance_21``), 0 elsewhere; velocity_covariance unknown (NaN first);
        reset_counter 0; estimator_type ``MOCAP_ESTIMATOR_TYPE``; quality 100."""
        p = _vec3(mocap.position_m)
        sp, sa = float(mocap.position_sigma_m) ** 2, float(mocap.attitude_sigma_rad) ** 2
        pose = covariance_21((sp, sp, sp, sa, sa, sa))
        q = xyzw_to_wxyz(mocap.attitude)
        nan3 = (_NAN, _NAN, _NAN)
        frame, child = mavlink2.MAV_FRAME_LOCAL_FRD, mavlink2.MAV_FRAME_BODY_FRD
        if self._plain():  # the fields below, packed in wire order
            return self._pack_payload(_ODOMETRY, _ODOMETRY.unpacker.pack(
                int(mocap.time_usec), *p, *q, *nan3, *nan3, *pose, *_UNKNOWN_COVARIANCE,
                frame, child, 0, MOCAP_ESTIMATOR_TYPE, 100))
        return self._pack_lean(self._mav.odometry_encode(
            int(mocap.time_usec), frame, child, *p, q, *nan3, *nan3, pose, _UNKNOWN_COVARIANCE,
            reset_counter=0, estimator_type=MOCAP_ESTIMATOR_TYPE, quality=100))

    @staticmethod
    def decode_hil_sensor_frame(msg, imu_dt_s: float
                                ) -> tuple[ImuSample | None, MagSample | None, BaroSample | None]:
        """HIL_SENSOR -> (ImuSample | None, MagSample | None, BaroSample | None), each stamped
        the message's time_usec. A part is returned only when ``fields_updated`` has all of its
        bits (HIL_SENSOR_IMU: accel and gyro; HIL_SENSOR_MAG; HIL_SENSOR_BARO: abs_pressure,
        pressure_alt and temperature), as PX4 takes them. The ImuSample covers ``imu_dt_s``
        (s; HIL_SENSOR does not carry it). Units as ``encode_sensor_frame`` sends them (m/s²,
        rad/s, gauss FRD; hPa, m, °C); each value the float32 the wire carried."""
        return _hil_sensor_parts(msg.time_usec, msg.xacc, msg.yacc, msg.zacc, msg.xgyro,
                                 msg.ygyro, msg.zgyro, msg.xmag, msg.ymag, msg.zmag,
                                 msg.abs_pressure, msg.pressure_alt, msg.temperature,
                                 msg.fields_updated, imu_dt_s)

    @staticmethod
    def decode_hil_gps(msg, home: GeoPoint = PX4_SITL_HOME) -> GpsSample:
        """HIL_GPS -> GpsSample: time_usec as sent; position_m NED around ``home`` from lat, lon
        (degE7) and alt (mm AMSL) through ``GeoPoint.to_local``; velocity_m_s NED from vn, ve,
        vd (cm/s); eph_m, epv_m from cm (65535, unknown: NaN); fix_type; satellites =
        satellites_visible. vel, cog, id and yaw are not part of a GpsSample.

        Precision: degE7 is 1.1 cm north and 0.75 cm east at 47° (a position comes back within
        half of that), alt 1 mm, velocities 1 cm/s, eph/epv 1 cm."""
        return _hil_gps(msg.time_usec, msg.lat, msg.lon, msg.alt, msg.eph, msg.epv, msg.vn,
                        msg.ve, msg.vd, msg.fix_type, msg.satellites_visible, home)

    @staticmethod
    def decode_mocap_odometry(msg) -> MocapSample:
        """A motion-capture ODOMETRY (frame_id MAV_FRAME_LOCAL_FRD) -> MocapSample: time_usec
        (the capture time), position_m (m, the float32 sent), attitude (x, y, z, w)
        renormalised, position_sigma_m / attitude_sigma_rad the square root of the largest of
        the pose covariance's position (x, y, z) / attitude (roll, pitch, yaw) variances (the
        sample holds one σ per kind; NaN when one is NaN, e.g. an unknown covariance). The
        velocities and child_frame_id are not looked at. Raises ValueError for another
        frame_id, an invalid quaternion or a negative variance."""
        return _mocap(msg.time_usec, msg.frame_id, msg.x, msg.y, msg.z, msg.q,
                      msg.pose_covariance)

    @staticmethod
    def decode_sim_messages(msgs, imu_dt_s: float, home: GeoPoint = PX4_SITL_HOME
                            ) -> tuple[int, VehicleState | None, SensorFrame] | None:
        """The general path of ``decode_sim_datagram``: the same result from the messages
        ``Codec.parse`` returned for a datagram. ODOMETRY in MAV_FRAME_LOCAL_NED is the truth
        (``decode_odometry``), in MAV_FRAME_LOCAL_FRD the motion-capture pose
        (``decode_mocap_odometry``); HIL_SENSOR (``decode_hil_sensor_frame``) and HIL_GPS
        (``decode_hil_gps``) the other parts; other messages are ignored, and of a part sent
        twice the last is kept. None when there is neither a HIL_SENSOR nor a truth ODOMETRY
        (no stamp). Raises ValueError as the decoders do (a bad quaternion, an ODOMETRY frame
        it does not know)."""
        truth = sensor = gps = mocap = None
        for msg in msgs:
            msg_id = msg.get_msgId()
            if msg_id == _ODOMETRY.id:
                if msg.frame_id == mavlink2.MAV_FRAME_LOCAL_FRD:
                    mocap = msg
                else:
                    truth = msg
            elif msg_id == _HIL_SENSOR.id:
                sensor = msg
            elif msg_id == _HIL_GPS.id:
                gps = msg
        if sensor is None and truth is None:
            return None
        state = None if truth is None else Codec.decode_odometry(truth)[1]
        imu, mag, baro = ((None, None, None) if sensor is None
                          else Codec.decode_hil_sensor_frame(sensor, imu_dt_s))
        frame = SensorFrame(imu, mag, baro,
                            None if gps is None else Codec.decode_hil_gps(gps, home),
                            None if mocap is None else Codec.decode_mocap_odometry(mocap))
        return (truth.time_usec if sensor is None else sensor.time_usec), state, frame

    @staticmethod
    def decode_sim_datagram(data: bytes, imu_dt_s: float, home: GeoPoint = PX4_SITL_HOME
                            ) -> tuple[int, VehicleState | None, SensorFrame] | None:
        """The plant's per-step datagram in the sensor world -> (stamp, truth, SensorFrame),
        without building message objects (the receive path at every step, 500 per simulated
        second).

        The datagram holds, in any order and each at most once: the truth ODOMETRY (frame_id
        MAV_FRAME_LOCAL_NED, ``encode_odometry``; may be absent), HIL_SENSOR, HIL_GPS, and the
        motion-capture ODOMETRY (frame_id MAV_FRAME_LOCAL_FRD) (``encode_sensor_frame``).
        stamp = the HIL_SENSOR's time_usec, or the truth's when there is no HIL_SENSOR; truth
        = what ``decode_odometry`` gives for the truth ODOMETRY, or None; the SensorFrame's
        parts as ``decode_hil_sensor_frame`` (with ``imu_dt_s``), ``decode_hil_gps`` (around
        ``home``) and ``decode_mocap_odometry`` give them, None for a part not sent.

        Exactly ``decode_sim_messages(Codec.parse(data), imu_dt_s, home)`` for every datagram
        it takes. None for any other: not intact plain MAVLink 2 frames (see ``_plain_frames``),
        another message, a part twice, an ODOMETRY in another frame, neither HIL_SENSOR nor
        truth, or a part the decoders refuse (ValueError): the caller then takes ``parse``.

        Precision: the floats (accel, gyro, mag, pressure, pressure altitude, temperature, the
        ODOMETRY positions, velocities, rates, covariances) come back as the float32 rounding of
        what was sent, quaternions renormalised (within ~1e-7); GPS positions are quantised to
        degE7 (~1.1 cm north, ~0.75 cm east at 47°) and mm (down), GPS velocities to cm/s,
        eph/epv to cm; timestamps are exact.
        """
        parts = _sim_parts(data)
        if parts is None:
            return None
        truth, sensor = parts[0], parts[1]
        if truth is None and sensor is None:
            return None
        try:
            return _sim_decode(parts, imu_dt_s, home)
        except ValueError:
            return None

    # --- HIL_ACTUATOR_CONTROLS: the autopilot's outputs ----------------------------------------

    def encode_actuators(self, time_usec: int, controls: Sequence[float], armed: bool,
                         lockstep: bool = False) -> bytes:
        """HIL_ACTUATOR_CONTROLS (#93): up to 16 controls (padded with 0.0), mode carries
        MAV_MODE_FLAG_SAFETY_ARMED when armed, flags HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
        when lockstep."""
        if len(controls) > HIL_ACTUATOR_CHANNELS:
            raise ValueError(f"at most {HIL_ACTUATOR_CHANNELS} controls, got {len(controls)}")
        mode = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
        flags = mavlink2.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP if lockstep else 0
        if len(controls) == 4 and not self._mav.signing.sign_outgoing:
            # the autopilot's reply at every step: four rotors, the twelve zeros as pad bytes
            # (0.0 is all zero bits), so the same bytes as below
            c0, c1, c2, c3 = controls
            if mode:  # armed: the last byte is not zero, nothing trimmed (_pack_payload's
                # framing in one pack: header, then payload)
                mav = self._mav
                seq = mav.seq
                frame = _HIL_ACTUATOR_CONTROLS_FRAME_4.pack(
                    253, _HIL_ACTUATOR_CONTROLS_4.size, 0, 0, seq, mav.srcSystem,
                    mav.srcComponent, 93, 0, int(time_usec), flags, float(c0), float(c1),
                    float(c2), float(c3), mode)
                mav.seq = (seq + 1) % 256
                return frame + _CRC.pack(_mcrf4xx(_HIL_ACTUATOR_CONTROLS_CRC_EXTRA,
                                                  _mcrf4xx(frame[1:], 0xFFFF)))
            return self._pack_payload(_HIL_ACTUATOR_CONTROLS, _HIL_ACTUATOR_CONTROLS_4.pack(
                int(time_usec), flags, float(c0), float(c1), float(c2), float(c3), mode))
        padded = [float(c) for c in controls] + [0.0] * (HIL_ACTUATOR_CHANNELS - len(controls))
        if self._plain():
            # the same fields as below, packed in wire order: bytes identical to pymavlink's
            return self._pack_payload(_HIL_ACTUATOR_CONTROLS, _HIL_ACTUATOR_CONTROLS.unpacker.pack(
                int(time_usec), flags, *padded, mode))
        return self._pack_lean(self._mav.hil_actuator_controls_encode(int(time_usec), padded, mode,
                                                                      flags))

    @staticmethod
    def decode_actuators(msg) -> tuple[int, tuple[float, ...], bool]:
        """HIL_ACTUATOR_CONTROLS -> (time_usec, the 16 controls, armed)."""
        armed = bool(msg.mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
        return msg.time_usec, tuple(map(float, msg.controls)), armed

    @staticmethod
    def decode_actuators_datagram(data: bytes) -> tuple[int, tuple[float, ...], bool] | None:
        """A datagram of one HIL_ACTUATOR_CONTROLS -> what ``decode_actuators`` gives for it,
        without building a message object: the plant's receive path at every step. None for
        any other datagram (the caller then takes ``parse``)."""
        frames = _plain_frames(data)
        if frames is None or len(frames) != 1 or frames[0][0].type is not _HIL_ACTUATOR_CONTROLS:
            return None
        f = _HIL_ACTUATOR_CONTROLS.unpacker.unpack(frames[0][2])  # time, flags, 16 controls, mode
        return f[0], f[2:18], bool(f[18] & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)

    # --- SERVO_OUTPUT_RAW, ACTUATOR_OUTPUT_STATUS: the motors, as PX4 SITL reports them -------

    @staticmethod
    def _rotor_pwm(rotor_fraction: Sequence[float], armed: bool) -> list[float]:
        """PWM µs of each rotor command (``rotor_pwm_us``), PWM_DISARMED_US while disarmed and
        for a command that is not a number (PX4's "output disabled")."""
        if not armed:
            return [float(PWM_DISARMED_US)] * len(rotor_fraction)
        return [rotor_pwm_us(float(f)) if math.isfinite(f) else float(PWM_DISARMED_US)
                for f in rotor_fraction]

    def encode_servo_output_raw(self, time_usec: int, rotor_fraction: Sequence[float],
                                armed: bool, port: int = 0) -> bytes:
        """SERVO_OUTPUT_RAW (#36) of port 0 (PX4's MAIN outputs), as PX4 SITL fills it: each
        rotor command ``rotor_fraction`` (fraction of thrust_max, PX4's quad-X order) as whole
        µs in [PWM_MIN_US, PWM_MAX_US] (rounded half up, saturated at both ends, as PX4's
        lroundf and interpolate), PWM_DISARMED_US every rotor while disarmed; the channels
        after the rotors 0 (unused). time_usec is the message's uint32 (µs, wraps after
        71.6 min)."""
        if len(rotor_fraction) > SERVO_OUTPUT_CHANNELS:
            raise ValueError(f"at most {SERVO_OUTPUT_CHANNELS} outputs, got "
                             f"{len(rotor_fraction)}")
        if armed:
            raw = [min(PWM_MAX_US, max(PWM_MIN_US, math.floor(rotor_pwm_us(float(f)) + 0.5)))
                   if math.isfinite(f) else PWM_DISARMED_US for f in rotor_fraction]
        else:
            raw = [PWM_DISARMED_US] * len(rotor_fraction)
        raw += [0] * (SERVO_OUTPUT_CHANNELS - len(raw))
        stamp = int(time_usec) & 0xFFFFFFFF
        if self._plain():  # a 50 Hz stream: the fields below, packed in wire order
            return self._pack_payload(_SERVO_OUTPUT_RAW, _SERVO_OUTPUT_RAW.unpacker.pack(
                stamp, *raw[:8], port, *raw[8:]))
        return self._pack_lean(self._mav.servo_output_raw_encode(stamp, port, *raw))

    @staticmethod
    def decode_servo_output_raw(msg) -> tuple[int, int, tuple[int, ...]]:
        """SERVO_OUTPUT_RAW -> (time_usec (uint32, as sent), port, servo1_raw..servo16_raw µs)."""
        return msg.time_usec, msg.port, tuple(
            getattr(msg, f"servo{i}_raw") for i in range(1, SERVO_OUTPUT_CHANNELS + 1))

    def encode_actuator_output_status(self, time_usec: int, rotor_fraction: Sequence[float],
                                      armed: bool) -> bytes:
        """ACTUATOR_OUTPUT_STATUS (#375): the rotor commands in PX4's unit and order, PWM µs
        (``rotor_pwm_us``), PWM_DISARMED_US every rotor while disarmed; ``active`` = the number
        of rotors, the other entries 0 (MAVLink's "unused"). PX4 copies its whole-µs outputs
        here; this float carries the command unrounded and unsaturated, so a command beyond
        [0, thrust_max] shows beyond [PWM_MIN_US, PWM_MAX_US] (SERVO_OUTPUT_RAW saturates)."""
        n = len(rotor_fraction)
        if n > ACTUATOR_OUTPUT_CHANNELS:
            raise ValueError(f"at most {ACTUATOR_OUTPUT_CHANNELS} outputs, got {n}")
        values = self._rotor_pwm(rotor_fraction, armed) + [0.0] * (ACTUATOR_OUTPUT_CHANNELS - n)
        if self._plain():  # a 50 Hz stream: the fields below, packed in wire order
            return self._pack_payload(_ACTUATOR_OUTPUT_STATUS,
                                      _ACTUATOR_OUTPUT_STATUS.unpacker.pack(
                                          int(time_usec), n, *values))
        return self._pack_lean(self._mav.actuator_output_status_encode(int(time_usec), n, values))

    @staticmethod
    def decode_actuator_output_status(msg) -> tuple[int, tuple[float, ...]]:
        """ACTUATOR_OUTPUT_STATUS -> (time_usec, the ``active`` outputs as sent: PWM µs)."""
        active = max(0, min(int(msg.active), ACTUATOR_OUTPUT_CHANNELS))
        return msg.time_usec, tuple(float(x) for x in msg.actuator[:active])

    # --- position targets ------------------------------------------------------------------------

    @staticmethod
    def type_mask_of(setpoint: PositionSetpoint) -> int:
        """The type_mask that ignores exactly the NaN fields of ``setpoint`` (and yaw rate,
        which a PositionSetpoint does not carry)."""
        mask = YAW_RATE_IGNORE
        for bits, values in ((_POS_BITS, setpoint.position_m), (_VEL_BITS, setpoint.velocity_m_s),
                             (_ACC_BITS, setpoint.acceleration_m_s2)):
            for bit, value in zip(bits, values):
                if math.isnan(value):
                    mask |= bit
        if math.isnan(setpoint.yaw_rad):
            mask |= YAW_IGNORE
        return mask

    @staticmethod
    def _target_fields(setpoint: PositionSetpoint) -> tuple[float, ...]:
        p, v, a = setpoint.position_m, setpoint.velocity_m_s, setpoint.acceleration_m_s2
        return (*_vec3(p), *_vec3(v), *_vec3(a), float(setpoint.yaw_rad), 0.0)  # yaw_rate 0

    def encode_set_position_target_local_ned(
            self, time_boot_ms: int, target_system: int, target_component: int,
            setpoint: PositionSetpoint, type_mask: int | None = None,
            coordinate_frame: int = mavlink2.MAV_FRAME_LOCAL_NED) -> bytes:
        """SET_POSITION_TARGET_LOCAL_NED (#84), a command. Fields in ``coordinate_frame`` (NED,
        m, m/s, m/s², yaw rad). type_mask None: ignore the setpoint's NaN fields and yaw rate."""
        mask = self.type_mask_of(setpoint) if type_mask is None else type_mask
        if self._plain():  # a 50 Hz stream (gcs lissajous): the fields in wire order
            return self._pack_payload(_SET_POSITION_TARGET_LOCAL_NED,
                                      _SET_POSITION_TARGET_LOCAL_NED.unpacker.pack(
                                          int(time_boot_ms), *self._target_fields(setpoint),
                                          mask, target_system, target_component,
                                          coordinate_frame))
        return self._pack_lean(self._mav.set_position_target_local_ned_encode(
            int(time_boot_ms), target_system, target_component, coordinate_frame, mask,
            *self._target_fields(setpoint)))

    def encode_position_target_local_ned(self, time_boot_ms: int, setpoint: PositionSetpoint,
                                         type_mask: int | None = None,
                                         coordinate_frame: int = mavlink2.MAV_FRAME_LOCAL_NED
                                         ) -> bytes:
        """POSITION_TARGET_LOCAL_NED (#85), telemetry of the setpoint being tracked. type_mask as
        in ``encode_set_position_target_local_ned``."""
        mask = self.type_mask_of(setpoint) if type_mask is None else type_mask
        if self._plain():  # a 50 Hz stream: the fields below, packed in wire order
            return self._pack_payload(_POSITION_TARGET_LOCAL_NED,
                                      _POSITION_TARGET_LOCAL_NED.unpacker.pack(
                                          int(time_boot_ms), *self._target_fields(setpoint),
                                          mask, coordinate_frame))
        return self._pack_lean(self._mav.position_target_local_ned_encode(
            int(time_boot_ms), coordinate_frame, mask, *self._target_fields(setpoint)))

    @staticmethod
    def decode_position_target(msg) -> tuple[int, PositionSetpoint, int, int]:
        """(SET_)POSITION_TARGET_LOCAL_NED -> (time_boot_ms, setpoint, type_mask, frame).

        Fields the type_mask ignores come back NaN (PX4's convention: NaN = not set); with
        FORCE_SET the afx..afz fields are forces, not accelerations, so the acceleration comes
        back NaN. yaw_rate is not part of a PositionSetpoint and is dropped. The values are in
        ``frame`` (MAV_FRAME), not converted.
        """
        mask = msg.type_mask
        nan = _NAN
        if not mask & _SETPOINT_BITS:  # all nine used (a full stream's every target), in line
            position = (float(msg.x), float(msg.y), float(msg.z))
            velocity = (float(msg.vx), float(msg.vy), float(msg.vz))
            accel = (float(msg.afx), float(msg.afy), float(msg.afz))
        else:  # per field: NaN where the mask ignores it
            (px, py, pz), (vx, vy, vz), (ax, ay, az) = _POS_BITS, _VEL_BITS, _ACC_BITS
            position = (nan if mask & px else float(msg.x), nan if mask & py else float(msg.y),
                        nan if mask & pz else float(msg.z))
            velocity = (nan if mask & vx else float(msg.vx), nan if mask & vy else float(msg.vy),
                        nan if mask & vz else float(msg.vz))
            accel = ((nan, nan, nan) if mask & FORCE_SET else
                     (nan if mask & ax else float(msg.afx), nan if mask & ay else float(msg.afy),
                      nan if mask & az else float(msg.afz)))
        setpoint = PositionSetpoint(position, velocity, accel,
                                    nan if mask & YAW_IGNORE else float(msg.yaw))
        return msg.time_boot_ms, setpoint, mask, msg.coordinate_frame

    # --- telemetry: LOCAL_POSITION_NED, ATTITUDE_QUATERNION ------------------------------------

    def encode_local_position_ned(self, time_boot_ms: int, position_m: Sequence[float],
                                  velocity_m_s: Sequence[float]) -> bytes:
        """LOCAL_POSITION_NED (#32): position (3,) m and velocity (3,) m/s, NED."""
        if self._plain():  # a 50 Hz stream: the fields below, packed in wire order
            return self._pack_payload(_LOCAL_POSITION_NED, _LOCAL_POSITION_NED.unpacker.pack(
                int(time_boot_ms), *_vec3(position_m), *_vec3(velocity_m_s)))
        return self._pack_lean(self._mav.local_position_ned_encode(
            int(time_boot_ms), *_vec3(position_m), *_vec3(velocity_m_s)))

    @staticmethod
    def decode_local_position_ned(msg) -> tuple[int, Vec3, Vec3]:
        """LOCAL_POSITION_NED -> (time_boot_ms, position_m NED, velocity_m_s NED)."""
        return (msg.time_boot_ms, (float(msg.x), float(msg.y), float(msg.z)),
                (float(msg.vx), float(msg.vy), float(msg.vz)))

    def encode_attitude_quaternion(self, time_boot_ms: int, attitude: Sequence[float],
                                   body_rate_rad_s: Sequence[float]) -> bytes:
        """ATTITUDE_QUATERNION (#31): attitude (x, y, z, w) body FRD -> NED sent as q1..q4 =
        (w, x, y, z); body rate (3,) rad/s FRD; repr_offset_q zero (no display offset)."""
        if self._plain():  # a 50 Hz stream: the fields below, packed in wire order
            return self._pack_payload(_ATTITUDE_QUATERNION, _ATTITUDE_QUATERNION.unpacker.pack(
                int(time_boot_ms), *xyzw_to_wxyz(attitude), *_vec3(body_rate_rad_s),
                0.0, 0.0, 0.0, 0.0))
        return self._pack_lean(self._mav.attitude_quaternion_encode(
            int(time_boot_ms), *xyzw_to_wxyz(attitude), *_vec3(body_rate_rad_s)))

    @staticmethod
    def decode_attitude_quaternion(msg) -> tuple[int, Quat, Vec3]:
        """ATTITUDE_QUATERNION -> (time_boot_ms, attitude (x, y, z, w) renormalised, body rate
        FRD). Raises ValueError for an invalid quaternion."""
        attitude = quat.normalize(wxyz_to_xyzw((msg.q1, msg.q2, msg.q3, msg.q4)))
        return (msg.time_boot_ms, attitude,
                (float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed)))

    # --- the estimator's telemetry: ESTIMATOR_STATUS, ODOMETRY; the truth: HIL_STATE_QUATERNION -

    def encode_estimator_status(self, time_usec: int, flags: int, vel_ratio: float,
                                pos_horiz_ratio: float, pos_vert_ratio: float, mag_ratio: float,
                                hagl_ratio: float, tas_ratio: float,
                                pos_horiz_accuracy_m: float, pos_vert_accuracy_m: float) -> bytes:
        """ESTIMATOR_STATUS (#230): ``flags`` ESTIMATOR_STATUS_FLAGS bits (ESTIMATOR_ATTITUDE
        ..), the innovation test ratios (innovation² / gate², dimensionless: velocity,
        horizontal and vertical position, magnetometer, height above ground, true airspeed; 1
        = at the gate) and the 1σ horizontal / vertical position accuracy (m), at time_usec."""
        ratios = (float(vel_ratio), float(pos_horiz_ratio), float(pos_vert_ratio),
                  float(mag_ratio), float(hagl_ratio), float(tas_ratio),
                  float(pos_horiz_accuracy_m), float(pos_vert_accuracy_m))
        if self._plain():  # wire order: time, the floats, flags
            return self._pack_payload(_ESTIMATOR_STATUS, _ESTIMATOR_STATUS.unpacker.pack(
                int(time_usec), *ratios, int(flags)))
        return self._pack_lean(self._mav.estimator_status_encode(int(time_usec), int(flags),
                                                                 *ratios))

    @staticmethod
    def decode_estimator_status(msg) -> tuple[int, int, float, float, float, float, float,
                                              float, float, float]:
        """ESTIMATOR_STATUS -> (time_usec, flags, vel_ratio, pos_horiz_ratio, pos_vert_ratio,
        mag_ratio, hagl_ratio, tas_ratio, pos_horiz_accuracy_m, pos_vert_accuracy_m): the
        arguments of ``encode_estimator_status``, the floats as float32."""
        return (msg.time_usec, msg.flags, float(msg.vel_ratio), float(msg.pos_horiz_ratio),
                float(msg.pos_vert_ratio), float(msg.mag_ratio), float(msg.hagl_ratio),
                float(msg.tas_ratio), float(msg.pos_horiz_accuracy),
                float(msg.pos_vert_accuracy))

    def encode_odometry_estimate(self, time_usec: int, state,
                                 pose_covariance_21: Sequence[float],
                                 velocity_covariance_21: Sequence[float], reset_counter: int,
                                 estimator_type: int = ESTIMATE_ESTIMATOR_TYPE,
                                 quality: int = 100) -> bytes:
        """ODOMETRY (#331) of the onboard estimate, as PX4 streams its EKF2 output: time_usec =
        the estimate's sample time; frame_id = child_frame_id = MAV_FRAME_LOCAL_NED (PX4's
        vehicle_odometry POSE_FRAME_NED / VELOCITY_FRAME_NED); state.position_m (3,) m and
        state.velocity_m_s (3,) m/s NED, state.attitude (x, y, z, w) body FRD -> NED sent
        (w, x, y, z), state.body_rate_rad_s (3,) rad/s FRD; the two covariances as 21 floats
        each (the upper-right triangle of the 6x6 matrix, row-major, x y z roll pitch yaw in
        m², rad² and vx .. yawspeed; ``covariance_21`` builds one; NaN first = unknown);
        ``reset_counter`` (uint8, incremented at each estimator reset); ``estimator_type``
        default MAV_ESTIMATOR_TYPE_AUTOPILOT (PX4's "source: PX4 estimator"); ``quality`` %.
        ``decode_odometry`` takes it back as a state, ``decode_odometry_estimate`` with the
        rest."""
        pose, vel = [float(c) for c in pose_covariance_21], [float(c) for c in
                                                              velocity_covariance_21]
        if len(pose) != 21 or len(vel) != 21:
            raise ValueError(f"ODOMETRY covariances have 21 elements, got {len(pose)} and "
                             f"{len(vel)}")
        p, v, w = _vec3(state.position_m), _vec3(state.velocity_m_s), _vec3(state.body_rate_rad_s)
        q = xyzw_to_wxyz(state.attitude)
        ned = mavlink2.MAV_FRAME_LOCAL_NED
        if self._plain():  # the fields below, packed in wire order
            return self._pack_payload(_ODOMETRY, _ODOMETRY.unpacker.pack(
                int(time_usec), *p, *q, *v, *w, *pose, *vel, ned, ned, int(reset_counter),
                int(estimator_type), int(quality)))
        return self._pack_lean(self._mav.odometry_encode(
            int(time_usec), ned, ned, *p, q, *v, *w, pose, vel, reset_counter=int(reset_counter),
            estimator_type=int(estimator_type), quality=int(quality)))

    @staticmethod
    def decode_odometry_estimate(msg) -> tuple[int, VehicleState, tuple[float, ...],
                                               tuple[float, ...], int, int, int]:
        """ODOMETRY -> (time_usec, VehicleState as ``decode_odometry`` gives it, pose_covariance
        (21,), velocity_covariance (21,), reset_counter, estimator_type, quality). Raises
        ValueError as ``decode_odometry`` does."""
        t, state = Codec.decode_odometry(msg)
        return (t, state, tuple(map(float, msg.pose_covariance)),
                tuple(map(float, msg.velocity_covariance)), msg.reset_counter,
                msg.estimator_type, msg.quality)

    def encode_hil_state_quaternion(self, time_usec: int, state,
                                    home: GeoPoint = PX4_SITL_HOME,
                                    accel_m_s2: Sequence[float] = (0.0, 0.0, 0.0)) -> bytes:
        """HIL_STATE_QUATERNION (#115): the ground truth as PX4 SITL shows it.
        attitude_quaternion = state.attitude as (w, x, y, z) body FRD -> NED; rollspeed,
        pitchspeed, yawspeed = state.body_rate_rad_s (rad/s, FRD); lat, lon (degE7) and alt
        (mm AMSL) of state.position_m (NED around ``home``); vx, vy, vz = state.velocity_m_s
        in cm/s (NED, int16, saturated); ind_airspeed = true_airspeed = the speed |v| in cm/s
        (still air: airspeed = speed over ground; uint16, saturated); xacc, yacc, zacc =
        ``accel_m_s2`` (3,) in mG (1000 / 9.80665 per m/s², int16, saturated; the caller's
        frame: body FRD specific force as an accelerometer reads it, by PX4's use)."""
        lat, lon, alt = home.to_global(state.position_m)
        v = _vec3(state.velocity_m_s)
        a = _vec3(accel_m_s2)
        speed = _clamp_u16(math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) * 100.0)
        mg = 1000.0 / GRAVITY_M_S2
        fields = (int(time_usec), xyzw_to_wxyz(state.attitude), *_vec3(state.body_rate_rad_s),
                  _round_int(lat * 1e7), _round_int(lon * 1e7), _round_int(alt * 1e3),
                  _clamp_i16(v[0] * 100.0), _clamp_i16(v[1] * 100.0), _clamp_i16(v[2] * 100.0),
                  speed, speed, _clamp_i16(a[0] * mg), _clamp_i16(a[1] * mg),
                  _clamp_i16(a[2] * mg))
        if self._plain():  # HIL_STATE_QUATERNION's wire order is its field order
            return self._pack_payload(_HIL_STATE_QUATERNION, _HIL_STATE_QUATERNION.unpacker.pack(
                fields[0], *fields[1], *fields[2:]))
        return self._pack_lean(self._mav.hil_state_quaternion_encode(*fields))

    @staticmethod
    def decode_hil_state_quaternion(msg, home: GeoPoint = PX4_SITL_HOME
                                    ) -> tuple[int, VehicleState, Vec3]:
        """HIL_STATE_QUATERNION -> (time_usec, VehicleState, accel_m_s2 (3,)): position NED
        around ``home`` from degE7 / mm (``GeoPoint.to_local``; ~1.1 cm north, ~0.75 cm east,
        1 mm), velocity from cm/s, attitude (x, y, z, w) renormalised, body rate FRD (float32),
        acceleration from mG (1 mG ~ 9.8 mm/s²). The airspeeds are dropped. Raises ValueError
        for an invalid quaternion."""
        attitude = quat.normalize(wxyz_to_xyzw(msg.attitude_quaternion))
        g = GRAVITY_M_S2 / 1000.0
        state = VehicleState(
            position_m=home.to_local(msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1e3),
            velocity_m_s=(msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0),
            attitude=attitude,
            body_rate_rad_s=(float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed)))
        return msg.time_usec, state, (msg.xacc * g, msg.yacc * g, msg.zacc * g)

    # --- the ground-station link: identity, commands, parameters, missions ---------------------

    def encode_autopilot_version(self, capabilities: int, flight_sw_version: int,
                                 uid: int) -> bytes:
        """AUTOPILOT_VERSION (#148): MAV_PROTOCOL_CAPABILITY bits, version word
        (major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE), a unique id."""
        zeros8 = [0] * 8
        return self._pack_lean(self._mav.autopilot_version_encode(
            capabilities, flight_sw_version, 0, 0, 0, zeros8, zeros8, zeros8, 0, 0, uid,
            [0] * 18))

    def encode_command_ack(self, command: int, result: int, target_system: int,
                           target_component: int, result_param2: int = 0) -> bytes:
        """COMMAND_ACK (#77) for ``command`` (MAV_CMD) with ``result`` (MAV_RESULT), addressed
        to the sender (MAVLink 2 extension fields target_system/target_component)."""
        return self._pack_lean(self._mav.command_ack_encode(command, result, 0, result_param2,
                                                            target_system, target_component))

    STATUSTEXT_CHUNK = 50

    def encode_statustext(self, severity: int, text: str, message_id: int) -> bytes:
        """STATUSTEXT (#253): ``text`` (ASCII) at MAV_SEVERITY ``severity``. Longer than 50
        characters it is sent as chunks sharing ``message_id`` (1–65535), numbered 0, 1, ...;
        a text of at most 50 characters goes in one frame with id 0, as PX4 sends it."""
        raw = text.encode("ascii", "replace")
        n = self.STATUSTEXT_CHUNK
        if len(raw) <= n:
            return self._pack_lean(self._mav.statustext_encode(severity, raw, 0, 0))
        chunks = [raw[i:i + n] for i in range(0, len(raw), n)]
        if len(chunks[-1]) == n:
            chunks.append(b"")  # a full last chunk needs an empty terminator
        return b"".join(self._pack_lean(self._mav.statustext_encode(severity, c, message_id, i))
                        for i, c in enumerate(chunks))

    def encode_param_value(self, name: str, wire_value: float, param_type: int, count: int,
                           index: int) -> bytes:
        """PARAM_VALUE (#22). ``wire_value`` already encoded (see ``autopilot.params.to_wire``:
        INT32 bytewise, as PX4); ``index`` −1 for a value not in the list."""
        return self._pack_lean(self._mav.param_value_encode(name.encode("ascii"), wire_value,
                                                            param_type, count, index))

    @staticmethod
    def param_id(msg) -> str:
        """The param_id of PARAM_SET/PARAM_REQUEST_READ as str, NUL padding removed."""
        raw = msg.param_id
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", "replace")
        return raw.split("\x00", 1)[0]

    def encode_mission_count(self, target_system: int, target_component: int,
                             mission_type: int, count: int = 0) -> bytes:
        """MISSION_COUNT (#44): this autopilot holds no missions, so ``count`` is 0."""
        return self._pack_lean(self._mav.mission_count_encode(target_system, target_component,
                                                              count, mission_type))

    def encode_mission_ack(self, target_system: int, target_component: int, result: int,
                           mission_type: int) -> bytes:
        """MISSION_ACK (#47) with MAV_MISSION_RESULT ``result``."""
        return self._pack_lean(self._mav.mission_ack_encode(target_system, target_component, result,
                                                            mission_type))

    def encode_message_interval(self, message_id: int, interval_us: int) -> bytes:
        """MESSAGE_INTERVAL (#244): −1 = not sent, otherwise the period in µs."""
        return self._pack_lean(self._mav.message_interval_encode(message_id, interval_us))

    def encode_timesync(self, tc1_ns: int, ts1_ns: int) -> bytes:
        """TIMESYNC (#111) reply: tc1 = our time (ns), ts1 = the request's ts1."""
        return self._pack_lean(self._mav.timesync_encode(tc1_ns, ts1_ns))

    def encode_system_time(self, time_unix_usec: int, time_boot_ms: int) -> bytes:
        """SYSTEM_TIME (#2): wall-clock Unix time (µs) and simulation time since start (ms)."""
        return self._pack_lean(self._mav.system_time_encode(time_unix_usec, time_boot_ms))

    # --- telemetry for ground stations ---------------------------------------------------------

    def encode_attitude(self, time_boot_ms: int, attitude: Sequence[float],
                        body_rate_rad_s: Sequence[float]) -> bytes:
        """ATTITUDE (#30): ZYX Euler angles (rad) of ``attitude`` (x, y, z, w), body rate FRD."""
        roll, pitch, yaw = quat.to_euler_zyx(attitude)
        if self._plain():  # wire order is the field order
            return self._pack_payload(_ATTITUDE, _ATTITUDE.unpacker.pack(
                int(time_boot_ms), roll, pitch, yaw, *_vec3(body_rate_rad_s)))
        return self._pack_lean(self._mav.attitude_encode(int(time_boot_ms), roll, pitch, yaw,
                                                         *_vec3(body_rate_rad_s)))

    def encode_global_position_int(self, time_boot_ms: int, position_m: Sequence[float],
                                   velocity_m_s: Sequence[float], attitude: Sequence[float],
                                   home: "GeoPoint") -> bytes:
        """GLOBAL_POSITION_INT (#33): the local NED position around ``home`` as WGS84 (1e-7
        deg, mm AMSL, mm above home), velocity NED cm/s, heading cdeg (0–35999)."""
        lat_deg, lon_deg, alt_m = home.to_global(position_m)
        heading = math.degrees(quat.to_euler_zyx(attitude)[2]) % 360.0
        v = _vec3(velocity_m_s)
        fields = (int(time_boot_ms), round(lat_deg * 1e7), round(lon_deg * 1e7),
                  round(alt_m * 1e3), round(-position_m[2] * 1e3), _clamp_i16(v[0] * 100),
                  _clamp_i16(v[1] * 100), _clamp_i16(v[2] * 100),
                  int(round(heading * 100)) % 36000)
        if self._plain():  # wire order is the field order
            return self._pack_payload(_GLOBAL_POSITION_INT,
                                      _GLOBAL_POSITION_INT.unpacker.pack(*fields))
        return self._pack_lean(self._mav.global_position_int_encode(*fields))

    def encode_home_position(self, home: "GeoPoint", home_local_m: Sequence[float],
                             time_usec: int) -> bytes:
        """HOME_POSITION (#242): home in WGS84 and in the local NED frame; q = identity."""
        lat_deg, lon_deg, alt_m = home.to_global(home_local_m)
        return self._pack_lean(self._mav.home_position_encode(
            round(lat_deg * 1e7), round(lon_deg * 1e7), round(alt_m * 1e3),
            *_vec3(home_local_m), [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, time_usec))

    def encode_attitude_target(self, time_boot_ms: int, attitude: Sequence[float],
                               body_rate_rad_s: Sequence[float], thrust_normalized: float) -> bytes:
        """ATTITUDE_TARGET (#83): Q_d (x, y, z, w) sent (w, x, y, z), Ω_d FRD rad/s, and the
        collective thrust u1 normalised by the rotors' total (0..1)."""
        if self._plain():  # wire order: time, q, the rates, thrust, type_mask
            return self._pack_payload(_ATTITUDE_TARGET, _ATTITUDE_TARGET.unpacker.pack(
                int(time_boot_ms), *xyzw_to_wxyz(attitude), *_vec3(body_rate_rad_s),
                float(thrust_normalized), 0))
        return self._pack_lean(self._mav.attitude_target_encode(
            int(time_boot_ms), 0, list(xyzw_to_wxyz(attitude)), *_vec3(body_rate_rad_s),
            float(thrust_normalized)))

    def encode_sys_status(self, sensors: int, load_permille: int, voltage_mv: int,
                          battery_remaining_pct: int, drop_rate_comm: int, errors_comm: int,
                          health: int | None = None) -> bytes:
        """SYS_STATUS (#1): MAV_SYS_STATUS_SENSOR bits present = enabled = ``sensors``, healthy
        = ``health`` (default: all), battery voltage mV and %, link drop rate (c%) and errors."""
        health = sensors if health is None else health
        return self._pack_lean(self._mav.sys_status_encode(
            sensors, sensors, health, load_permille, voltage_mv, -1, battery_remaining_pct,
            drop_rate_comm, min(errors_comm, 65535), 0, 0, 0, 0))

    def encode_extended_sys_state(self, landed_state: int) -> bytes:
        """EXTENDED_SYS_STATE (#245): MAV_LANDED_STATE; not a VTOL."""
        return self._pack_lean(self._mav.extended_sys_state_encode(
            mavlink2.MAV_VTOL_STATE_UNDEFINED, landed_state))

    def encode_battery_status(self, voltage_v: float, remaining_pct: int) -> bytes:
        """BATTERY_STATUS (#147): one cell entry of the pack voltage (mV), current unknown."""
        cells = [min(65534, round(voltage_v * 1000))] + [65535] * 9
        return self._pack_lean(self._mav.battery_status_encode(
            0, mavlink2.MAV_BATTERY_FUNCTION_ALL, mavlink2.MAV_BATTERY_TYPE_LIPO, 32767, cells,
            -1, -1, -1, remaining_pct))

    def encode_debug_vect(self, name: str, time_usec: int, v: Sequence[float]) -> bytes:
        """DEBUG_VECT (#250): a named (≤ 10 characters) 3-vector at simulation time (µs)."""
        if self._plain():  # a 50 Hz stream: the fields below, packed in wire order
            return self._pack_payload(_DEBUG_VECT, _DEBUG_VECT.unpacker.pack(
                int(time_usec), *_vec3(v), name.encode("ascii")))
        return self._pack_lean(self._mav.debug_vect_encode(name.encode("ascii"), int(time_usec),
                                                           *_vec3(v)))

    def encode_named_value_float(self, name: str, time_boot_ms: int, value: float) -> bytes:
        """NAMED_VALUE_FLOAT (#251): a named (≤ 10 characters) scalar at simulation time."""
        if self._plain():  # a 50 Hz stream: the fields below, packed in wire order
            return self._pack_payload(_NAMED_VALUE_FLOAT, _NAMED_VALUE_FLOAT.unpacker.pack(
                int(time_boot_ms), float(value), name.encode("ascii")))
        return self._pack_lean(self._mav.named_value_float_encode(
            int(time_boot_ms), name.encode("ascii"), float(value)))


_ROUNDTRIP_CODEC: list[Codec] = []


def wire_roundtrip_frame(frame: SensorFrame, time_usec: int, imu_dt_s: float,
                         home: GeoPoint = PX4_SITL_HOME) -> SensorFrame:
    """``frame`` as the autopilot receives it over the link, without a socket: encoded with
    ``Codec.encode_sensor_frame`` (one private codec) and decoded as ``decode_sim_datagram``
    decodes it, so that the in-process runner sees the wire's precision (float32, degE7, mm,
    cm/s, cm) and stamps (the IMU, mag and baro samples stamped ``time_usec``, the IMU covering
    ``imu_dt_s``). An empty frame comes back empty. Raises ValueError for a frame the wire
    cannot carry (a non-finite GPS position or velocity, an invalid mocap quaternion)."""
    if not _ROUNDTRIP_CODEC:
        _ROUNDTRIP_CODEC.append(Codec(1, 1))
    data = _ROUNDTRIP_CODEC[0].encode_sensor_frame(time_usec, frame, home)
    if not data:
        return SensorFrame()
    parts = _sim_parts(data)
    if parts is None:  # cannot happen: the encoder's frames are the decoder's shape
        raise ValueError("encode_sensor_frame gave a datagram decode_sim_datagram refuses")
    return _sim_decode(parts, imu_dt_s, home)[2]


def rotor_pwm_us(fraction):
    """A rotor command as a fraction of thrust_max_N -> PWM µs as PX4 SITL maps a motor:
    PWM_MIN_US + f (PWM_MAX_US − PWM_MIN_US), neither rounded nor saturated here. A float or a
    numpy array."""
    return PWM_MIN_US + fraction * (PWM_MAX_US - PWM_MIN_US)


def pwm_us_rotor_fraction(pwm_us):
    """PWM µs of a rotor output -> the command as a fraction of thrust_max_N (the inverse of
    ``rotor_pwm_us``; a float or a numpy array). The disarmed value maps to −0.1: callers tell
    it apart first."""
    return (pwm_us - PWM_MIN_US) / (PWM_MAX_US - PWM_MIN_US)


def _clamp_i16(x: float) -> int:
    return max(-32768, min(32767, int(round(x))))


# =================================================================================================
# --- PX4's simulator API (issue 14; the client is autopilot.px4_simulator) -----------------------
# What a simulator speaking PX4's simulator_mavlink protocol sends, decoded to the estimator's
# samples: HIL_SENSOR -> ImuSample (+ MagSample, BaroSample by fields_updated), HIL_GPS ->
# GpsSample, HIL_STATE_QUATERNION -> the ground truth and, where the simulator sends no GPS, an
# external position source (a MocapSample, as PX4 fuses external vision). The answer,
# HIL_ACTUATOR_CONTROLS, is ``Codec.encode_actuators`` (lockstep flag, armed bit).
# =================================================================================================

HIL_SENSOR_RESET = 1 << 31
"""HIL_SENSOR fields_updated bit 31: the simulation was reset (PX4 re-initialises its sensors)."""
DEG_E7 = 1e-7
"""HIL_GPS / HIL_STATE_QUATERNION lat and lon unit (deg)."""


@dataclass(frozen=True, slots=True)
class SimulatorOrigin:
    """The local NED frame's origin on a simulator's sphere: lat, lon (deg), alt (m AMSL) and
    the radius (m) of its equirectangular projection. PX4's map_projection uses 6371000 m (its
    CONSTANTS_RADIUS_OF_EARTH, ``GeoPoint``'s); rotorpy 3.0.0's enu_to_geodetic uses the WGS-84
    semi-major axis, 6378137 m (px4_multirotor.py), which read with PX4's radius scales every
    position by 6378137 / 6371000 = 1.0011 (2.8 mm at 2.5 m). Same formulas as ``GeoPoint``."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    earth_radius_m: float = GeoPoint.EARTH_RADIUS_M

    def to_local(self, lat_deg: float, lon_deg: float, alt_m: float
                 ) -> tuple[float, float, float]:
        r = self.earth_radius_m
        north = math.radians(float(lat_deg) - self.lat_deg) * r
        east = math.radians(float(lon_deg) - self.lon_deg) * (
            r * math.cos(math.radians(self.lat_deg)))
        return north, east, self.alt_m - float(alt_m)

    def quantum_m(self) -> Vec3:
        """The position step of one degE7 north and east and of one mm down (m, NED)."""
        r = self.earth_radius_m
        north = math.radians(DEG_E7) * r
        return (north, north * math.cos(math.radians(self.lat_deg)), 1e-3)

    def quantisation_sigma_m(self) -> float:
        """The 1σ of a position rounded to that grid, its largest axis (a uniform error over one
        step: step / √12; ~3.2 mm north)."""
        return max(self.quantum_m()) / math.sqrt(12.0)


def simulator_origin_of(msg, earth_radius_m: float = GeoPoint.EARTH_RADIUS_M
                        ) -> SimulatorOrigin:
    """The origin at a HIL_STATE_QUATERNION's or HIL_GPS's position (lat, lon degE7; alt mm):
    the local frame "about the first message", as PX4 sets its local origin at its first fix."""
    return SimulatorOrigin(msg.lat * DEG_E7, msg.lon * DEG_E7, msg.alt / 1e3, earth_radius_m)


def decode_px4_hil_sensor(msg, imu_dt_s: float
                          ) -> tuple[int, ImuSample | None, MagSample | None, BaroSample | None,
                                     bool]:
    """HIL_SENSOR from a PX4-API simulator -> (time_usec, ImuSample | None, MagSample | None,
    BaroSample | None, reset): the parts whose fields_updated bits are all set (PX4's
    groups: ``Codec.decode_hil_sensor_frame``), the IMU sample covering ``imu_dt_s`` (the
    time since the previous stamp: HIL_SENSOR does not carry it), reset = bit 31. Accel
    m/s² specific force FRD, gyro rad/s FRD, mag gauss FRD, pressure hPa, pressure
    altitude m, temperature °C, as sent (float32)."""
    imu, mag, baro = Codec.decode_hil_sensor_frame(msg, imu_dt_s)
    return (int(msg.time_usec), imu, mag, baro,
            bool(msg.fields_updated & HIL_SENSOR_RESET))


def decode_px4_hil_gps(msg, origin) -> GpsSample:
    """HIL_GPS -> GpsSample around ``origin`` (a ``SimulatorOrigin`` or ``GeoPoint``): the
    decoding of ``Codec.decode_hil_gps``."""
    return _hil_gps(msg.time_usec, msg.lat, msg.lon, msg.alt, msg.eph, msg.epv, msg.vn, msg.ve,
                    msg.vd, msg.fix_type, msg.satellites_visible, origin)


def decode_px4_state(msg, origin) -> tuple[int, VehicleState]:
    """HIL_STATE_QUATERNION -> (time_usec, the ground truth VehicleState): position NED around
    ``origin`` from lat/lon degE7 and alt mm (quantised: ``SimulatorOrigin.quantum_m``),
    velocity NED from cm/s, attitude (x, y, z, w) body FRD -> NED from attitude_quaternion
    (w, x, y, z) renormalised (either sign), body rate = (rollspeed, pitchspeed, yawspeed) as
    sent. PX4 takes those rates as FRD; rotorpy 3.0.0 sends its FLU rates there (pitchspeed
    and yawspeed of the wrong sign), so the controller never flies on them: its rates come
    from the HIL_SENSOR gyro. Raises ValueError for an invalid quaternion."""
    attitude = quat.normalize(wxyz_to_xyzw(msg.attitude_quaternion))
    state = VehicleState(
        position_m=origin.to_local(msg.lat * DEG_E7, msg.lon * DEG_E7, msg.alt / 1e3),
        velocity_m_s=(msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0),
        attitude=attitude,
        body_rate_rad_s=(float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed)))
    return int(msg.time_usec), state


def external_pose(time_usec: int, state: VehicleState, position_sigma_m: float,
                  attitude_sigma_rad: float) -> MocapSample:
    """HIL_STATE_QUATERNION's pose as an external position source (``decode_px4_state``'s
    state): fused as a motion-capture pose, with the stated 1σ (the position's at least the
    wire's quantisation, ``SimulatorOrigin.quantisation_sigma_m``)."""
    return MocapSample(int(time_usec), state.position_m, state.attitude, float(position_sigma_m),
                       float(attitude_sigma_rad))


# === PX4's simulator API, the simulator's side (sitl-plant --px4-api; issue 14, part 2) =========
# Over TCP the MAVLink 2 frames come as a byte stream: a frame may split across recv() calls, so
# the stream keeps one persistent parser (PX4's simulator_mavlink does the same with its
# mavlink_parse_char loop). The plant's per-step messages reuse the encoders above
# (encode_sensor_frame, encode_hil_state_quaternion); what is added here is the stream parser and
# HIL_ACTUATOR_CONTROLS with its lockstep flag.

class MavlinkStream:
    """The MAVLink messages of a byte stream (a TCP connection: PX4's simulator API), in order;
    both ends of the API use it (``sitl_plant.px4_api``, ``autopilot.px4_simulator``).

    ``feed(data)`` takes the bytes of one recv() and returns the messages completed by them; a
    frame left incomplete at the end is kept for the next ``feed``. Bad bytes (garbage, a bad
    CRC) are dropped and counted in ``rx_errors``, and so are MAVLink 1 frames unless
    ``accept_mavlink1`` (a client of a foreign simulator takes them: rotorpy 3.0.0 answers in
    MAVLink 1 until it has heard a MAVLink 2 frame); the parser then resyncs on the next frame
    start (pymavlink's robust parsing). Never raises. When nothing is pending
    and the bytes are whole, unsigned frames of known messages (the usual recv() on loopback)
    they take ``parse_fast``; the result is the same either way."""

    def __init__(self, accept_mavlink1: bool = False) -> None:
        self._parser = mavlink2.MAVLink(None)
        self._parser.robust_parsing = True
        self.accept_mavlink1 = accept_mavlink1
        self.rx_errors = 0

    def feed(self, data: bytes) -> list[mavlink2.MAVLink_message]:
        data = bytes(data)
        if not data:
            return []
        p = self._parser
        if p.buf_len() == 0:
            try:
                fast = parse_fast(data)
            except Exception:  # noqa: BLE001 - the odd case goes to pymavlink
                fast = None
            if fast is not None:
                return fast
        out: list[mavlink2.MAVLink_message] = []
        try:
            for msg in p.parse_buffer(data) or ():
                if msg.get_type() == "BAD_DATA":
                    self.rx_errors += 1
                elif (msg.get_msgbuf()[0] != mavlink2.PROTOCOL_MARKER_V2
                      and not self.accept_mavlink1):
                    self.rx_errors += 1
                else:
                    out.append(msg)
        except Exception:  # noqa: BLE001 - network input must never take the process down
            self.rx_errors += 1
            p.buf = bytearray()
            p.buf_index = 0
            p.expected_length = mavlink2.HEADER_LEN_V1 + 2
        return out


def decode_px4_actuators(msg) -> tuple[int, tuple[float, ...], bool, bool]:
    """HIL_ACTUATOR_CONTROLS (#93) as PX4's simulator_mavlink sends it -> (time_usec, the 16
    controls, armed, lockstep): time_usec the HIL_SENSOR stamp it answers (µs of simulation
    time); controls as sent (controls[0:4] the rotors in PX4's quad-X order, each a command in
    [0, 1]); armed = MAV_MODE_FLAG_SAFETY_ARMED in ``mode``; lockstep =
    HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP (bit 0) in ``flags``."""
    armed = bool(msg.mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
    lockstep = bool(msg.flags & mavlink2.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP)
    return msg.time_usec, tuple(map(float, msg.controls)), armed, lockstep


def encode_px4_hil_sensor_tick(codec: Codec, time_usec: int, sensor_id: int = 0) -> bytes:
    """HIL_SENSOR (#107) with no field updated (``fields_updated`` 0, every value 0), stamped
    ``time_usec`` (µs of simulation time): the clock tick of a step at which no sensor of the
    HIL_SENSOR delivers (PX4's simulator API needs one HIL_SENSOR every step; PX4 takes a part
    only when its bits are set)."""
    fields = (int(time_usec),) + (0.0,) * 13 + (0,)
    if codec._plain():
        return codec._pack_payload(_HIL_SENSOR, _HIL_SENSOR.unpacker.pack(*fields, sensor_id))
    return codec._pack_lean(codec._mav.hil_sensor_encode(*fields, id=sensor_id))


# === the ground station's selective parse (issue 17: `gcs lissajous`'s cost per datagram) =======
# A telemetry datagram carries ~10 messages, of which a ground station streaming targets reads
# two or three; building pymavlink objects for the others is most of its work per datagram.

def parse_fast_selected(data: bytes, wanted) -> list | None:
    """``parse_fast`` for a reader of the message ids in ``wanted`` (a set) only: one item per
    frame, in order: its message when its id is wanted (built exactly as ``parse_fast`` builds
    it), else the frame's (source system, source component), its message not built. None
    wherever ``parse_fast`` is None for a reason the frames show (``_plain_frames``: every frame
    is checked, CRC included, skipped or not), and when a wanted frame fails to decode: the
    caller then takes ``Codec.parse``.

    One pass with ``_plain_frames``'s checks written out: a frame not wanted is checked, CRC
    included, but its payload is never cut out (issue 17: ``gcs lissajous``'s cost per
    telemetry datagram, most of whose frames it does not read)."""
    n = len(data)
    i = 0
    out: list = []
    layouts = _LAYOUTS
    crc16 = _mcrf4xx
    header = _V2_HEADER.unpack_from
    marker = mavlink2.PROTOCOL_MARKER_V2
    shortest = _V2_HEADER_LEN + _CRC_LEN
    while i < n:
        if n - i < shortest or data[i] != marker:
            return None
        end = i + shortest + data[i + 1]
        if data[i + 2] != 0 or end > n:  # an incompat flag (signed): not the plain case
            return None
        msg_id = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        layout = layouts.get(msg_id) or _layout(msg_id)
        if layout is None:
            return None
        if crc16(layout.crc_extra_byte, crc16(data[i + 1:end - 2], 0xFFFF)) != \
                data[end - 2] | data[end - 1] << 8:
            return None
        if msg_id not in wanted:
            out.append((data[i + 5], data[i + 6]))
            i = end
            continue
        payload = data[i + _V2_HEADER_LEN:end - 2]
        size = layout.size
        if len(payload) < size:  # MAVLink 2 trims trailing zero bytes: restore them
            payload += bytes(size - len(payload))
        try:
            msg = layout.type(*layout.fields(payload[:size]))
        except Exception:  # noqa: BLE001 - pymavlink's decode calls this a bad frame
            return None
        magic, mlen, incompat, compat, seq, sys_id, comp_id, id_low, id_high = header(data, i)
        msgbuf = bytearray(data[i:end])
        msg._signed = False
        msg._msgbuf = msgbuf
        msg._payload = msgbuf[6:-2]  # sic: what pymavlink's decode stores (as parse_fast)
        msg._crc = data[end - 2] | data[end - 1] << 8
        msg._header = mavlink2.MAVLink_header(id_low | id_high << 16, incompat, compat, mlen,
                                              seq, sys_id, comp_id)
        out.append(msg)
        i = end
    return out or None


# === the plant's per-step link (issue 17: the lockstep pair's cost per step) ====================
# The truth world's state datagram and the actuator answer, byte for byte what the encoders and
# decoders above give, with the per-step work written out: the constant tail of each payload
# packed once, no per-field conversions (struct converts the same way), one call per datagram.

_ODOMETRY_HEAD = struct.Struct("<Qfff4fffffff")  # time_usec, x, y, z, q (w, x, y, z), v, rates
_ODOMETRY_TAIL = struct.Struct("<21f21fBBBBb").pack(
    *_UNKNOWN_COVARIANCE, *_UNKNOWN_COVARIANCE, mavlink2.MAV_FRAME_LOCAL_NED,
    mavlink2.MAV_FRAME_LOCAL_NED, 0, mavlink2.MAV_ESTIMATOR_TYPE_NAIVE, 100)
_HIL_SENSOR_HEAD = struct.Struct("<Qffffff")  # time_usec, accel, gyro
_HIL_SENSOR_TAIL = struct.Struct("<7fIB").pack(*(0.0,) * 7, HIL_SENSOR_ACCEL_GYRO, 0)
assert _ODOMETRY_HEAD.size + len(_ODOMETRY_TAIL) == _ODOMETRY.unpacker.size
assert _HIL_SENSOR_HEAD.size + len(_HIL_SENSOR_TAIL) == _HIL_SENSOR.unpacker.size
# The state datagram's frames up to their constant tails in one pack each: the V2 header
# (_V2_HEADER's fields) then the payload's head. Their lengths never change: ODOMETRY's last
# byte (quality 100) is not zero, so nothing is trimmed; HIL_SENSOR's trailing zeros trimmed on
# the wire (the flags' high bytes and the sensor id) are cut from its tail once, here.
_ODOMETRY_FRAME_HEAD = struct.Struct("<BBBBBBBHB" + _ODOMETRY_HEAD.format[1:])
_HIL_SENSOR_FRAME_HEAD = struct.Struct("<BBBBBBBHB" + _HIL_SENSOR_HEAD.format[1:])
_HIL_SENSOR_WIRE_TAIL = _HIL_SENSOR_TAIL.rstrip(b"\x00")
_HIL_SENSOR_WIRE_LEN = _HIL_SENSOR_HEAD.size + len(_HIL_SENSOR_WIRE_TAIL)
assert _ODOMETRY_TAIL[-1] != 0 and _HIL_SENSOR_WIRE_TAIL[-1] != 0
_ODOMETRY_CRC_EXTRA = bytes((_ODOMETRY.crc_extra,))
_HIL_SENSOR_CRC_EXTRA = bytes((_HIL_SENSOR.crc_extra,))
_HIL_ACTUATOR_CONTROLS_CRC_EXTRA = bytes((_HIL_ACTUATOR_CONTROLS.crc_extra,))
_HIL_ACTUATOR_CONTROLS_UNPACK = _HIL_ACTUATOR_CONTROLS.unpacker.unpack
_HIL_ACTUATOR_CONTROLS_SIZE = _HIL_ACTUATOR_CONTROLS.unpacker.size


def encode_state_datagram(codec: Codec, time_usec: int, state) -> bytes:
    """``codec.encode_odometry(time_usec, state) + codec.encode_hil_sensor(time_usec,
    state.specific_force_m_s2, state.body_rate_rad_s)``, byte for byte (sequence numbers
    included): the truth world's state datagram, the plant's send path at every step. Frames
    as those two say (``state`` a ``PlantState``-like; time_usec µs of simulation time)."""
    if not codec._plain():
        return (codec.encode_odometry(time_usec, state)
                + codec.encode_hil_sensor(time_usec, state.specific_force_m_s2,
                                          state.body_rate_rad_s))
    t = int(time_usec)
    p, v, w, q = state.position_m, state.velocity_m_s, state.body_rate_rad_s, state.attitude
    a = state.specific_force_m_s2
    mav = codec._mav
    seq, src, comp = mav.seq, mav.srcSystem, mav.srcComponent
    crc16, crc_pack = _mcrf4xx, _CRC.pack
    # ODOMETRY (#331), whole: its header and head in one pack, then the constant tail
    frame = _ODOMETRY_FRAME_HEAD.pack(253, _ODOMETRY_SIZE, 0, 0, seq, src, comp, 331, 0, t, p[0],
                                      p[1], p[2], q[3], q[0], q[1], q[2], v[0], v[1], v[2], w[0],
                                      w[1], w[2]) + _ODOMETRY_TAIL
    odometry = frame + crc_pack(crc16(_ODOMETRY_CRC_EXTRA, crc16(frame[1:], 0xFFFF)))
    # HIL_SENSOR (#107): accel and gyro, the rest zero and not flagged (sensor id 0), trimmed
    frame = _HIL_SENSOR_FRAME_HEAD.pack(253, _HIL_SENSOR_WIRE_LEN, 0, 0, (seq + 1) % 256, src,
                                        comp, 107, 0, t, a[0], a[1], a[2], w[0], w[1], w[2]
                                        ) + _HIL_SENSOR_WIRE_TAIL
    mav.seq = (seq + 2) % 256
    return odometry + frame + crc_pack(crc16(_HIL_SENSOR_CRC_EXTRA, crc16(frame[1:], 0xFFFF)))


def decode_actuators_fast(data: bytes) -> tuple[int, tuple[float, ...], bool] | None:
    """``Codec.decode_actuators_datagram(data)`` (the same value for every datagram), with the
    checks of its one case written out: one intact, unsigned HIL_ACTUATOR_CONTROLS frame ->
    (time_usec, the 16 controls, armed); anything else goes to it."""
    n = len(data)
    if (n < 12 or data[0] != 253 or data[2] or n != 12 + data[1] or data[7] != 93 or data[8]
            or data[9] or data[1] > _HIL_ACTUATOR_CONTROLS_SIZE):
        return Codec.decode_actuators_datagram(data)
    crc = data[n - 2] | data[n - 1] << 8
    if _mcrf4xx(_HIL_ACTUATOR_CONTROLS_CRC_EXTRA, _mcrf4xx(data[1:n - 2], 0xFFFF)) != crc:
        return None
    payload = data[10:n - 2]
    if len(payload) < _HIL_ACTUATOR_CONTROLS_SIZE:  # MAVLink 2 trims trailing zero bytes
        payload += bytes(_HIL_ACTUATOR_CONTROLS_SIZE - len(payload))
    f = _HIL_ACTUATOR_CONTROLS_UNPACK(payload)  # time, flags, 16 controls, mode
    return f[0], f[2:18], bool(f[18] & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)


# === issue 17, second round (helper L): lean framing for every encoder =========================
# ``Codec._pack_lean`` frames a message as ``Codec._pack`` does (pymavlink's ``msg.pack``), the
# payload from the message's own generated ``pack`` (its one struct call) and the rest by
# ``_pack_payload``: pymavlink's framing builds a header object and a bytearray and runs its CRC
# byte by byte in Python (~20 µs a frame); ``tests/test_codec_lean.py`` holds them equal.

def _payload_only(mav, crc_extra: int, payload: bytes, force_mavlink1: bool = False) -> bytes:
    """Stands in for ``MAVLink_message._pack`` on one message: the payload, unframed."""
    return payload


def encode_true_odometry(codec: Codec, time_usec: int, state) -> bytes:
    """``codec.encode_odometry(time_usec, state)``, byte for byte (sequence number included),
    with ``encode_state_datagram``'s lean ODOMETRY: the sensor world's first frame (the true
    state) at every step. Frames as ``Codec.encode_odometry``."""
    if not codec._plain():
        return codec.encode_odometry(time_usec, state)
    p, v, w, q = state.position_m, state.velocity_m_s, state.body_rate_rad_s, state.attitude
    mav = codec._mav
    seq = mav.seq
    # its last byte (quality 100) is not zero: nothing trimmed, the length is the size
    frame = _V2_HEADER.pack(253, _ODOMETRY_SIZE, 0, 0, seq, mav.srcSystem, mav.srcComponent,
                            331, 0) + _ODOMETRY_HEAD.pack(
        int(time_usec), p[0], p[1], p[2], q[3], q[0], q[1], q[2], v[0], v[1], v[2], w[0], w[1],
        w[2]) + _ODOMETRY_TAIL
    mav.seq = (seq + 1) % 256
    return frame + _CRC.pack(_mcrf4xx(_ODOMETRY_CRC_EXTRA, _mcrf4xx(frame[1:], 0xFFFF)))
