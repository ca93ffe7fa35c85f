"""The commander's step in a steady OFFBOARD flight: µs per ``Commander.update`` call.

    .venv/bin/python bench/commander_tick.py [--calls 100000] [--runs 5] [--scenario seed]

The commander is built as ``autopilot.process`` builds it for ``--scenario`` (its parameter
table, m g as the hover thrust, its initial mode and arming: the seed starts armed in OFFBOARD),
then flown as in ``sitl demo``'s flight: the ground station's Lissajous (the scenario's
trajectory) streamed as targets at ``--rate`` Hz, each stamped with the vehicle time it is
valid for and received ``--lead-ms`` ahead of it (as ``gcs lissajous`` sends them), every
target also counting as a ground-station message (``on_gcs_message``: the data-link check
runs), and ``update`` at every 2 ms attitude step on a state following the trajectory (slightly
tilted, hover thrust): armed, airborne, no failure, no failsafe pending. A first second of
flight settles the stream (the queue filled, the hold replaced); then ``--calls`` updates are
timed, ten at a time between the targets' arrivals (the states and targets are made outside
the timed spans), best of ``--runs``. The code timed is the ``autopilot`` package of the tree
this script lives in. ``host_python_ns`` (``bench/run.py``) before and after: the figures scale
with it.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from autopilot.airframe import load_airframe  # noqa: E402
from autopilot.commander import Commander  # noqa: E402
from autopilot.control.types import VehicleState  # noqa: E402
from autopilot.params import Parameters  # noqa: E402
from autopilot.process import param_table  # noqa: E402
from autopilot.px4_modes import FlightMode, parse_mode_name  # noqa: E402

TILT_RAD = 0.05  # the state's roll, well inside FD_FAIL_R: the failure detector stays quiet
SETTLE_S = 1.0


class Flight:
    """One commander in a steady OFFBOARD flight of ``scenario``, stepped by ``steps``."""

    def __init__(self, scenario: str, rate_hz: float, lead_ms: int) -> None:
        airframe = load_airframe(scenario)
        self.hover_N = airframe.controller.mass_kg * airframe.controller.gravity_m_s2
        self.cmd = Commander(Parameters(param_table(airframe, 1)), self.hover_N,
                             parse_mode_name(airframe.initial.mode), airframe.initial.armed)
        self.trajectory = airframe.trajectory()
        self.attitude_hz = airframe.controller.attitude_hz
        self.period_ms = round(1000.0 / rate_hz)
        self.lead_ms = lead_ms
        self.tick = 0
        self.next_ms = 0
        s, c = math.sin(TILT_RAD / 2.0), math.cos(TILT_RAD / 2.0)
        self.attitude = (s, 0.0, 0.0, c)
        self.steps(round(SETTLE_S * self.attitude_hz))
        cmd = self.cmd
        if cmd.mode is not FlightMode.OFFBOARD or not cmd.armed or cmd.landed:
            cmd.set_mode(FlightMode.OFFBOARD)
            cmd.arm(link_ok=True)
            self.steps(round(SETTLE_S * self.attitude_hz))
        assert cmd.mode is FlightMode.OFFBOARD and cmd.armed and not cmd.landed, cmd.events
        assert not cmd.failure.failure and cmd._failsafe_at is None, cmd.events
        assert cmd.targets._queue, "no targets queued ahead"

    def _receive(self) -> None:
        """The targets the ground station has sent by now (``lead_ms`` ahead of the clock)."""
        cmd = self.cmd
        limit_ms = round(cmd.now_s * 1000.0) + self.lead_ms
        while self.next_ms <= limit_ms:
            cmd.on_gcs_message(cmd.now_s)
            cmd.on_target(self.trajectory.setpoint(self.next_ms / 1000.0), self.next_ms,
                          cmd.now_s)
            self.next_ms += self.period_ms

    def _states(self, n: int) -> list[tuple[float, VehicleState]]:
        """The next ``n`` steps' (time, state): on the trajectory, slightly tilted."""
        out = []
        for _ in range(n):
            t = self.tick / self.attitude_hz
            sp = self.trajectory.setpoint(t)
            out.append((t, VehicleState(sp.position_m, sp.velocity_m_s, self.attitude)))
            self.tick += 1
        return out

    def steps(self, n: int, chunk: int = 10) -> float:
        """``n`` update() calls, ``chunk`` at a time between arrivals; -> the s they took."""
        cmd, thrust, spent = self.cmd, self.hover_N, 0
        update = cmd.update
        for start in range(0, n, chunk):
            self._receive()
            states = self._states(min(chunk, n - start))
            t0 = time.perf_counter_ns()
            for now_s, state in states:
                update(now_s, state, thrust)
            spent += time.perf_counter_ns() - t0
        return spent / 1e9


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--calls", type=int, default=100_000)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--scenario", default="seed", help="whose commander (default: the seed)")
    ap.add_argument("--rate", type=float, default=50.0, help="targets per s (default 50)")
    ap.add_argument("--lead-ms", type=int, default=200,
                    help="how far ahead of its time a target arrives (default 200)")
    args = ap.parse_args(argv)
    import run  # bench/run.py's host gauge
    print(f"host_python_ns {run.host_python_ns():.1f}")
    best = float("inf")
    for _ in range(args.runs):
        flight = Flight(args.scenario, args.rate, args.lead_ms)
        spent = flight.steps(args.calls)
        best = min(best, spent / args.calls * 1e6)
        cmd = flight.cmd
        assert cmd.mode is FlightMode.OFFBOARD and cmd.armed and not cmd.landed, cmd.events
    print(f"Commander.update, steady OFFBOARD ({args.scenario}): {best:.3f} µs per call "
          f"(best of {args.runs} x {args.calls})")
    print(f"host_python_ns {run.host_python_ns():.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
