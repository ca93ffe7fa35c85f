"""The compiled state datagram (autopilot/codec_kernels.py) against the reference encoder
(``autopilot.codec.encode_state_datagram``): the same bytes for random states, sequence numbers
that wrap, extreme and signed-zero floats, and the reference's error where a float does not fit
a float32. The lockstep flight with it (``sitl demo --fast``) is tests/test_fast_path.py's."""

from __future__ import annotations

import math
import random
import struct

import numpy as np
import pytest

from autopilot import jit
from autopilot.codec import Codec, encode_state_datagram

pytestmark = pytest.mark.skipif(not jit.AVAILABLE, reason=jit.MISSING_REASON)

INDEX = list(range(16))


class State:
    def __init__(self, v):
        self.position_m = tuple(v[0:3])
        self.attitude = (v[4], v[5], v[6], v[3])  # x y z w (VALUES has w first)
        self.velocity_m_s = tuple(v[7:10])
        self.body_rate_rad_s = tuple(v[10:13])
        self.specific_force_m_s2 = tuple(v[13:16])


def _values(rng: random.Random) -> list[float]:
    pick = rng.random()
    if pick < 0.1:   # values at the edges of float32: subnormal, huge, signed zeros, NaN
        pool = [0.0, -0.0, 1e-45, -1e-40, 3.4e38, -3.4e38, 1e-300, math.nan, math.inf,
                -math.inf, 3.4028234663852886e38]
        return [rng.choice(pool) for _ in range(16)]
    scale = 10.0 ** rng.uniform(-6, 4)
    return [rng.gauss(0.0, scale) for _ in range(16)]


def test_the_kernel_gives_the_reference_bytes():
    from autopilot.codec_kernels import StateDatagramKernel
    rng = random.Random(17)
    ref, fast = Codec(1, 1), Codec(1, 1)
    kernel = StateDatagramKernel(fast, INDEX)
    for k in range(3000):   # > 256 datagrams of two frames: the sequence number wraps
        v = _values(rng)
        t = rng.choice((0, k * 2000, rng.getrandbits(63)))  # int64 in the kernel
        want = encode_state_datagram(ref, t, State(v))
        got = kernel.encode(t, np.array(v))
        assert got == want, (k, v)
        assert fast._mav.seq == ref._mav.seq


def test_a_float_beyond_float32_goes_to_the_reference_which_refuses_it():
    from autopilot.codec_kernels import StateDatagramKernel
    codec = Codec(1, 1)
    kernel = StateDatagramKernel(codec, INDEX)
    v = [0.0] * 16
    v[8] = 1e39  # vy
    seq = codec._mav.seq
    assert kernel.encode(2000, np.array(v)) is None
    assert codec._mav.seq == seq   # nothing sent: the sequence number is the caller's still
    with pytest.raises(OverflowError):
        encode_state_datagram(Codec(1, 1), 2000, State(v))


def test_the_kernel_refuses_a_signing_codec_and_a_wrong_index():
    from autopilot.codec_kernels import StateDatagramKernel
    with pytest.raises(ValueError):
        StateDatagramKernel(Codec(1, 1, signing_key=b"k" * 32), INDEX)
    with pytest.raises(ValueError):
        StateDatagramKernel(Codec(1, 1), INDEX[:15])


def _odometry(codec: Codec, t: int, v: list[float], frame: int, child: int,
              covariance: float, quality: int) -> bytes:
    """An ODOMETRY frame of our own making (zero covariances and quality 0: a payload MAVLink 2
    trims deep into its floats)."""
    from autopilot.codec import _ODOMETRY
    payload = _ODOMETRY.unpacker.pack(t, v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8],
                                      v[9], v[10], v[11], v[12], *([covariance] * 21),
                                      *([covariance] * 21), frame, child, 0, 0, quality)
    return codec._pack_payload(_ODOMETRY, payload)


