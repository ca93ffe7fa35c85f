"""The plant's per-step codec (issue 17): ``encode_state_datagram`` and ``decode_actuators_fast``
give byte for byte, value for value, what the general encoders and decoders give."""

from __future__ import annotations

import math
import random

from autopilot.codec import Codec, decode_actuators_fast, encode_state_datagram
from sitl_plant.dynamics import PlantState

KEY = bytes(range(32))


def _states(rng: random.Random, n: int):
    for _ in range(n):
        q = [rng.uniform(-1.0, 1.0) for _ in range(4)]
        norm = math.sqrt(sum(x * x for x in q))
        yield PlantState(rng.uniform(0.0, 100.0),
                         tuple(rng.uniform(-50.0, 50.0) for _ in range(3)),
                         tuple(rng.uniform(-5.0, 5.0) for _ in range(3)),
                         tuple(x / norm for x in q),
                         tuple(rng.uniform(-3.0, 3.0) for _ in range(3)),
                         False, (0.0, 0.0, rng.uniform(-20.0, 0.0)))
    yield PlantState(0.0, (0, 0, 0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0))


def test_state_datagram_is_the_two_encoders_bytes_sequence_numbers_included():
    rng = random.Random(17)
    fast, plain = Codec(1, 1), Codec(1, 1)
    for k, st in enumerate(_states(rng, 300)):  # 300 > 128: the sequence number wraps
        t = k * 2000
        want = (plain.encode_odometry(t, st)
                + plain.encode_hil_sensor(t, st.specific_force_m_s2, st.body_rate_rad_s))
        assert encode_state_datagram(fast, t, st) == want
        assert fast._mav.seq == plain._mav.seq
    # signed: the general encoders (timestamps from the wall clock, so only the shape compares)
    signed = Codec(1, 1, signing_key=KEY)
    out = encode_state_datagram(signed, 0, st)
    assert len(out) == len(Codec(1, 1, signing_key=KEY).encode_odometry(0, st)
                           + Codec(1, 1, signing_key=KEY).encode_hil_sensor(
                               0, st.specific_force_m_s2, st.body_rate_rad_s))


def test_actuators_fast_decode_agrees_on_good_and_bad_datagrams():
    rng = random.Random(93)
    ap = Codec(1, 1)
    datagrams = []
    for k in range(200):
        controls = [rng.uniform(0.0, 1.0) for _ in range(rng.choice((4, 8, 16)))]
        if k % 7 == 0:
            controls = [0.0] * 4  # trailing zeros trimmed on the wire
        datagrams.append(ap.encode_actuators(k * 2000, controls, bool(k % 2), bool(k % 3)))
    good = list(datagrams)
    for d in good[:50]:
        b = bytearray(d)
        b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)  # a flipped bit anywhere
        datagrams.append(bytes(b))
        datagrams.append(d[:rng.randrange(len(d))])  # cut short
        datagrams.append(d + good[0])  # two frames
        datagrams.append(d + b"\x00")  # a stray byte
    datagrams += [b"", b"\xfd", ap.encode_heartbeat(), Codec(1, 1, signing_key=KEY).encode_actuators(
        0, [0.5] * 4, True)]
    seen_none = 0
    for d in datagrams:
        want = Codec.decode_actuators_datagram(d)
        assert decode_actuators_fast(d) == want
        seen_none += want is None
    assert seen_none > 100  # the bad ones were refused, not decoded by luck
    assert all(decode_actuators_fast(d) is not None for d in good)
