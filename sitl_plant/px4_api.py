"""``sitl-plant --px4-api``: the plant as a simulator on PX4's simulator API (Gazebo's role).

PX4's ``simulator_mavlink`` connects to its simulator over TCP; this module is that simulator.
It listens on TCP ``--bind``:4560 + instance (``--port 0``: a free port; the bound one is printed
on the line ``sitl-plant: waiting for the flight controller (PX4's simulator API) on tcp
HOST:PORT``), accepts ONE flight controller (then stops listening), and once per attitude period
of the scenario (the step it exposes; the physics substeps inside, as in the UDP mode) sends, in
this order, in one write:

- HIL_GPS (#113) when a fix is delivered at this tick (``Codec.encode_hil_gps``), and the motion
  capture's ODOMETRY (#331, MAV_FRAME_LOCAL_FRD: PX4's external vision) when one is;
- HIL_STATE_QUATERNION (#115): the true state (``Codec.encode_hil_state_quaternion``; the
  acceleration field the true specific force, body FRD);
- HIL_SENSOR (#107), every step, stamped with the simulation time (the flight controller's
  clock): the IMU of ``[sensors.imu]``, the magnetometer and the barometer at the ticks they are
  due, ``fields_updated`` exactly their bits (``Codec.encode_sensor_frame``). The IMU sample of a
  step covers the attitude period before it, so the first step (t = 0) has none, and neither has
  a step inside an IMU outage: when no part is due, the HIL_SENSOR goes out all the same with
  ``fields_updated`` 0 (``encode_px4_hil_sensor_tick``), the clock's tick. It comes last, so
  whatever a client has received when it reads a HIL_SENSOR is all of that step.

Lockstep (PX4's HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP): the physics advances only when the
HIL_ACTUATOR_CONTROLS whose ``time_usec`` is this step's stamp has arrived; an answer to an
older stamp is counted (``duplicate_datagrams``) and skipped. A flight controller that answers
without the lockstep flag runs free: from then on each step takes the latest command received
without waiting for it (pace such a run with ``--speed``). TCP loses nothing, so nothing is
resent; any message (the autopilot's 1 Hz HEARTBEAT too) keeps the link alive, and after
``--link-timeout`` of silence, or when the flight controller closes the connection, the plant
reports it lost and exits with status 3 (``process.EXIT_LINK_LOST``).

Commands: ``controls[0:4]``, PX4's quad-X order (front right, rear left, front left, rear right,
as ``autopilot.mixer``), each a rotor command u: as Gazebo's motor model, rotor speed is linear in
u, so the thrust asked of the rotor is T = thrust_max_N u² (u clipped to [0, 1]; the vehicle
file's ``thrust_model_factor`` f gives the general curve (1 − f) u + f u², 1 for ours), then the
scenario's actuator model (limits, motor lag) applies; with the armed bit clear every rotor is 0;
a command that is not a number stops its rotor and is counted (``bad_actuators``). The
``ideal`` actuator (unbounded, negative thrust) is refused, and so is a scenario without an IMU:
PX4's commands live in [0, 1] and its simulator API is sensor messages.

``--samples``, ``--summary``, ``--timing``, ``--speed``, ``--max-lag`` and ``--duration`` work as
in the UDP mode (``sitl_plant.process``); the summary adds ``px4_api`` (the link's counters).
"""

from __future__ import annotations

import collections
import dataclasses
import math
import select
import socket
import sys
import time

from autopilot.codec import (MavlinkStream, decode_px4_actuators,
                             encode_px4_hil_sensor_tick)
from pymavlink.dialects.v20 import common as mavlink2
from sitl_plant.process import PlantProcess

TCP_ENDPOINT_LINE = "sitl-plant: waiting for the flight controller (PX4's simulator API) on tcp"
"""The start of the line that announces the bound port (``tcp HOST:PORT`` ends it)."""
RECV_BYTES = 65536
POLL_S = 0.2
"""How often a wait looks at a stop request (SIGTERM)."""
ROTORS = 4


class Px4ApiError(ValueError):
    """A scenario PX4's simulator API cannot serve (the message says why)."""


