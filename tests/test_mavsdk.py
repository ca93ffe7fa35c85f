"""MAVSDK (the native C++ library, `mavsdk` >= 4 on PyPI) flies the SITL pair as it flies PX4 SITL.

The pair starts on the ground (the scenario ``sitl`` runs without ``--scenario``: landed,
disarmed, at the origin). MAVSDK listens on a free UDP port (``udpin://``), as it listens on
14540 for PX4's offboard-API link, and the autopilot is told to send that link there with
``--api-remote``. Then the calls of PX4's MAVSDK examples (takeoff_and_land,
offboard_position_ned): wait for health, arm, takeoff to MIS_TAKEOFF_ALT, offboard position
control, land, auto-disarm. Every wait is bounded; the processes and the MAVSDK instance are
released however the test ends.
"""

from __future__ import annotations

import math
import socket
import sys
import time

import pytest

from tests.helpers import missing_dependency

try:
    from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import Offboard, PositionNedYaw
    from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry
except ImportError as exc:  # not installed, or the old gRPC wrapper (mavsdk < 4)
    missing_dependency(f"needs the native MAVSDK binding (pip install 'mavsdk>=4.1,<5'): {exc}",
                       allow_module_level=True)

from sitl.cli import build_parser
from sitl_plant.scenario import load_scenario
from sitl.supervisor import Pair

TAKEOFF_ALT_M = 2.0
ALT_TOL_M = 0.2            # the brief: down within 0.2 m of -2 after takeoff
OFFBOARD_TARGET_NED = (1.0, 0.0, -TAKEOFF_ALT_M)
POS_TOL_M = 0.1            # offboard target reached within 0.1 m
SETTLE_S = 1.0             # a condition must hold this long (wall time) to count as reached
SPEED = 2.0
"""The pair runs at 2x real time: nothing here is a wall-clock claim (PX4's timings, the
takeoff, COM_DISARM_LAND, are simulation time), and every hold of SETTLE_S of wall time is then
2 s of simulated flight, a stricter hold than at 1x. Not faster: MAVSDK streams its offboard
setpoints at a rate of wall time, and COM_OF_LOSS_T's 1 s of simulated time is 0.5 s of wall
time at 2x (0.25 s at 4x, which a loaded host may pause MAVSDK's thread for)."""
CONNECT_TIMEOUT_S = 30.0
HEALTH_TIMEOUT_S = 30.0
MODE_TIMEOUT_S = 10.0
FLIGHT_TIMEOUT_S = 40.0    # takeoff, reposition, landing: each (bounded as at 1x real time)
DISARM_TIMEOUT_S = 30.0    # PX4 disarms 2 s (COM_DISARM_LAND) after landing is detected
POLL_S = 0.05


def free_udp_port() -> int:
    """A free UDP port on loopback (bind to port 0, read it, close)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def ground_start_scenario() -> str:
    """The scenario ``sitl`` flies when none is given: the landed, disarmed vehicle (PX4 SITL's
    start). Falls back to the built-in ``ground`` should the default ever start in the air."""
    name = build_parser().parse_args(["run"]).scenario
    if not load_scenario(name).initial.armed:
        return name
    return "ground_truth"


def wait_until(what: str, predicate, timeout_s: float, hold_s: float = 0.0, state=None):
    """Poll ``predicate()`` until it has been true for ``hold_s`` (wall time); fail after
    ``timeout_s`` naming ``what`` and the last value of ``state()``."""
    deadline = time.monotonic() + timeout_s
    since = None
    while True:
        now = time.monotonic()
        if predicate():
            since = now if since is None else since
            if now - since >= hold_s:
                return
        else:
            since = None
        if now > deadline:
            last = f"; last: {state()}" if state is not None else ""
            pytest.fail(f"timed out after {timeout_s:g} s waiting for {what}{last}")
        time.sleep(POLL_S)


def ned(telemetry) -> tuple[float, float, float]:
    p = telemetry.position_velocity_ned().position
    return p.north_m, p.east_m, p.down_m


def distance(a, b) -> float:
    return math.dist(a, b)


def describe(telemetry) -> str:
    n, e, d = ned(telemetry)
    h = telemetry.health()
    return (f"ned=({n:.3f}, {e:.3f}, {d:.3f}) mode={telemetry.flight_mode().name} "
            f"armed={telemetry.armed()} in_air={telemetry.in_air()} "
            f"landed_state={telemetry.landed_state().name} "
            f"health(local={h.is_local_position_ok}, global={h.is_global_position_ok}, "
            f"home={h.is_home_position_ok}, armable={h.is_armable})")


def dump_tail(pair: Pair | None, lines: int = 60) -> None:
    """On failure: the processes' last lines (pytest shows captured stdout)."""
    if pair is None:
        return
    for child in pair.children():
        print(f"----- last {lines} lines of {child.name} "
              f"(exit status {child.proc.poll()}) -----")
        sys.stdout.write("".join(child.output[-lines:]))


