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
BUSY_FLIGHT_S = 4.0
sys.path.insert(0, str(DATA))
import make_golden  # noqa: E402


def golden(name: str) -> dict[str, np.ndarray]:
    with np.load(DATA / name) as f:
        return {k: f[k] for k in f.files}


class Echo(list):
    """A demo's echo that keeps the processes' lines (true even while empty)."""

    def __bool__(self):
        return True

    def write(self, text):
        self.append(text)

    def flush(self):
        pass


def assert_bit_equal(expected: dict[str, np.ndarray], actual: dict[str, np.ndarray]) -> None:
    assert sorted(actual) == sorted(expected)
    for key, want in expected.items():
        got = np.ascontiguousarray(actual[key])
        want = np.ascontiguousarray(want)
        assert got.dtype == want.dtype and got.shape == want.shape, key
        # bitwise: also tells -0.0 from 0.0, and NaN (a setpoint not set) equals its own bits
        assert np.array_equal(got.view(np.uint8), want.view(np.uint8)), (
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
    from sitl.demo import run_demo

    passphrase = tmp_path / "passphrase"
    passphrase.write_text("demo passphrase\n")
    echo = Echo()
    _, samples = run_demo("seed", echo=echo, workdir=tmp_path,
                          signing_passphrase_file=str(passphrase))
    out = "".join(echo)
    assert "MAVLink 2 signing on" in out and "largest tracking error" in out
    assert_bit_equal(golden("golden_demo.npz"),
                     {f"demo/{k}": v[::make_golden.DEMO_STRIDE] for k, v in samples.items()})


def test_commander_setpoints_through_takeoff_offboard_loss_and_land_are_bit_identical():
    """The commander's paths that no golden flight above flies (they stay in OFFBOARD or on the
    ground): AUTO.TAKEOFF's climb, AUTO.LOITER's brake from a moving stream, the offboard-loss
    failsafe and its AUTO.LAND, the land detector and the auto-disarm, step by step."""
    assert_bit_equal(golden("golden_commander.npz"), make_golden.commander_arrays())


def test_the_golden_commander_flight_keeps_px4s_timings():
    """The same scripted flight against the figures it must show, from PX4's parameter
    defaults and the README, so that the golden file cannot have recorded a wrong flight:
    the takeoff's minimum-jerk climb to MIS_TAKEOFF_ALT (2.5 m) at a peak of MPC_TKO_SPEED
    (1.5 m/s) lasts 1.875 x 2.5 / 1.5 s; the stream's loss is announced COM_OF_LOSS_T (1 s)
    after the last target, AUTO.LAND follows COM_FAIL_ACT_T (5 s) later; the descent never
    exceeds MPC_LAND_SPEED (0.7 m/s); landing is detected 0.5 s after touchdown and the
    vehicle disarms COM_DISARM_LAND (2 s) after that."""
    arrays, events = make_golden.commander_flight()
    at = {text: float(t) for t, _severity, text in (e.split("|", 2) for e in events)}
    dt = 1.5 * make_golden.COMMANDER_DT_S  # an event comes on the first step past its time
    takeoff_s = 1.875 * 2.5 / 1.5
    assert at["Armed by external command"] == 0.5
    assert at["Takeoff to 2.5 m above home"] == 1.0
    assert at["Takeoff done: Mode AUTO.LOITER"] == pytest.approx(1.0 + takeoff_s, abs=dt)
    assert at["Mode OFFBOARD"] == 6.3
    last_target_s = make_golden.COMMANDER_STREAM[1]
    lost = "Offboard signal lost: hold 5 s, then AUTO.LAND"
    assert at[lost] == pytest.approx(last_target_s + 1.0, abs=dt)
    assert at["Failsafe: Mode AUTO.LAND"] == pytest.approx(at[lost] + 5.0, abs=dt)
    t, z = arrays["time_s"], arrays["state_m"][:, 2]
    touchdown = t[np.argmax((t > at["Failsafe: Mode AUTO.LAND"]) & (z == 0.0))]
    assert at["Landing detected"] == pytest.approx(touchdown + 0.5, abs=dt * make_golden.COMMANDER_STRIDE)  # touchdown: a sampled step
    assert at["Disarmed by auto disarm after landing"] == pytest.approx(
        at["Landing detected"] + 2.0, abs=dt)
    climb = (t > 1.0) & (t < 1.0 + takeoff_s)
    assert np.min(arrays["velocity_m_s"][climb, 2]) == pytest.approx(-1.5, abs=1e-3)
    assert np.min(z) == pytest.approx(-2.5)                          # no overshoot
    landing = t > at["Failsafe: Mode AUTO.LAND"]
    assert np.nanmax(arrays["velocity_m_s"][landing, 2]) <= 0.7 + 1e-9
    assert not arrays["armed"][-1] and arrays["landed"][-1]


def test_busy_waiting_udp_demo_flight_is_the_same_flight(tmp_path):
    """`sitl demo --busy-wait`: plant and autopilot poll for each other instead of sleeping
    (left to the scheduler here: the suite's workers share the CPUs); the flight does not change
    by a bit. Its first BUSY_FLIGHT_S only, so that two polling processes do not take the CPUs
    from the suite's other flights for long: the golden flight's first rows."""
    from sitl.demo import run_demo
    echo = Echo()
    _, samples = run_demo("seed", echo=echo, workdir=tmp_path, busy_wait=True,
                          duration_s=BUSY_FLIGHT_S)
    out = "".join(echo)
    assert "sitl-plant: busy-waiting" in out and "autopilot: busy-waiting" in out
    got = {f"demo/{k}": v[::make_golden.DEMO_STRIDE] for k, v in samples.items()}
    rows = len(got["demo/time_s"])
    assert got["demo/time_s"][-1] >= BUSY_FLIGHT_S - 0.1  # flown to its end
    assert_bit_equal({k: v[:rows] for k, v in golden("golden_demo.npz").items()}, got)
