"""The truth world's state datagram as a compiled kernel, byte for byte: ``autopilot.codec``'s
``encode_state_datagram`` (ODOMETRY #331 then HIL_SENSOR #107, MAVLink 2, unsigned) for
``sitl-plant --fast``, which sends one at every attitude step.

Both frames have a fixed length whatever the state: MAVLink 2 trims a payload's trailing zero
bytes, and each payload ends in constants after its last float (ODOMETRY: quality 100, never
zero, so nothing is trimmed; HIL_SENSOR: the zero mag, pressure and temperature fields, then
``fields_updated`` = accel and gyro, non-zero, then the zero sensor id, trimmed). So a template
(the reference encoder's own bytes for one state) is filled in place: the two sequence numbers,
``time_usec`` (u64, both frames), the sixteen floats as float32 (ODOMETRY x y z, q w x y z,
vx vy vz, roll/pitch/yaw speed; HIL_SENSOR accel x y z, gyro x y z = the same body rates), and
the two CRCs (CRC-16/MCRF4XX with each message's CRC_EXTRA).

float32: a store of the float64 into a float32 array is the C cast CPython's ``struct`` uses
(round to nearest even). Where CPython's ``struct`` raises OverflowError (a finite value that
rounds to infinity), the kernel gives up and the caller takes the reference encoder, which
raises it. ``tests/test_codec_kernels.py`` compares the bytes with the reference's.

The sensor world's datagram at most ticks (the true ODOMETRY then HIL_SENSOR, no GPS fix or
mocap pose) is decoded by ``decode_sensor_datagram`` in the same way (``SensorDecodeKernel``:
``Codec.decode_sim_datagram``'s answer, the reference taking every other datagram).

This module imports numba (through ``autopilot.jit``): only ``--fast`` processes load it.
"""

from __future__ import annotations

import numpy as np

from autopilot import codec as _codec
from autopilot.jit import njit

VALUES = ("x", "y", "z", "qw", "qx", "qy", "qz", "vx", "vy", "vz", "rollspeed", "pitchspeed",
          "yawspeed", "xacc", "yacc", "zacc")
"""The sixteen values ``encode`` takes, in this order (gyro = the three body rates)."""

_TABLE = np.array(_codec._MCRF4XX_TABLE, dtype=np.int64)


@njit
def _crc(buf, start, stop, extra, table):
    """CRC-16/MCRF4XX of buf[start:stop] then the byte ``extra`` (MAVLink's frame checksum);
    buf a uint8 array (a datagram being filled in) or bytes (one received)."""
    crc = 0xFFFF
    for i in range(start, stop):
        crc = (crc >> 8) ^ table[(crc ^ buf[i]) & 0xFF]
    return (crc >> 8) ^ table[(crc ^ extra) & 0xFF]


@njit
def _put_u64(buf, at, value):
    for j in range(8):
        buf[at + j] = (value >> (8 * j)) & 0xFF


@njit
def _put_f32(buf, at, x, f32, f32_bytes):
    """buf[at:at + 4] = x as float32, little-endian; False where ``struct`` would raise."""
    f32[0] = x
    if np.isinf(f32[0]) and not np.isinf(x):
        return False
    for j in range(4):
        buf[at + j] = f32_bytes[j]
    return True