def check_scenario(scenario) -> None:
    """Raise Px4ApiError unless ``scenario`` can be served over PX4's simulator API: bounded
    actuators (not ``ideal``) and an IMU."""
    if scenario.actuator == "ideal":
        raise Px4ApiError(
            f"scenario {scenario.name}: --px4-api needs a bounded actuator model (plant.actuator "
            f"= \"quad_x\"): the 'ideal' actuator applies unbounded and negative thrust (the "
            f"seed's idealised world), and PX4's rotor commands live in [0, 1]")
    imu = (scenario.sensors_config or {}).get("imu")
    if imu is None or imu.get("enabled", True) is False:
        raise Px4ApiError(
            f"scenario {scenario.name}: --px4-api needs sensors ([sensors.imu] at least): PX4's "
            f"simulator API is sensor messages (HIL_SENSOR carries its clock and IMU); fly a "
            f"scenario with sensors, e.g. seed_gps")


def rotor_fractions(controls, armed: bool, factor: float = 1.0
                    ) -> tuple[float, float, float, float]:
    """PX4's rotor commands -> each rotor's thrust as a fraction of thrust_max_N through the
    vehicle's thrust curve (``VehicleParams.thrust_model_factor`` f, PX4's THR_MDL_FAC):
    (1 − f) u + f u² with u clipped to [0, 1] (f = 1, Gazebo's motor model: rotor speed linear
    in u, thrust in its square); all 0 when not ``armed``; NaN kept for a command that is not
    finite (the plant then stops that rotor and counts it)."""
    if not armed:
        return (0.0, 0.0, 0.0, 0.0)
    out = []
    for u in controls[:ROTORS]:
        if not math.isfinite(u):
            out.append(math.nan)
        else:
            u = min(1.0, max(0.0, u))
            out.append(u * u if factor == 1.0 else (1.0 - factor) * u + factor * u * u)
    return tuple(out)  # type: ignore[return-value]


class _TcpServer:
    """The listening socket until the flight controller connects, then its connection."""

    def __init__(self, host: str, port: int) -> None:
        self.listener: socket.socket | None = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind((host, port))
        self.listener.listen(1)
        self.address = self.listener.getsockname()
        self.conn: socket.socket | None = None
        self.send_errors = 0

    def accept(self, timeout_s: float):
        """The peer's address once one connects within ``timeout_s``, else None. The listener
        is closed then: one flight controller per run."""
        assert self.listener is not None
        ready, _, _ = select.select([self.listener], [], [], timeout_s)
        if not ready:
            return None
        conn, addr = self.listener.accept()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.conn = conn
        self.listener.close()
        self.listener = None
        return addr

    def close(self) -> None:
        for s in (self.conn, self.listener):
            if s is not None:
                s.close()
        self.conn = self.listener = None


