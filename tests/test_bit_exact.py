"""Golden flights and frames: the speed work on the hot paths must not move a single bit.

The golden files in ``tests/data`` were written by ``tests/data/make_golden.py`` from the code
before the optimisation (see that script for when it may be rerun). Every flight here is
deterministic, so the comparison is ``np.array_equal``: same floats, to the last bit.
"""

import sys
from pathlib import Path

import numpy as np
import pytest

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


def test_signed_udp_demo_flight_is_the_same_flight(tmp_path):
    """`sitl demo --signing-passphrase-file`: the autopilot and `gcs lissajous` sign and check
    every ground-station message; the flight does not change by a bit."""
    from sitl_plant.demo import run_demo

    class Lines(list):
        def __bool__(self):  # an echo, even while empty
            return True

        def write(self, text):
            self.append(text)

        def flush(self):
            pass
    passphrase = tmp_path / "passphrase"
    passphrase.write_text("demo passphrase\n")
    echo = Lines()
    _, samples = run_demo("seed", echo=echo, workdir=tmp_path,
                          signing_passphrase_file=str(passphrase))
    out = "".join(echo)
    assert "MAVLink 2 signing on" in out and "largest tracking error" in out
    assert_bit_equal(golden("golden_demo.npz"),
                     {f"demo/{k}": v[::make_golden.DEMO_STRIDE] for k, v in samples.items()})