@njit
def fill_state_datagram(buf, layout, time_usec, seq, values, index, f32, f32_bytes, table):
    """Write one state datagram into the template ``buf`` (uint8) in place.

    layout : int64[8] = ODOMETRY frame start, its payload start, its CRC position, its
    CRC_EXTRA; the same four for HIL_SENSOR. values[index[k]] is ``VALUES[k]``. seq : the first
    frame's sequence number (the second's is seq + 1 mod 256). False (buf unusable) where a
    float does not fit a float32."""
    o0, op, oc, ox, h0, hp, hc, hx = (layout[0], layout[1], layout[2], layout[3], layout[4],
                                      layout[5], layout[6], layout[7])
    buf[o0 + 4] = seq & 0xFF
    buf[h0 + 4] = (seq + 1) & 0xFF
    _put_u64(buf, op, time_usec)
    _put_u64(buf, hp, time_usec)
    for k in range(13):   # ODOMETRY's floats, after time_usec
        if not _put_f32(buf, op + 8 + 4 * k, values[index[k]], f32, f32_bytes):
            return False
    for k in range(3):    # HIL_SENSOR: accel, then gyro (the body rates)
        if not _put_f32(buf, hp + 8 + 4 * k, values[index[13 + k]], f32, f32_bytes):
            return False
        if not _put_f32(buf, hp + 20 + 4 * k, values[index[10 + k]], f32, f32_bytes):
            return False
    crc = _crc(buf, o0 + 1, oc, ox, table)
    buf[oc] = crc & 0xFF
    buf[oc + 1] = crc >> 8
    crc = _crc(buf, h0 + 1, hc, hx, table)
    buf[hc] = crc & 0xFF
    buf[hc + 1] = crc >> 8
    return True


class _Zero:
    """A state of zeros (the template's; its floats are all overwritten)."""
    position_m = velocity_m_s = body_rate_rad_s = specific_force_m_s2 = (0.0, 0.0, 0.0)
    attitude = (0.0, 0.0, 0.0, 1.0)


class StateDatagramKernel:
    """``encode_state_datagram(codec, time_usec, state)`` from an array of floats.

    codec : the sender's Codec (unsigned; its sequence number advances by two per datagram, as
    the reference's does). index : int[16], where each of ``VALUES`` lies in the array
    ``encode`` gets (e.g. the plant kernel's state array)."""

    def __init__(self, codec: _codec.Codec, index) -> None:
        if not codec._plain():
            raise ValueError("the state datagram kernel frames unsigned messages only")
        self.codec = codec
        self.index = np.asarray(index, dtype=np.int64)
        if self.index.shape != (len(VALUES),):
            raise ValueError(f"index: {len(VALUES)} positions, one per value of VALUES")
        # the template: the reference's bytes for a zero state, on a scratch codec with the
        # same ids (the sender's sequence number is left alone)
        scratch = _codec.Codec(codec._mav.srcSystem, codec._mav.srcComponent)
        template = _codec.encode_state_datagram(scratch, 0, _Zero())
        self.buf = np.frombuffer(bytearray(template), dtype=np.uint8).copy()
        plen = template[1]
        h0 = 10 + plen + 2
        hlen = template[h0 + 1]
        if template[h0] != 253 or h0 + 10 + hlen + 2 != len(template):
            raise AssertionError("the state datagram's layout is not ODOMETRY + HIL_SENSOR")
        self.layout = np.array([0, 10, 10 + plen, _codec._ODOMETRY_CRC_EXTRA[0],
                                h0, h0 + 10, h0 + 10 + hlen, _codec._HIL_SENSOR_CRC_EXTRA[0]],
                               dtype=np.int64)
        self.f32 = np.zeros(1, dtype=np.float32)
        self.f32_bytes = self.f32.view(np.uint8)
        # the first call compiles the kernel or loads its machine code: here, on a copy
        fill_state_datagram(self.buf.copy(), self.layout, 0, 0,
                            np.zeros(int(self.index.max()) + 1), self.index, self.f32,
                            self.f32_bytes, _TABLE)

    def encode(self, time_usec: int, values) -> bytes | None:
        """The datagram for ``values`` (float64 array, ``index``'s layout) at ``time_usec``
        (µs), or None where the reference must encode it (a float beyond float32: it raises)."""
        mav = self.codec._mav
        seq = mav.seq
        if not fill_state_datagram(self.buf, self.layout, int(time_usec), seq, values,
                                   self.index, self.f32, self.f32_bytes, _TABLE):
            return None
        mav.seq = (seq + 2) % 256
        return self.buf.tobytes()


# --- the autopilot's side: the state datagram decoded ---------------------------------------

