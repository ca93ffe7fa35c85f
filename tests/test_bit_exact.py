"""Golden flights and frames: the speed work on the hot paths must not move a single bit.

The golden files in ``tests/data`` were written by ``tests/data/make_golden.py`` from the code
before the optimisation (see that script for when it may be rerun). Every flight here is
deterministic, so the comparison is ``np.array_equal``: same floats, to the last bit.
"""

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from autopilot.codec import Codec
from sitl_plant.scenario import load_scenario

DATA = Path(__file__).resolve().parent / "data"
sys.path.insert(0, str(DATA))
import make_golden  # noqa: E402


def golden(name: str) -> dict[str, np.ndarray]:
    with np.load(DATA / name) as f:
        return {k: f[k] for k in f.files}


def assert_bit_equal(expected: dict[str, np.ndarray], actual: dict[str, np.ndarray]) -> None:
    assert sorted(actual) == sorted(expected)
    for key, want in expected.items():
        got = np.ascontiguousarray(actual[key])
        want = np.ascontiguousarray(want)
        assert got.dtype == want.dtype and got.shape == want.shape, key
        # bitwise: also tells -0.0 from 0.0 and compares NaN payloads
        assert np.array_equal(got, want) and np.array_equal(got.view(np.uint8),
                                                            want.view(np.uint8)), (
            f"{key}: first difference at {np.argwhere(got != want)[:1].tolist()}")


@pytest.mark.parametrize("scenario", make_golden.INPROCESS)
def test_inprocess_flight_is_bit_identical_to_the_golden(scenario):
    want = {k: v for k, v in golden("golden_seed.npz").items() if k.startswith(scenario + "/")}
    assert want
    assert_bit_equal(want, make_golden.inprocess_arrays(scenario))


def test_udp_demo_flight_is_bit_identical_to_the_golden(tmp_path):
    """`sitl demo`'s path: codec, commander, targets, telemetry and the cascade over UDP."""
    assert_bit_equal(golden("golden_demo.npz"), make_golden.demo_arrays(tmp_path))


def test_the_seed_golden_is_every_step():
    g = golden("golden_seed.npz")
    scenario = load_scenario("seed")
    assert g["seed/time_s"].shape == (round(scenario.duration_s
                                            * scenario.controller.attitude_hz) + 1,)


# --- the codec ---------------------------------------------------------------------------------

def reference_parse(data: bytes) -> list:
    """pymavlink's own parser, unchanged: what every frame must decode to."""
    p = mavlink2.MAVLink(None)
    p.robust_parsing = True
    return [m for m in p.parse_buffer(data) or () if m.get_type() != "BAD_DATA"]


def same_value(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b and math.copysign(1.0, a) == math.copysign(1.0, b) or (
            math.isnan(a) and math.isnan(b))
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(same_value(x, y) for x, y in zip(a, b))
    return type(a) is type(b) and a == b


def assert_same_message(got, want) -> None:
    assert got.get_type() == want.get_type()
    assert got.get_msgId() == want.get_msgId()
    assert (got.get_srcSystem(), got.get_srcComponent(), got.get_seq()) == (
        want.get_srcSystem(), want.get_srcComponent(), want.get_seq())
    assert bytes(got.get_msgbuf()) == bytes(want.get_msgbuf())
    for name in want.get_fieldnames():
        assert same_value(getattr(got, name), getattr(want, name)), name


def test_encoded_frames_are_byte_identical_to_the_golden():
    want = golden("golden_codec.npz")
    frames = make_golden.codec_frames()
    assert sorted(name for name, _ in frames) == sorted(want)
    for name, data in frames:
        assert data == want[name].tobytes(), name


def test_every_golden_frame_parses_as_pymavlink_parses_it():
    codec = Codec(1, 191)
    frames = golden("golden_codec.npz")
    for name, raw in frames.items():
        data = raw.tobytes()
        want = reference_parse(data)
        assert len(want) >= 1, name
        got = codec.parse(data)
        assert len(got) == len(want), name
        for g, w in zip(got, want):
            assert_same_message(g, w)
    # and all of them in one datagram, back to back
    data = b"".join(raw.tobytes() for raw in frames.values())
    got, want = codec.parse(data), reference_parse(data)
    assert len(got) == len(want) == sum(len(reference_parse(r.tobytes()))
                                        for r in frames.values())
    for g, w in zip(got, want):
        assert_same_message(g, w)
    assert codec.rx_errors == 0


def test_decoders_give_the_same_values_from_either_parser():
    codec = Codec(1, 1)
    frames = golden("golden_codec.npz")
    for name, raw in frames.items():
        data = raw.tobytes()
        (got,), (want,) = codec.parse(data), reference_parse(data)
        if name.startswith("odometry"):
            assert same_value(Codec.decode_odometry(got), Codec.decode_odometry(want))
        elif name.startswith("hil_sensor"):
            assert Codec.decode_hil_sensor(got) == Codec.decode_hil_sensor(want)
        elif name.startswith("actuators"):
            assert same_value(Codec.decode_actuators(got), Codec.decode_actuators(want))
