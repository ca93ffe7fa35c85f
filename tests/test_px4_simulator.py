"""The autopilot's PX4 simulator-API client (``autopilot --simulator tcp:HOST:PORT``) against a
small simulator written here: a real TCP socket, real MAVLink 2 bytes through pymavlink.

- the connection is retried until the simulator listens (PX4's waiting message, once), and
  gives up with a clear reason after its timeout;
- every HIL_SENSOR gets exactly one HIL_ACTUATOR_CONTROLS with its stamp, the lockstep flag
  and the armed bit; the commands are each rotor's thrust fraction through THR_MDL_FAC's
  inverse;
- the cascade runs at its own rates on the HIL_SENSOR clock whether the simulator steps at
  250 Hz (slower than the seed's 500 Hz attitude loop: every other tick) or at 1000 Hz, with
  rotorpy's float-clock stamps (``int(t * 1e6)`` of a summed float, first stamp 0);
- the thrust model and the tick clock, pure.
"""

from __future__ import annotations

import io
import math
import socket
import threading
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from autopilot import px4_simulator as px4
from autopilot.airframe import load_airframe
from autopilot.codec import PX4_SITL_HOME
from autopilot.process import AutopilotProcess

WAIT_S = 10.0


def free_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def poll(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


# --- pure parts ------------------------------------------------------------------------------

@pytest.mark.parametrize("factor", [0.0, 0.3, 1.0])
def test_thrust_model_inverse(factor):
    for t in (0.0, 0.01, 0.25, 0.4905, 0.8, 1.0):
        u = px4.command_from_thrust(t, factor)
        assert 0.0 <= u <= 1.0
        assert px4.thrust_from_command(u, factor) == pytest.approx(t, abs=1e-12)
    assert px4.command_from_thrust(math.nan, factor) == 0.0  # never NaN on the wire
    assert px4.command_from_thrust(-0.2, factor) == 0.0
    assert px4.command_from_thrust(1.7, factor) == 1.0


def test_rotorpy_hover_command():
    # rotorpy's PX4 SIH quad-X hovers at 0.4905 of 5 N per rotor: rotor speed 700.36 rad/s,
    # command 0.70036 (thrust = 5 N u^2)
    assert px4.command_from_thrust(9.81 / 20.0, 1.0) == pytest.approx(0.70036, abs=1e-5)


def test_tick_clock_jitter_and_rates():
    clock = px4.TickClock(250)
    t, ticks = 0.0, []
    for _ in range(1000):  # rotorpy's clock: a float summed step by step, stamped int(t * 1e6)
        tick = clock.due(int(t * 1e6))
        if tick is not None:
            ticks.append(tick)
        t += 0.001
    assert ticks == list(range(250))  # 1000 Hz simulator: every 4th stamp is a tick, none lost
    clock = px4.TickClock(500)
    assert [clock.due(s) for s in (0, 3999, 8000, 11999)] == [0, 2, 4, 6]  # 250 Hz: skips


def test_simulator_address():
    assert px4.parse_simulator_address("tcp:127.0.0.1:4560") == ("127.0.0.1", 4560)
    for bad in ("udp:127.0.0.1:4560", "127.0.0.1:4560", "tcp:host", "tcp:h:0"):
        with pytest.raises(ValueError):
            px4.parse_simulator_address(bad)


# --- the connection ---------------------------------------------------------------------------

def test_connect_retries_until_the_simulator_listens():
    port = free_port()
    out = io.StringIO()
    conn = px4.SimulatorConnection("127.0.0.1", port)
    result = {}
    thread = threading.Thread(target=lambda: result.update(r=conn.connect(WAIT_S, out=out)))
    thread.start()
    try:
        poll(lambda: "Waiting for simulator" in out.getvalue(), WAIT_S, "the waiting message")
        server = socket.socket()
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        server.bind(("127.0.0.1", port))
        server.listen(1)
        server.settimeout(WAIT_S)
        peer, _ = server.accept()
        thread.join(WAIT_S)
        assert result["r"].connected
        assert out.getvalue().count(f"Waiting for simulator to accept connection on TCP port "
                                    f"{port}") == 1
        peer.close()
        server.close()
    finally:
        thread.join(WAIT_S)
        conn.close()


def test_connect_gives_up_after_its_timeout():
    port = free_port()
    result = px4.SimulatorConnection("127.0.0.1", port).connect(1.0, out=io.StringIO())
    assert not result.connected
    assert "within 1 s" in result.reason


# --- the protocol, end to end in one process --------------------------------------------------

class Simulator:
    """A PX4-API simulator: listens, waits for the HEARTBEAT, then per step sends
    HIL_STATE_QUATERNION then HIL_SENSOR (rotorpy's order) and waits for the answer."""

    def __init__(self) -> None:
        self.server = socket.socket()
        self.server.bind(("127.0.0.1", 0))
        self.server.listen(1)
        self.server.settimeout(WAIT_S)
        self.port = self.server.getsockname()[1]
        self.mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=51)
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        self.sock: socket.socket | None = None
        self.inbox: list = []

    def accept(self) -> None:
        self.sock, _ = self.server.accept()
        self.sock.settimeout(0.05)
        self.wait_for("HEARTBEAT")

    def _pump(self) -> None:
        try:
            data = self.sock.recv(65536)
        except socket.timeout:
            return
        self.inbox += self.parser.parse_buffer(data) or []

    def wait_for(self, kind: str):
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:
            for i, msg in enumerate(self.inbox):
                if msg.get_type() == kind:
                    return self.inbox.pop(i)
            self._pump()
        raise AssertionError(f"no {kind} within {WAIT_S} s")

    def step(self, stamp: int) -> None:
        hover = (1.0, 0.0, 0.0, 0.0)
        lat, lon = round(PX4_SITL_HOME.lat_deg * 1e7), round(PX4_SITL_HOME.lon_deg * 1e7)
        self.sock.sendall(self.mav.hil_state_quaternion_encode(
            stamp, hover, 0.0, 0.0, 0.0, lat, lon, round(PX4_SITL_HOME.alt_m * 1000), 0, 0, 0,
            0, 0, 0, 0, -1000).pack(self.mav) + self.mav.hil_sensor_encode(
            stamp, 0.0, 0.0, -9.81, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 15.0,
            0x3F).pack(self.mav))

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
        self.server.close()