_ODOMETRY_ID = _codec._ODOMETRY.id
_HIL_SENSOR_ID = _codec._HIL_SENSOR.id
_ODOMETRY_CRC = _codec._ODOMETRY.crc_extra
_HIL_SENSOR_CRC = _codec._HIL_SENSOR.crc_extra
_ODOMETRY_SIZE = _codec._ODOMETRY_SIZE
_HIL_SENSOR_SIZE = _codec._HIL_SENSOR_SIZE
_MAGIC = _codec._MAGIC_V2
_LOCAL_NED = _codec._FRAME_LOCAL_NED
_ACCEL_GYRO = _codec.HIL_SENSOR_ACCEL_GYRO
_MIN = _codec._FRAME_MIN


@njit
def _byte(data, start, stop, i):
    """Payload byte i of a frame whose payload is data[start:stop] (trimmed: zeros beyond)."""
    return data[start + i] if start + i < stop else 0


@njit
def _f32_at(data, start, stop, i, f32, f32_bytes):
    for j in range(4):
        f32_bytes[j] = _byte(data, start, stop, i + j)
    return np.float64(f32[0])


@njit
def decode_state_datagram(data, out, f32, f32_bytes, table):
    """``Codec.decode_state_datagram(data)`` for its one flown case (an intact ODOMETRY in
    MAV_FRAME_LOCAL_NED with child frame LOCAL_NED, alone or followed by an intact IMU-only
    HIL_SENSOR ending the datagram): True and out[0:13] = position (3), velocity (3), attitude
    normalised (x y z w), body rate (3), out_time (returned) = time_usec. False where the
    reference's answer is anything else (None, a body-frame velocity to rotate, a time beyond
    int64): the caller asks the reference. data : bytes."""
    n = len(data)
    if n < _MIN or data[0] != _MAGIC or data[2] != 0 or data[7] != (_ODOMETRY_ID & 0xFF) or \
            data[8] != ((_ODOMETRY_ID >> 8) & 0xFF) or data[9] != (_ODOMETRY_ID >> 16):
        return False, 0
    end = _MIN + data[1]
    if end > n or _crc(data, 1, end - 2, _ODOMETRY_CRC, table) != (
            data[end - 2] | data[end - 1] << 8):
        return False, 0
    if end != n:  # the IMU-only HIL_SENSOR, the datagram's last frame
        if n - end < _MIN or data[end] != _MAGIC or data[end + 2] != 0 or \
                data[end + 7] != (_HIL_SENSOR_ID & 0xFF) or \
                data[end + 8] != ((_HIL_SENSOR_ID >> 8) & 0xFF) or \
                data[end + 9] != (_HIL_SENSOR_ID >> 16) or _MIN + data[end + 1] != n - end or \
                _crc(data, end + 1, n - 2, _HIL_SENSOR_CRC, table) != (
                    data[n - 2] | data[n - 1] << 8):
            return False, 0
        s0, s1 = end + 10, n - 2
        flags = 0
        for j in range(4):
            flags |= _byte(data, s0, s1, 60 + j) << (8 * j)
        if flags & ~_ACCEL_GYRO:
            return False, 0
    p0, p1 = 10, end - 2
    if _byte(data, p0, p1, 228) != _LOCAL_NED or _byte(data, p0, p1, 229) != _LOCAL_NED:
        return False, 0
    if _byte(data, p0, p1, 7) >= 0x80:
        return False, 0
    t = 0
    for j in range(8):
        t |= _byte(data, p0, p1, j) << (8 * j)
    # wire order: x y z, q (w x y z), vx vy vz, rollspeed pitchspeed yawspeed
    x = _f32_at(data, p0, p1, 8, f32, f32_bytes)
    y = _f32_at(data, p0, p1, 12, f32, f32_bytes)
    z = _f32_at(data, p0, p1, 16, f32, f32_bytes)
    qw = _f32_at(data, p0, p1, 20, f32, f32_bytes)
    qx = _f32_at(data, p0, p1, 24, f32, f32_bytes)
    qy = _f32_at(data, p0, p1, 28, f32, f32_bytes)
    qz = _f32_at(data, p0, p1, 32, f32, f32_bytes)
    norm = np.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if not norm > 0.0 or not np.isfinite(norm):
        return False, 0
    out[0], out[1], out[2] = x, y, z
    for k in range(3):
        out[3 + k] = _f32_at(data, p0, p1, 36 + 4 * k, f32, f32_bytes)
        out[10 + k] = _f32_at(data, p0, p1, 48 + 4 * k, f32, f32_bytes)
    out[6], out[7], out[8], out[9] = qx / norm, qy / norm, qz / norm, qw / norm
    return True, t