class Px4ApiPlant(PlantProcess):
    """``PlantProcess`` over PX4's simulator API (module doc); the pacing, the physics, the
    samples and the summary are the UDP mode's."""

    def __init__(self, scenario, *args, **kwargs) -> None:
        check_scenario(scenario)
        super().__init__(scenario, *args, **kwargs)
        self.stream = MavlinkStream()
        self.thrust_model_factor = scenario.vehicle.thrust_model_factor
        self._pending: collections.deque = collections.deque()
        self.lockstep = True  # until an answer comes without the lockstep flag
        self._latest = (0.0, 0.0, 0.0, 0.0)  # free-running: the last command received
        self._latest_seen = False
        self.closed_by_peer = False
        self.heartbeats = 0
        self.actuator_messages = 0
        self.other_messages = 0

    def open_endpoint(self, host: str, port: int) -> _TcpServer:
        return _TcpServer(host, port)

    # --- the per-step messages ---------------------------------------------------------------

    def state_datagram(self) -> bytes:
        st = self.plant.state
        t = self.time_usec(self.tick)
        frame = self.sensors.sample(self.tick, st)  # once per tick
        codec = self.codec
        others = dataclasses.replace(frame, imu=None, mag=None, baro=None)
        sensor = (codec.encode_sensor_frame(t, dataclasses.replace(frame, gps=None, mocap=None))
                  or encode_px4_hil_sensor_tick(codec, t))  # nothing due: the clock's tick
        return (codec.encode_sensor_frame(t, others)  # HIL_GPS, mocap ODOMETRY when delivered
                + codec.encode_hil_state_quaternion(t, st, accel_m_s2=st.specific_force_m_s2)
                + sensor)

    def send_state(self, data: bytes) -> None:
        conn = self.endpoint.conn
        if conn is None:
            return
        try:
            conn.sendall(data)
        except OSError:  # the flight controller is gone: await_actuators reports it
            self.endpoint.send_errors += 1
            self.closed_by_peer = True

    # --- the flight controller ---------------------------------------------------------------

    def wait_for_controller(self) -> bool:
        host, port = self.endpoint.address
        print(f"{TCP_ENDPOINT_LINE} {host}:{port}", flush=True)
        while not self.stop_requested:
            addr = self.endpoint.accept(POLL_S)
            if addr is not None:
                self.peer = addr
                self.peer_heard = time.monotonic()
                print(f"sitl-plant: flight controller connected from tcp {addr[0]}:{addr[1]}",
                      flush=True)
                return True
        return False

    def _read(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for bytes from the flight controller and queue their
        messages; False when the connection closed."""
        conn = self.endpoint.conn
        if conn is None or self.closed_by_peer:
            return False
        ready, _, _ = select.select([conn], [], [], max(0.0, timeout_s))
        if not ready:
            return True
        try:
            data = conn.recv(RECV_BYTES)
        except (BlockingIOError, InterruptedError):
            return True
        except OSError:
            data = b""
        if not data:
            self.closed_by_peer = True
            return False
        self.peer_heard = time.monotonic()
        self._pending.extend(self.stream.feed(data))
        return True

    def _take(self, expected_usec: int):
        """Go through the queued messages; the rotor fractions once the answer to
        ``expected_usec`` is among them (lockstep), else None."""
        pending = self._pending
        while pending:
            msg = pending.popleft()
            msg_id = msg.get_msgId()
            if msg_id == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
                self.heartbeats += 1
                continue
            if msg_id != mavlink2.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
                self.other_messages += 1
                continue
            self.actuator_messages += 1
            stamp, controls, armed, lockstep = decode_px4_actuators(msg)
            fractions = rotor_fractions(controls, armed, self.thrust_model_factor)
            if not lockstep:
                if self.lockstep:
                    print(f"sitl-plant: the flight controller runs free (no lockstep flag) at "
                          f"t = {expected_usec / 1e6:.3f} s: each step takes its latest "
                          f"command", flush=True)
                self.lockstep = False
                self._latest, self._latest_seen = fractions, True
                continue
            if stamp == expected_usec:
                self.lockstep = True
                return fractions
            self._duplicate(stamp)
        return None

    def await_actuators(self, expected_usec: int, datagram: bytes) -> tuple | None:
        """The rotor thrusts as fractions of thrust_max_N for this step (``rotor_fractions``),
        from the HIL_ACTUATOR_CONTROLS answering ``expected_usec`` (lockstep) or the latest one
        (free-running); None when the link is lost or a stop was asked."""
        last_heard = time.monotonic()
        while not self.stop_requested:
            got = self._take(expected_usec)
            if got is not None:
                return self._received(got)
            if not self.lockstep and self._latest_seen:
                if not self._read(0.0):
                    break
                got = self._take(expected_usec)
                return self._received(got if got is not None else self._latest)
            now = time.monotonic()
            last_heard = max(last_heard, self.peer_heard)
            if now - last_heard >= self.link_timeout_s:
                print(f"sitl-plant: flight controller link lost: no message for "
                      f"{self.link_timeout_s:g} s at t = {expected_usec / 1e6:.3f} s",
                      file=sys.stderr, flush=True)
                return None
            if not self._read(min(POLL_S, last_heard + self.link_timeout_s - now)):
                break
        if self.closed_by_peer and not self.stop_requested:
            print(f"sitl-plant: flight controller link lost: it closed the connection at "
                  f"t = {expected_usec / 1e6:.3f} s", file=sys.stderr, flush=True)
        return None

    def run(self) -> int:
        try:
            return super().run()
        finally:
            self.endpoint.close()

    def summary(self) -> dict:
        out = super().summary()
        out["rx_errors"] += self.stream.rx_errors
        out["px4_api"] = {"lockstep": self.lockstep, "actuator_messages": self.actuator_messages,
                          "heartbeats": self.heartbeats, "other_messages": self.other_messages,
                          "closed_by_peer": self.closed_by_peer}
        return out
