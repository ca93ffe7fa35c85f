"""rotorpy 3.0.0's PX4Multirotor as a PX4-API simulator, unmodified: its own integrator, IMU and
drag (aero=True), its ground, its PX4 SIH quad-X; lockstep (it waits up to 10 ms for each
HIL_ACTUATOR_CONTROLS, its own rule). Needs the interop extra (``pip install -e '.[interop]'``).

    python -m sitl.rotorpy_sim --port 0 --log run.npz
    autopilot --simulator tcp:127.0.0.1:PORT --scenario rotorpy_px4

Prints ``ROTORPY_LISTENING HOST PORT`` (flushed) as soon as it listens (``--port 0``: the OS
picks), before it blocks for the client's first HEARTBEAT; then steps ``state = v.step(state,
control, dt)`` as rotorpy's examples do, forever or for ``--duration`` simulated seconds.
rotorpy itself is not touched: this script only wraps ``mavutil.mavlink_connection`` (to learn
the port) and the vehicle instance's ``_fetch_latest_px4_control`` (to count the steps flown
with the motors off because no answer came within rotorpy's 10 ms).

``--log PATH.npz`` (written on exit, SIGTERM included): rotorpy's own float64 state at the start
of every step: time_s (N,), position_enu_m / velocity_enu_m_s (N, 3) (rotorpy's world: x east, y
north, z up), position_ned_m / velocity_ned_m_s (N, 3), q_xyzw (N, 4) (rotorpy's body FLU ->
world ENU, scalar last), body_rate_flu_rad_s (N, 3), rotor_speeds_rad_s (N, 4), and
motor_off_steps (the count above) with their times motor_off_time_s.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time

import numpy as np


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sitl.rotorpy_sim", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=4560, help="0: the OS picks (printed)")
    p.add_argument("--dt", type=float, default=0.004, help="physics step (s); 4 ms = 250 Hz")
    p.add_argument("--method", default="RK45",
                   help="scipy solve_ivp method (rotorpy's default is Radau, ~3x slower; "
                        "'default' keeps rotorpy's own integrator settings)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S simulated seconds (default: run until stopped)")
    p.add_argument("--z0", type=float, default=0.0, help="initial altitude (m up)")
    p.add_argument("--no-ground", action="store_true", help="enable_ground=False")
    p.add_argument("--log", metavar="PATH.npz", default=None, help="write rotorpy's state")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from pymavlink import mavutil

    original = mavutil.mavlink_connection

    def announcing(url, *a, **kw):
        conn = original(url, *a, **kw)
        if hasattr(conn, "listen"):  # mavtcpin
            host, port = conn.listen.getsockname()[:2]
            print(f"ROTORPY_LISTENING {host} {port}", flush=True)
        return conn
    mavutil.mavlink_connection = announcing

    from rotorpy.vehicles.px4_multirotor import PX4Multirotor
    from rotorpy.vehicles.px4_sihsim_quadx_params import quad_params

    stop = {"now": False}

    def on_signal(_signum, _frame):
        stop["now"] = True
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    x0 = {"x": np.array([0.0, 0.0, args.z0]), "v": np.zeros(3), "q": np.array([0, 0, 0, 1.0]),
          "w": np.zeros(3), "wind": np.zeros(3), "rotor_speeds": np.zeros(4)}
    kwargs = None if args.method == "default" else {"method": args.method}
    vehicle = PX4Multirotor(quad_params, initial_state=x0,
                            mavlink_url=f"tcpin:{args.host}:{args.port}", lockstep=True,
                            aero=True, enable_ground=not args.no_ground,
                            integrator_kwargs=kwargs)
    print("ROTORPY_CONNECTED", flush=True)
    motor_off: list[float] = []
    fetch = vehicle._fetch_latest_px4_control

    def counting_fetch(blocking=True):
        got = fetch(blocking=blocking)
        if got is None:
            motor_off.append(vehicle.t)
        return got
    vehicle._fetch_latest_px4_control = counting_fetch

    rows: list[np.ndarray] = []
    state = vehicle.initial_state
    control = {"cmd_motor_speeds": np.zeros(4)}  # replaced by the autopilot's every step
    wall0 = time.monotonic()
    try:
        while not stop["now"]:
            if args.duration is not None and vehicle.t >= args.duration:
                break
            if args.log:
                rows.append(np.concatenate(([vehicle.t], state["x"], state["v"], state["q"],
                                            state["w"], state["rotor_speeds"])))
            state = vehicle.step(state, control, args.dt)
    except (BrokenPipeError, ConnectionError, OSError) as exc:
        print(f"ROTORPY_STOPPED {exc}", flush=True)
    finally:
        wall = time.monotonic() - wall0
        print(f"ROTORPY_DONE t={vehicle.t:.3f} s wall={wall:.1f} s motor_off_steps="
              f"{len(motor_off)}", flush=True)
        if args.log:
            a = np.asarray(rows, dtype=np.float64).reshape(-1, 18)
            enu, venu = a[:, 1:4], a[:, 4:7]
            np.savez(args.log, time_s=a[:, 0], position_enu_m=enu, velocity_enu_m_s=venu,
                     position_ned_m=np.stack([enu[:, 1], enu[:, 0], -enu[:, 2]], axis=1),
                     velocity_ned_m_s=np.stack([venu[:, 1], venu[:, 0], -venu[:, 2]], axis=1),
                     q_xyzw=a[:, 7:11], body_rate_flu_rad_s=a[:, 11:14],
                     rotor_speeds_rad_s=a[:, 14:18], motor_off_steps=len(motor_off),
                     motor_off_time_s=np.asarray(motor_off), wall_s=wall)
    return 0


if __name__ == "__main__":
    sys.exit(main())