class StateDecodeKernel:
    """``Codec.decode_state_datagram`` through the kernel: the same (time_usec, VehicleState)
    or None, the reference answering every datagram the kernel leaves to it."""

    def __init__(self) -> None:
        from autopilot.control.types import VehicleState
        self._state = VehicleState
        self.out = np.zeros(13)
        self.f32 = np.zeros(1, dtype=np.float32)
        self.f32_bytes = self.f32.view(np.uint8)
        # the first call compiles the kernel or loads its machine code: here
        decode_state_datagram(b"", self.out, self.f32, self.f32_bytes, _TABLE)

    def decode(self, data: bytes):
        ok, t = decode_state_datagram(data, self.out, self.f32, self.f32_bytes, _TABLE)
        if not ok:
            return _codec.Codec.decode_state_datagram(data)
        v = self.out.tolist()
        return t, self._state((v[0], v[1], v[2]), (v[3], v[4], v[5]), (v[6], v[7], v[8], v[9]),
                              (v[10], v[11], v[12]))


# --- the autopilot's side, the sensor world: the truth and HIL_SENSOR decoded ------------------

_IMU_BITS = _codec.HIL_SENSOR_IMU
_MAG_BITS = _codec.HIL_SENSOR_MAG
_BARO_BITS = _codec.HIL_SENSOR_BARO


@njit
def _frame_ok(data, at, n, msg_id, crc_extra, table):
    """The end of an intact, unsigned MAVLink 2 frame of ``msg_id`` at data[at:], or -1 (the
    checks of ``codec._plain_frames``)."""
    if n - at < _MIN or data[at] != _MAGIC or data[at + 2] != 0 or \
            data[at + 7] != (msg_id & 0xFF) or data[at + 8] != ((msg_id >> 8) & 0xFF) or \
            data[at + 9] != (msg_id >> 16):
        return -1
    end = at + _MIN + data[at + 1]
    if end > n or _crc(data, at + 1, end - 2, crc_extra, table) != (
            data[end - 2] | data[end - 1] << 8):
        return -1
    return end


