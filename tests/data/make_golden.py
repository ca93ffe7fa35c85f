"""Regenerate the golden flights that ``tests/test_bit_exact.py`` compares to the last bit.

    PYTHONPATH=. python tests/data/make_golden.py [seed] [demo] [codec] [commander]

(no name: all four files). Writes:

- ``golden_seed.npz``: ``run_inprocess`` samples (``SampleLog`` arrays) of the scenarios in
  ``INPROCESS``, every ``STRIDE[name]``-th attitude step, as ``<scenario>/<field>``;
- ``golden_demo.npz``: ``sitl demo``'s merged samples (plant + autopilot over UDP, the ground
  station streaming), every ``DEMO_STRIDE``-th step, as ``demo/<field>``;
- ``golden_codec.npz``: the bytes of a fixed set of encoded messages (``codec_frames``);
- ``golden_commander.npz``: the commander's setpoints through a scripted flight on the ground
  scenario (``commander_flight``: arm, AUTO.TAKEOFF, AUTO.LOITER, an OFFBOARD stream that stops,
  the offboard-loss hold and its AUTO.LAND, the land detector, the auto-disarm), every
  ``COMMANDER_STRIDE``-th 500 Hz step, as ``commander/<field>``: the paths no golden flight of
  ``INPROCESS`` flies (each of them stays in OFFBOARD or on the ground).

When regenerating is allowed
----------------------------
A golden file is a record of what the code flew when it was made; regenerating it throws that
record away. So:

1. Regenerate only in a commit that MEANS to change a flight: a new model, control law,
   default, scenario value or commander behaviour. That commit regenerates only the files the
   change concerns (name them on the command line) and says in its message which file, which
   figures moved and why (and updates the README's and docs/RELIABILITY.md's figures when they
   move). A commit that regenerates golden files and does something else besides is split.
2. Never to make a failing golden test pass after a change that should not move a bit: a
   speed-up, a refactor, a cleanup, or an upgrade of a dependency (numpy, scipy, pymavlink,
   Python, a BLAS or libm). If such a change fails a golden test, the change is wrong, or the
   golden path depends on something it should not (a library routine's rounding, such as a
   matrix inverse through BLAS): fix the dependence (a closed-form computation on the golden
   path) and keep the files. Look at the first difference the test reports before anything.
3. Run the whole suite before regenerating (only the golden tests may fail, and only for the
   reason the commit gives) and after it (all pass).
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

INPROCESS = ("seed", "quad_x", "seed_printed_law", "ground_truth")
GOLDEN_FIELDS = ("time_s", "position_m", "target_m", "eta_e", "q_e", "thrust_N", "torque_Nm",
                 "attitude", "on_ground")
"""The SampleLog fields the golden files hold (later fields, such as rotor_N, are not in them)."""
STRIDE = {"seed": 1, "quad_x": 5, "seed_printed_law": 5, "ground_truth": 5}
DEMO_STRIDE = 5


def inprocess_arrays(name: str) -> dict[str, np.ndarray]:
    from sitl.runner import run_inprocess
    from sitl_plant.scenario import load_scenario
    samples = run_inprocess(load_scenario(name)).samples
    return {f"{name}/{k}": v[::STRIDE[name]] for k, v in samples.items() if k in GOLDEN_FIELDS}


def demo_arrays(workdir: Path) -> dict[str, np.ndarray]:
    from sitl.demo import run_demo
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


COMMANDER_STRIDE = 5
COMMANDER_DT_S = 0.002      # the autopilot's step at 500 Hz
COMMANDER_END_S = 24.0
COMMANDER_STREAM = (6.0, 9.0)   # OFFBOARD targets at 20 Hz from 6 s to 9 s, the switch at 6.3 s


def commander_flight() -> tuple[dict[str, np.ndarray], list[str]]:
    """The commander (``autopilot.commander``, pure) through a scripted flight on the ground
    scenario's parameters, closed over an ideal vehicle that is where the last setpoint put it
    (position, velocity) and stops on the ground at z = 0. The thrust it reports is what holding
    the setpoint's vertical acceleration takes, m (g − a_z); on the ground, pressed down, half
    the hover thrust; zero while disarmed or idling. Script (simulation time):

    0.5 s arm; 1 s NAV_TAKEOFF (MIS_TAKEOFF_ALT, 2.5 m; AUTO.LOITER when reached); 6-9 s a 20 Hz
    target stream moving north at 0.5 m/s at the takeoff height, OFFBOARD from 6.3 s; the stream
    stops: offboard loss after COM_OF_LOSS_T, AUTO.LOITER braking from the moving setpoint, then
    after COM_FAIL_ACT_T the COM_OBL_RC_ACT action, AUTO.LAND; the landing is detected on the
    ground and COM_DISARM_LAND later the vehicle disarms. Returns (per-step arrays, events as
    "t|severity|text")."""
    from autopilot import quaternion as quat
    from autopilot.commander import Commander
    from autopilot.control.types import PositionSetpoint, VehicleState
    from autopilot.params import Parameters, build_table
    from autopilot.px4_modes import FlightMode
    from sitl_plant.scenario import load_scenario
    c = load_scenario("ground_truth").controller
    hover_N = c.mass_kg * c.gravity_m_s2
    cmd = Commander(Parameters(build_table(c, 1)), hover_N, FlightMode.POSCTL, armed=False)
    position, velocity = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    thrust = 0.0
    rows: dict[str, list] = {k: [] for k in ("time_s", "position_m", "velocity_m_s",
                                             "acceleration_m_s2", "yaw_rad", "state_m",
                                             "mode", "armed", "landed", "landed_state")}
    events: list[str] = []
    steps = round(COMMANDER_END_S / COMMANDER_DT_S)
    stream_from, stream_to = (round(t / COMMANDER_DT_S) for t in COMMANDER_STREAM)
    for k in range(steps + 1):
        t = k * COMMANDER_DT_S
        if k == round(0.5 / COMMANDER_DT_S):
            cmd.arm(link_ok=True)
        if k == round(1.0 / COMMANDER_DT_S):
            cmd.takeoff()
        if stream_from <= k <= stream_to and k % 25 == 0:   # 20 Hz
            ts = t - COMMANDER_STREAM[0]
            cmd.on_target(PositionSetpoint((0.5 * ts, 0.0, -2.5), (0.5, 0.0, 0.0)), None, t)
        if k == round(6.3 / COMMANDER_DT_S):
            cmd.set_mode(FlightMode.OFFBOARD)
        state = VehicleState(position, velocity, quat.IDENTITY, (0.0, 0.0, 0.0))
        sp = cmd.update(t, state, thrust)
        for severity, text in cmd.events:
            events.append(f"{t:.3f}|{severity}|{text}")
        cmd.events.clear()
        rows["time_s"].append(t)
        rows["state_m"].append(position)
        rows["mode"].append(cmd.mode.custom_mode)
        rows["armed"].append(cmd.armed)
        rows["landed"].append(cmd.landed)
        rows["landed_state"].append(cmd.landed_state)
        if sp is None or cmd.idle(sp):
            rows["position_m"].append(sp.position_m if sp else (math.nan,) * 3)
            rows["velocity_m_s"].append(sp.velocity_m_s if sp else (math.nan,) * 3)
            rows["acceleration_m_s2"].append(sp.acceleration_m_s2 if sp else (math.nan,) * 3)
            rows["yaw_rad"].append(sp.yaw_rad if sp else math.nan)
            velocity, thrust = (0.0, 0.0, 0.0), 0.0
            continue
        rows["position_m"].append(sp.position_m)
        rows["velocity_m_s"].append(sp.velocity_m_s)
        rows["acceleration_m_s2"].append(sp.acceleration_m_s2)
        rows["yaw_rad"].append(sp.yaw_rad)
        # the ideal vehicle: the setpoint's position, or, where the setpoint is a descent on
        # the vehicle's own height (AUTO.LAND), that height moved by the setpoint's velocity
        x, y, z = sp.position_m
        if sp.position_m[2] == position[2]:
            z = position[2] + sp.velocity_m_s[2] * COMMANDER_DT_S
        if z >= 0.0:  # the ground
            position, velocity, thrust = (x, y, 0.0), (0.0, 0.0, 0.0), 0.5 * hover_N
        else:
            position, velocity = (x, y, z), sp.velocity_m_s
            thrust = c.mass_kg * (c.gravity_m_s2 - sp.acceleration_m_s2[2])
    arrays = {}
    for key, values in rows.items():
        dtype = {"mode": np.int64, "armed": np.bool_, "landed": np.bool_,
                 "landed_state": np.int64}.get(key, np.float64)
        arrays[key] = np.asarray(values, dtype=dtype)[::COMMANDER_STRIDE]
    return arrays, events


def commander_arrays() -> dict[str, np.ndarray]:
    arrays, events = commander_flight()
    out = {f"commander/{k}": v for k, v in arrays.items()}
    out["commander/events"] = np.asarray(events, dtype=np.str_)
    return out


FILES = ("seed", "demo", "codec", "commander")


def main(argv: list[str] | None = None) -> None:
    import tempfile
    names = (argv if argv is not None else sys.argv[1:]) or list(FILES)
    unknown = sorted(set(names) - set(FILES))
    if unknown:
        raise SystemExit(f"make_golden.py: unknown file(s) {unknown}; expected some of {FILES}")
    written = []
    if "seed" in names:
        arrays: dict[str, np.ndarray] = {}
        for name in INPROCESS:
            arrays.update(inprocess_arrays(name))
        np.savez_compressed(HERE / "golden_seed.npz", **arrays)
        written.append("golden_seed.npz")
    if "demo" in names:
        with tempfile.TemporaryDirectory() as tmp:
            np.savez_compressed(HERE / "golden_demo.npz", **demo_arrays(Path(tmp)))
        written.append("golden_demo.npz")
    if "codec" in names:
        frames = codec_frames()
        np.savez_compressed(HERE / "golden_codec.npz",
                            **{name: np.frombuffer(data, dtype=np.uint8) for name, data in frames})
        written.append("golden_codec.npz")
    if "commander" in names:
        np.savez_compressed(HERE / "golden_commander.npz", **commander_arrays())
        written.append("golden_commander.npz")
    for f in written:
        print(f"{f}: {(HERE / f).stat().st_size / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
