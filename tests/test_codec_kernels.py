"""The compiled state datagram (autopilot/codec_kernels.py) against the reference encoder
(``autopilot.codec.encode_state_datagram``): the same bytes for random states, sequence numbers
that wrap, extreme and signed-zero floats, and the reference's error where a float does not fit
a float32. The lockstep flight with it (``sitl demo --fast``) is tests/test_fast_path.py's."""

from __future__ import annotations

import math
import random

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