@njit
def decode_sensor_datagram(data, out, f32, f32_bytes, table):
    """``Codec.decode_sim_datagram(data, ...)`` for the datagram the plant sends at every tick
    of the sensor world without a GPS fix or a mocap pose: the truth ODOMETRY (intact, frame
    and child frame MAV_FRAME_LOCAL_NED, ``encode_true_odometry``) then an intact HIL_SENSOR
    ending the datagram. Returns (True, the truth's time_usec, the HIL_SENSOR's time_usec, its
    fields_updated) with out[0:13] the truth as decode_state_datagram gives it and
    out[13:26] HIL_SENSOR's 13 floats (wire order: acc 3, gyro 3, mag 3, abs_pressure,
    diff_pressure, pressure_alt, temperature); (False, 0, 0, 0) for any other datagram (the
    caller asks the reference: a GPS fix, a mocap pose, a body-frame velocity, garbage)."""
    n = len(data)
    end = _frame_ok(data, 0, n, _ODOMETRY_ID, _ODOMETRY_CRC, table)
    if end < 0:
        return False, 0, 0, 0
    if _frame_ok(data, end, n, _HIL_SENSOR_ID, _HIL_SENSOR_CRC, table) != n:
        return False, 0, 0, 0
    p0, p1 = 10, end - 2
    s0, s1 = end + 10, n - 2
    if _byte(data, p0, p1, 228) != _LOCAL_NED or _byte(data, p0, p1, 229) != _LOCAL_NED:
        return False, 0, 0, 0
    if _byte(data, p0, p1, 7) >= 0x80 or _byte(data, s0, s1, 7) >= 0x80:
        return False, 0, 0, 0   # a time beyond int64
    t = 0
    ts = 0
    for j in range(8):
        t |= _byte(data, p0, p1, j) << (8 * j)
        ts |= _byte(data, s0, s1, j) << (8 * j)
    flags = 0
    for j in range(4):
        flags |= _byte(data, s0, s1, 60 + j) << (8 * j)
    # ODOMETRY's wire order: x y z, q (w x y z), vx vy vz, rollspeed pitchspeed yawspeed
    qw = _f32_at(data, p0, p1, 20, f32, f32_bytes)
    qx = _f32_at(data, p0, p1, 24, f32, f32_bytes)
    qy = _f32_at(data, p0, p1, 28, f32, f32_bytes)
    qz = _f32_at(data, p0, p1, 32, f32, f32_bytes)
    norm = np.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if not norm > 0.0 or not np.isfinite(norm):
        return False, 0, 0, 0
    for k in range(3):
        out[k] = _f32_at(data, p0, p1, 8 + 4 * k, f32, f32_bytes)
        out[3 + k] = _f32_at(data, p0, p1, 36 + 4 * k, f32, f32_bytes)
        out[10 + k] = _f32_at(data, p0, p1, 48 + 4 * k, f32, f32_bytes)
    out[6], out[7], out[8], out[9] = qx / norm, qy / norm, qz / norm, qw / norm
    for k in range(13):
        out[13 + k] = _f32_at(data, s0, s1, 8 + 4 * k, f32, f32_bytes)
    return True, t, ts, flags


class SensorDecodeKernel:
    """``Codec.decode_sim_datagram`` through ``decode_sensor_datagram``: the same (stamp, truth,
    SensorFrame) or None, the reference answering every datagram the kernel leaves to it (a
    GPS fix's, a mocap pose's, anything unusual)."""

    def __init__(self) -> None:
        from autopilot.control.types import VehicleState
        from autopilot.estimation.samples import BaroSample, ImuSample, MagSample, SensorFrame
        self._state = VehicleState
        self._imu, self._mag, self._baro = ImuSample, MagSample, BaroSample
        self._frame = SensorFrame
        self.out = np.zeros(26)
        self.f32 = np.zeros(1, dtype=np.float32)
        self.f32_bytes = self.f32.view(np.uint8)
        # the first call compiles the kernel or loads its machine code: here
        decode_sensor_datagram(b"", self.out, self.f32, self.f32_bytes, _TABLE)

    def decode(self, data: bytes, imu_dt_s: float, home=_codec.PX4_SITL_HOME):
        ok, t, stamp, flags = decode_sensor_datagram(data, self.out, self.f32, self.f32_bytes,
                                                     _TABLE)
        if not ok:
            return _codec.Codec.decode_sim_datagram(data, imu_dt_s, home)
        v = self.out.tolist()
        imu = mag = baro = None   # codec._hil_sensor_parts
        if flags & _IMU_BITS == _IMU_BITS:
            imu = self._imu(stamp, (v[13], v[14], v[15]), (v[16], v[17], v[18]), float(imu_dt_s))
        if flags & _MAG_BITS == _MAG_BITS:
            mag = self._mag(stamp, (v[19], v[20], v[21]))
        if flags & _BARO_BITS == _BARO_BITS:
            baro = self._baro(stamp, v[22], v[24], v[25])
        truth = self._state((v[0], v[1], v[2]), (v[3], v[4], v[5]), (v[6], v[7], v[8], v[9]),
                            (v[10], v[11], v[12]))
        return stamp, truth, self._frame(imu, mag, baro, None, None)