def _datagrams(rng: random.Random):
    """State datagrams of every kind the autopilot's receive path meets, and broken ones."""
    from pymavlink.dialects.v20 import common as m
    from autopilot.estimation.samples import ImuSample, MagSample, SensorFrame
    codec = Codec(1, 1)
    for k in range(1500):
        v = _values(rng)
        if rng.random() < 0.5:  # a plausible, unit-ish attitude
            v[3:7] = [rng.gauss(0.0, 1.0) for _ in range(4)]
        if rng.random() < 0.05:
            v[3:7] = [0.0, 0.0, 0.0, 0.0]   # no attitude: the reference refuses it
        t = rng.choice((k * 2000, rng.getrandbits(64)))
        kind = rng.random()
        if kind < 0.3:
            data = encode_state_datagram(codec, t, State(v))
        elif kind < 0.45:
            data = codec.encode_odometry(t, State(v))
        elif kind < 0.75:
            frame = rng.choice((m.MAV_FRAME_LOCAL_NED, m.MAV_FRAME_LOCAL_NED,
                                m.MAV_FRAME_LOCAL_FRD))
            child = rng.choice((m.MAV_FRAME_LOCAL_NED, m.MAV_FRAME_BODY_FRD,
                                m.MAV_FRAME_LOCAL_FRD))
            data = _odometry(codec, t % 2**64, v, frame, child, rng.choice((0.0, math.nan)),
                             rng.choice((0, 100)))
        else:
            imu = ImuSample(t, tuple(v[13:16]), tuple(v[10:13]), 0.002)
            mag = MagSample(t, (0.2, 0.0, 0.4)) if rng.random() < 0.3 else None
            data = codec.encode_odometry(t, State(v)) + codec.encode_sensor_frame(
                t, SensorFrame(imu=imu, mag=mag))   # the sensor world's HIL_SENSOR
        if rng.random() < 0.15 and data:   # damaged: a flipped bit, a cut, a byte more
            b = bytearray(data)
            what = rng.random()
            if what < 0.5:
                b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            elif what < 0.8:
                del b[rng.randrange(len(b)):]
            else:
                b.append(rng.randrange(256))
            data = bytes(b)
        yield data


def _same(want, got) -> bool:
    if want is None or got is None:
        return want is got
    (t0, s0), (t1, s1) = want, got
    if t0 != t1:
        return False
    a = s0.position_m + s0.velocity_m_s + s0.attitude + s0.body_rate_rad_s
    b = s1.position_m + s1.velocity_m_s + s1.attitude + s1.body_rate_rad_s
    return [struct.pack("<d", x) for x in a] == [struct.pack("<d", x) for x in b]


def test_the_decode_kernel_reads_what_the_reference_reads():
    """Every datagram: the same (time_usec, VehicleState) to the bit, or None for both."""
    from autopilot.codec_kernels import _TABLE, StateDecodeKernel, decode_state_datagram
    kernel = StateDecodeKernel()
    rng = random.Random(29)
    answered = refused = 0
    for data in _datagrams(rng):
        want = Codec.decode_state_datagram(data)
        assert _same(want, kernel.decode(data)), data.hex()
        ok, _ = decode_state_datagram(data, kernel.out, kernel.f32, kernel.f32_bytes, _TABLE)
        answered += ok
        refused += want is None
    print(f"{answered} answered by the kernel, {refused} refused by the reference")
    assert answered > 400 and refused > 200   # both cases met, most by the kernel itself


def _flat(x):
    """A decoded answer as a list of comparable atoms: floats by their bits."""
    import dataclasses
    if x is None or isinstance(x, (bool, int, str)):
        return [x]
    if isinstance(x, float):
        return [struct.pack("<d", x)]
    if dataclasses.is_dataclass(x):
        return [type(x).__name__] + _flat([getattr(x, f.name) for f in dataclasses.fields(x)])
    return ["("] + [a for item in x for a in _flat(item)] + [")"]