@pytest.mark.timeout(300)
def test_mavsdk_arms_takes_off_flies_offboard_and_lands(tmp_path):
    api_port = free_udp_port()
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    pair = None
    ok = False
    try:
        # Listen before the autopilot starts, so its first datagrams are not lost and nothing
        # else takes the port in between.
        result = mavsdk.add_any_connection(f"udpin://127.0.0.1:{api_port}")
        assert result == ConnectionResult.SUCCESS, f"MAVSDK could not bind: {result.name}"

        scenario = ground_start_scenario()
        assert not load_scenario(scenario).initial.armed
        # Free ports everywhere (parallel test runs), a fresh parameter store (defaults, as a
        # fresh PX4 SITL), no telemetry log.
        pair = Pair(scenario, speed=SPEED, plant_port=0, gcs_port=0, gcs_remote="none",
                    autopilot_extra=["--api-port", "0", "--api-remote", f"127.0.0.1:{api_port}",
                                     "--data-dir", str(tmp_path / "autopilot"), "--no-log"],
                    echo=False)

        system = mavsdk.first_autopilot(CONNECT_TIMEOUT_S)
        assert system is not None, (
            f"MAVSDK found no autopilot (HEARTBEAT from component 1) on udp {api_port} "
            f"within {CONNECT_TIMEOUT_S:g} s")
        wait_until("system connected", system.is_connected, CONNECT_TIMEOUT_S)
        assert system.get_system_id() == 1  # instance 0: PX4's system id 1
        assert 1 in system.component_ids()

        telemetry = Telemetry(system)
        action = Action(system)
        offboard = Offboard(system)
        state = lambda: describe(telemetry)  # noqa: E731

        # --- On the ground: disarmed, landed, at the origin, ready to arm.
        wait_until("health: armable and local position ok",
                   lambda: (telemetry.health().is_armable
                            and telemetry.health().is_local_position_ok),
                   HEALTH_TIMEOUT_S, state=state)
        wait_until("landed state ON_GROUND",
                   lambda: telemetry.landed_state() == LandedState.ON_GROUND,
                   MODE_TIMEOUT_S, state=state)
        assert not telemetry.armed(), state()
        assert not telemetry.in_air(), state()
        assert distance(ned(telemetry), (0.0, 0.0, 0.0)) <= POS_TOL_M, state()

        # --- Arm; takeoff to MIS_TAKEOFF_ALT (PX4: AUTO.TAKEOFF, then AUTO.LOITER = HOLD).
        action.arm()
        wait_until("armed", telemetry.armed, MODE_TIMEOUT_S, state=state)

        action.set_takeoff_altitude(TAKEOFF_ALT_M)
        assert action.get_takeoff_altitude() == pytest.approx(TAKEOFF_ALT_M, abs=1e-6)

        action.takeoff()
        wait_until("in air", telemetry.in_air, FLIGHT_TIMEOUT_S, state=state)
        wait_until(f"altitude {TAKEOFF_ALT_M:g} m (down within {ALT_TOL_M:g} m of "
                   f"{-TAKEOFF_ALT_M:g})",
                   lambda: abs(ned(telemetry)[2] + TAKEOFF_ALT_M) <= ALT_TOL_M,
                   FLIGHT_TIMEOUT_S, hold_s=SETTLE_S, state=state)
        n, e, _ = ned(telemetry)
        assert math.hypot(n, e) <= POS_TOL_M, f"takeoff drifted: {state()}"
        wait_until("HOLD (AUTO.LOITER) once the takeoff is done",
                   lambda: telemetry.flight_mode() == FlightMode.HOLD,
                   MODE_TIMEOUT_S, state=state)
        assert telemetry.armed(), state()

        # Attitude: a unit quaternion in MAVLink's (w, x, y, z) order; level in the hover.
        q = telemetry.attitude_quaternion()
        assert math.sqrt(q.w ** 2 + q.x ** 2 + q.y ** 2 + q.z ** 2) == pytest.approx(1, abs=1e-3)
        euler = telemetry.attitude_euler()
        assert abs(euler.roll_deg) < 5.0 and abs(euler.pitch_deg) < 5.0, (
            f"not level in the hover: roll {euler.roll_deg:.2f} pitch {euler.pitch_deg:.2f} "
            f"deg (quaternion w,x,y,z = {q.w:.4f}, {q.x:.4f}, {q.y:.4f}, {q.z:.4f})")
        yaw_deg = euler.yaw_deg

        # --- Offboard: stream a setpoint first (PX4 refuses OFFBOARD without one), start,
        # then fly to the target.
        n, e, d = ned(telemetry)
        offboard.set_position_ned(PositionNedYaw(n, e, -TAKEOFF_ALT_M, yaw_deg))
        offboard.start()
        wait_until("OFFBOARD mode", lambda: telemetry.flight_mode() == FlightMode.OFFBOARD,
                   MODE_TIMEOUT_S, state=state)
        offboard.set_position_ned(PositionNedYaw(*OFFBOARD_TARGET_NED, yaw_deg))
        wait_until(f"offboard target {OFFBOARD_TARGET_NED} within {POS_TOL_M:g} m",
                   lambda: distance(ned(telemetry), OFFBOARD_TARGET_NED) <= POS_TOL_M,
                   FLIGHT_TIMEOUT_S, hold_s=SETTLE_S, state=state)
        assert telemetry.flight_mode() == FlightMode.OFFBOARD, state()
        assert telemetry.armed(), state()
        # MAVSDK stops streaming by itself when the heartbeat stops saying OFFBOARD.
        assert offboard.is_active()

        offboard.stop()  # PX4: back to AUTO.LOITER, holding where it is
        wait_until("HOLD after offboard stop",
                   lambda: telemetry.flight_mode() == FlightMode.HOLD,
                   MODE_TIMEOUT_S, state=state)
        assert distance(ned(telemetry), OFFBOARD_TARGET_NED) <= 2 * POS_TOL_M, state()

        # --- Land (AUTO.LAND), landing detected, auto-disarm.
        action.land()
        wait_until("LAND mode", lambda: telemetry.flight_mode() == FlightMode.LAND,
                   MODE_TIMEOUT_S, state=state)
        wait_until("landed (in_air False)", lambda: not telemetry.in_air(),
                   FLIGHT_TIMEOUT_S, state=state)
        wait_until("auto-disarmed", lambda: not telemetry.armed(), DISARM_TIMEOUT_S,
                   state=state)
        assert telemetry.landed_state() == LandedState.ON_GROUND, state()
        n, e, d = ned(telemetry)
        assert abs(d) <= POS_TOL_M, f"disarmed above the ground: {state()}"
        assert math.hypot(n - OFFBOARD_TARGET_NED[0], e - OFFBOARD_TARGET_NED[1]) <= \
            2 * POS_TOL_M, f"landed away from where it held: {state()}"
        for child in pair.children():
            assert child.alive(), f"{child.name} exited with status {child.proc.poll()}"
        ok = True
    finally:
        if not ok:
            dump_tail(pair)
        mavsdk.destroy()  # stops the offboard stream, releases systems and plugins
        if pair is not None:
            pair.stop()
