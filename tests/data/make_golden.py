"""Regenerate the golden flights that ``tests/test_bit_exact.py`` compares to the last bit.

    PYTHONPATH=. python tests/data/make_golden.py

Run it ONLY when a flight result is meant to change (a new model, law or default), and say in
that commit which result changed and why: a speed-up, a refactor or a cleanup must leave these
files as they are and the test passing. Writes:

- ``golden_seed.npz``: ``run_inprocess`` samples (``SampleLog`` arrays) of the scenarios in
  ``INPROCESS``, every ``STRIDE[name]``-th attitude step, as ``<scenario>/<field>``;
- ``golden_demo.npz``: ``sitl demo``'s merged samples (plant + autopilot over UDP, the ground
  station streaming), every ``DEMO_STRIDE``-th step, as ``demo/<field>``;
- ``golden_codec.npz``: the bytes of a fixed set of encoded messages (``codec_frames``).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

INPROCESS = ("seed", "quad_x", "seed_printed_law", "ground")
GOLDEN_FIELDS = ("time_s", "position_m", "target_m", "eta_e", "q_e", "thrust_N", "torque_Nm",
                 "attitude", "on_ground")
"""The SampleLog fields the golden files hold (later fields, such as rotor_N, are not in them)."""
STRIDE = {"seed": 1, "quad_x": 5, "seed_printed_law": 5, "ground": 5}
DEMO_STRIDE = 5


def inprocess_arrays(name: str) -> dict[str, np.ndarray]:
    from sitl_plant.runner import run_inprocess
    from sitl_plant.scenario import load_scenario
    samples = run_inprocess(load_scenario(name)).samples
    return {f"{name}/{k}": v[::STRIDE[name]] for k, v in samples.items() if k in GOLDEN_FIELDS}


def demo_arrays(workdir: Path) -> dict[str, np.ndarray]:
    from sitl_plant.demo import run_demo
    _, samples = run_demo("seed", echo=False, workdir=workdir)
    return {f"demo/{k}": v[::DEMO_STRIDE] for k, v in samples.items()}


def codec_frames() -> list[tuple[str, bytes]]:
    """A fixed set of encoded messages: the 500 Hz link messages and the telemetry set, each
    from two codecs (plant and autopilot ids) with the sequence number running on."""
    from autopilot import quaternion as quat
    from autopilot.codec import PX4_SITL_HOME, Codec
    from autopilot.control.types import PositionSetpoint, VehicleState
    plant, ap = Codec(1, 1), Codec(1, 191)
    frames: list[tuple[str, bytes]] = []
    states = [
        VehicleState((12.345678901, -3.3333333333, -10.1), (0.123456789, -1.1, 2.7182818),
                     quat.from_euler_zyx(0.1, -0.2, 0.3), (0.31415926535, -0.01, 1e-5)),
        VehicleState((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), quat.IDENTITY, (0.0, 0.0, 0.0)),
        VehicleState((1e-40, -0.0, 3.4e38), (1e30, -1e-30, 0.5), (0.0, 0.0, 0.0, -1.0),
                     (math.pi, -math.pi, 0.0)),
    ]
    for i, st in enumerate(states):
        t = 2_000 * i + 123_456_789_012 * (i == 0)
        frames.append((f"odometry{i}", plant.encode_odometry(t, st)))
        frames.append((f"hil_sensor{i}", plant.encode_hil_sensor(t, (0.0, 0.1 * i, -9.81),
                                                                  st.body_rate_rad_s, i)))
        controls = (0.25, 0.5 * i, 1.0, -0.0)[:4 - i % 2]
        frames.append((f"actuators{i}", ap.encode_actuators(t, controls, bool(i % 2),
                                                            lockstep=i != 2)))
    sp = PositionSetpoint((1.0, -2.0, -2.5), (0.1, math.nan, 0.0), (0.0, 0.0, 0.3), 0.25)
    frames += [
        ("heartbeat", ap.encode_heartbeat(base_mode=129, custom_mode=6 << 16)),
        ("local_position_ned", ap.encode_local_position_ned(1234, states[0].position_m,
                                                            states[0].velocity_m_s)),
        ("attitude_quaternion", ap.encode_attitude_quaternion(1234, states[0].attitude,
                                                              states[0].body_rate_rad_s)),
        ("attitude", ap.encode_attitude(1234, states[0].attitude, states[0].body_rate_rad_s)),
        ("global_position_int", ap.encode_global_position_int(
            1234, states[0].position_m, states[0].velocity_m_s, states[0].attitude,
            PX4_SITL_HOME)),
        ("position_target_local_ned", ap.encode_position_target_local_ned(1234, sp)),
        ("set_position_target_local_ned", ap.encode_set_position_target_local_ned(
            1234, 1, 1, sp)),
        ("attitude_target", ap.encode_attitude_target(1234, states[0].attitude,
                                                      (0.1, 0.2, 0.3), 0.4)),
        ("sys_status", ap.encode_sys_status(0x2F, 100, 16200, 100, 0, 3)),
        ("extended_sys_state", ap.encode_extended_sys_state(2)),
        ("battery_status", ap.encode_battery_status(16.2, 100)),
        ("debug_vect", ap.encode_debug_vect("S1", 1_234_000, (0.1, -0.2, 0.3))),
        ("named_value_float", ap.encode_named_value_float("QE", 1234, 0.9999)),
        ("home_position", ap.encode_home_position(PX4_SITL_HOME, (0.0, 0.0, 0.0), 1_234_000)),
        ("statustext", ap.encode_statustext(6, "Takeoff detected", 1)),
        ("system_time", ap.encode_system_time(1_700_000_000_000_000, 1234)),
    ]
    return frames


def main() -> None:
    import tempfile
    arrays: dict[str, np.ndarray] = {}
    for name in INPROCESS:
        arrays.update(inprocess_arrays(name))
    np.savez_compressed(HERE / "golden_seed.npz", **arrays)
    with tempfile.TemporaryDirectory() as tmp:
        np.savez_compressed(HERE / "golden_demo.npz", **demo_arrays(Path(tmp)))
    frames = codec_frames()
    np.savez_compressed(HERE / "golden_codec.npz",
                        **{name: np.frombuffer(data, dtype=np.uint8) for name, data in frames})
    for f in ("golden_seed.npz", "golden_demo.npz", "golden_codec.npz"):
        print(f"{f}: {(HERE / f).stat().st_size / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