def run_autopilot(tmp_path: Path, port: int) -> tuple[AutopilotProcess, threading.Thread]:
    proc = AutopilotProcess(load_airframe("seed"), 0, ("127.0.0.1", 0), ("127.0.0.1", 0), None,
                            ("127.0.0.1", 0), None, 50, False, False, tmp_path, None,
                            simulator=("127.0.0.1", port), simulator_timeout_s=WAIT_S)
    thread = threading.Thread(target=proc.run, daemon=True)
    thread.start()
    return proc, thread


@pytest.mark.parametrize("sim_hz", [250, 1000])
def test_one_answer_per_hil_sensor_and_the_cascade_rates(tmp_path, sim_hz):
    sim = Simulator()
    proc, thread = run_autopilot(tmp_path, sim.port)
    position_steps = []
    step = proc.cascade.step

    def counting_step(tick, state, setpoint):
        out = step(tick, state, setpoint)
        if out.position_updated:
            position_steps.append(tick)
        return out
    proc.cascade.step = counting_step
    try:
        sim.accept()
        assert proc.params.set("THR_MDL_FAC", 1.0).ok
        t, dt, n = 0.0, 1.0 / sim_hz, sim_hz // 2  # half a simulated second
        for _ in range(n):
            stamp = int(t * 1e6)
            sim.step(stamp)
            reply = sim.wait_for("HIL_ACTUATOR_CONTROLS")
            assert reply.time_usec == stamp
            assert reply.flags & mavlink2.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
            assert reply.mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED  # the seed starts armed
            fractions = proc.px4_fractions
            for u, f in zip(reply.controls[:4], fractions):
                assert u == pytest.approx(px4.command_from_thrust(f, 1.0), abs=1e-6)
            assert all(c == 0.0 for c in reply.controls[4:])
            t += dt
        assert not [m for m in sim.inbox if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
        assert proc.px4_sensors == n
        # the attitude loop at min(sim rate, 500 Hz), the position stage at 100 Hz
        assert proc.px4_ticks == min(sim_hz, 500) // 2
        assert len(position_steps) == 50
        # hovering: the rotors' thrust is m g, the commands u with 25 N u^2 each
        total_N = sum(25.0 * u * u for u in reply.controls[:4])
        assert total_N == pytest.approx(3.0 * 9.81, rel=0.05)
    finally:
        proc.stop_requested = True
        thread.join(WAIT_S)
        sim.close()
    assert not thread.is_alive()


def test_a_free_running_simulator_is_answered_step_for_step(tmp_path):
    """A simulator that does not wait (no lockstep: it steps on its own wall clock at 250 Hz,
    as Gazebo without lockstep) gets one answer per HIL_SENSOR all the same, in order, each
    with its stamp; the cascade runs on the stamps, not on when they arrive."""
    sim = Simulator()
    proc, thread = run_autopilot(tmp_path, sim.port)
    try:
        sim.accept()
        n, period_s = 125, 0.004  # half a second of real time
        start = time.monotonic()
        for k in range(n):
            sim.step(k * 4000)
            sim._pump()  # take what has come back, without waiting for it
            delay = start + (k + 1) * period_s - time.monotonic()
            if delay > 0:
                time.sleep(delay)  # the simulator's own real-time pacing, not a wait
        poll(lambda: (sim._pump() or True) and sum(
            m.get_type() == "HIL_ACTUATOR_CONTROLS" for m in sim.inbox) >= n, WAIT_S,
            "an answer to every HIL_SENSOR")
        answers = [m for m in sim.inbox if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
        assert [m.time_usec for m in answers] == [k * 4000 for k in range(n)]
        assert proc.px4_sensors == n
        assert proc.px4_ticks == n  # 250 Hz stamps: every other tick of the 500 Hz loop
    finally:
        proc.stop_requested = True
        thread.join(WAIT_S)
        sim.close()
    assert not thread.is_alive()


# --- the codec's PX4-API section ---------------------------------------------------------------

def test_stream_parser_joins_split_frames():
    from autopilot.codec import Codec, MavlinkStream
    codec = Codec(1, 1)
    data = codec.encode_heartbeat() + codec.encode_actuators(1234, (0.1, 0.2), True, True)
    parser = MavlinkStream(accept_mavlink1=True)
    got = []
    for i in range(len(data)):  # one byte per recv
        got += parser.feed(data[i:i + 1])
    assert [m.get_type() for m in got] == ["HEARTBEAT", "HIL_ACTUATOR_CONTROLS"]
    assert got[1].time_usec == 1234 and parser.rx_errors == 0


def test_hil_state_quaternion_and_gps_around_an_origin():
    from autopilot.codec import (Codec, MavlinkStream, SimulatorOrigin, decode_px4_hil_gps,
                                 decode_px4_state, external_pose, simulator_origin_of)
    from autopilot.control.types import VehicleState
    from autopilot.estimation.samples import GpsSample
    codec, parser = Codec(1, 1), MavlinkStream(accept_mavlink1=True)
    # heading east with w < 0, as rotorpy sends its identity attitude
    truth = VehicleState((1.234, -2.345, -2.5), (0.5, -0.25, 0.1),
                         (0.0, 0.0, 0.7071068, -0.7071068), (0.1, 0.2, 0.3))
    msg, = parser.feed(codec.encode_hil_state_quaternion(4000, truth))
    origin = SimulatorOrigin(PX4_SITL_HOME.lat_deg, PX4_SITL_HOME.lon_deg, PX4_SITL_HOME.alt_m)
    stamp, state = decode_px4_state(msg, origin)
    assert stamp == 4000
    quantum = origin.quantum_m()
    for got, want, q in zip(state.position_m, truth.position_m, quantum):
        assert abs(got - want) <= q / 2 + 1e-9
    assert state.velocity_m_s == pytest.approx(truth.velocity_m_s, abs=0.005)
    assert state.body_rate_rad_s == pytest.approx(truth.body_rate_rad_s, abs=1e-6)
    assert origin.quantisation_sigma_m() == pytest.approx(quantum[0] / math.sqrt(12))
    first = simulator_origin_of(msg)  # "about the first message": it is at local 0
    assert first.to_local(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt / 1e3) == (0.0, 0.0, 0.0)
    pose = external_pose(stamp, state, 0.005, 0.01)
    assert pose.position_m == state.position_m and pose.attitude == state.attitude
    gps = GpsSample(8000, (3.0, 4.0, -10.0), (1.0, 2.0, -0.5), 0.5, 0.8)
    msg, = parser.feed(codec.encode_hil_gps(gps))
    back = decode_px4_hil_gps(msg, origin)
    assert back.time_usec == 8000 and back.fix_type == 3
    assert back.position_m == pytest.approx(gps.position_m, abs=0.006)
    assert back.velocity_m_s == pytest.approx(gps.velocity_m_s, abs=0.005)