def _sensor_datagrams(rng: random.Random):
    """The sensor world's datagrams (``sitl-plant`` in its sensor world sends the true
    ODOMETRY then ``encode_sensor_frame``'s frames): every mix of parts, odd frames and
    attitudes, times beyond int64, and damaged ones."""
    from pymavlink.dialects.v20 import common as m
    from autopilot.codec import encode_true_odometry
    from autopilot.estimation.samples import (BaroSample, GpsSample, ImuSample, MagSample,
                                              MocapSample, SensorFrame)
    codec = Codec(1, 1)
    for k in range(1500):
        v = _values(rng)
        if rng.random() < 0.6:  # a plausible, unit-ish attitude
            v[3:7] = [rng.gauss(0.0, 1.0) for _ in range(4)]
        if rng.random() < 0.03:
            v[3:7] = [0.0, 0.0, 0.0, 0.0]   # no attitude: the reference refuses it
        t = rng.choice((k * 2000, k * 2000, rng.getrandbits(64)))
        ts = t if rng.random() < 0.9 else rng.getrandbits(64)
        kind = rng.random()
        if kind < 0.7:
            truth = encode_true_odometry(codec, t, State(v))
        elif kind < 0.9:
            truth = _odometry(codec, t, v, rng.choice((m.MAV_FRAME_LOCAL_NED,
                                                       m.MAV_FRAME_LOCAL_FRD)),
                              rng.choice((m.MAV_FRAME_LOCAL_NED, m.MAV_FRAME_BODY_FRD)),
                              rng.choice((0.0, 0.5)), rng.choice((0, 100)))
        else:
            truth = b""
        parts = {}
        if rng.random() < 0.95:
            parts["imu"] = ImuSample(ts, tuple(v[13:16]), tuple(v[10:13]), 0.002)
        if rng.random() < 0.3:
            parts["mag"] = MagSample(ts, tuple(rng.gauss(0.0, 0.5) for _ in range(3)))
        if rng.random() < 0.2:
            parts["baro"] = BaroSample(ts, rng.uniform(900.0, 1000.0), rng.uniform(0.0, 900.0),
                                       rng.choice((15.0, 0.0)))
        if rng.random() < 0.05:
            parts["gps"] = GpsSample(ts, tuple(v[0:3]), tuple(v[7:10]), 0.5, 0.8)
        if rng.random() < 0.03:
            parts["mocap"] = MocapSample(ts, tuple(v[0:3]), (0.0, 0.0, 0.0, 1.0), 0.01, 0.01)
        try:
            data = truth + codec.encode_sensor_frame(ts, SensorFrame(**parts))
        except (ValueError, OverflowError, struct.error):
            continue   # a part the wire cannot carry
        if rng.random() < 0.1 and data:   # damaged: a flipped bit, a cut, a byte more
            b = bytearray(data)
            what = rng.random()
            if what < 0.5:
                b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            elif what < 0.8:
                del b[rng.randrange(len(b)):]
            else:
                b.append(rng.randrange(256))
            data = bytes(b)
        yield data


def test_the_sensor_decode_kernel_reads_what_the_reference_reads():
    """Every sensor-world datagram: the same (stamp, truth, SensorFrame) to the bit, or None
    for both; the kernel itself answers the usual ones (the truth and HIL_SENSOR alone)."""
    from autopilot.codec_kernels import _TABLE, SensorDecodeKernel, decode_sensor_datagram
    kernel = SensorDecodeKernel()
    rng = random.Random(31)
    answered = refused = 0
    for data in _sensor_datagrams(rng):
        for dt in (0.002, 0.004):
            want = Codec.decode_sim_datagram(data, dt)
            assert _flat(want) == _flat(kernel.decode(data, dt)), data.hex()
        ok = decode_sensor_datagram(data, kernel.out, kernel.f32, kernel.f32_bytes, _TABLE)[0]
        answered += ok
        refused += want is None
    print(f"{answered} answered by the kernel, {refused} refused by the reference")
    assert answered > 500 and refused > 50   # both cases met, most by the kernel itself
