"""PX4's simulator API, the autopilot's side (``autopilot --simulator tcp:HOST:PORT``).

What PX4's ``simulator_mavlink`` module does, for any simulator that speaks it (Gazebo Classic,
jMAVSim, AirSim, rotorpy's ``PX4Multirotor``, this project's ``sitl-plant --px4-api``):

- transport: TCP, the SIMULATOR listens (PX4: 4560 + instance) and the autopilot connects,
  retrying once a second while it prints PX4's "Waiting for simulator to accept connection on
  TCP port N" (once); a MAVLink 2 byte stream, parsed by one persistent parser (frames split
  across ``recv`` calls are joined). HEARTBEAT once connected, then about 1 Hz.
- simulator -> autopilot: HIL_SENSOR every physics step (its ``time_usec`` is the clock: the
  autopilot has no other), HIL_GPS at the GPS rate, HIL_STATE_QUATERNION (the ground truth);
  the codec's "PX4 simulator API" section decodes them.
- autopilot -> simulator: exactly one HIL_ACTUATOR_CONTROLS per HIL_SENSOR, stamped with that
  HIL_SENSOR's time, controls[0:4] the rotor commands in PX4's quad-X order, mode
  MAV_MODE_FLAG_SAFETY_ARMED when armed, flags HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP.

Pure parts here: the address, the thrust model (``command_from_thrust``, PX4's THR_MDL_FAC), the
IMU integration between attitude ticks (``ImuIntegrator``) and the tick clock
(``TickClock``); the socket part is ``SimulatorConnection``. ``autopilot.process`` wires them to
the controller, the estimator and the ground-station links.
"""

from __future__ import annotations

import math
import select
import socket
import sys
import time
from dataclasses import dataclass

from autopilot.estimation.samples import ImuSample

RETRY_PERIOD_S = 1.0
"""PX4 retries the connection once a second."""
STAMP_JITTER_US = 1
"""A HIL_SENSOR stamp up to this far before an attitude tick counts as on it: rotorpy stamps
``int(t * 1e6)`` of a float clock summed step by step (0.012 s may come as 11999 µs)."""
RECV_BYTES = 65536


def parse_simulator_address(text: str) -> tuple[str, int]:
    """``"tcp:HOST:PORT"`` -> (HOST, PORT); ValueError for anything else (PX4's simulator API
    is TCP only here)."""
    scheme, sep, rest = text.partition(":")
    host, sep2, port = rest.rpartition(":")
    if scheme != "tcp" or not sep or not sep2 or not host:
        raise ValueError(f"--simulator {text!r}: expected tcp:HOST:PORT (PX4's simulator API, "
                         "e.g. tcp:127.0.0.1:4560)")
    try:
        value = int(port)
    except ValueError:
        raise ValueError(f"--simulator {text!r}: bad port {port!r}") from None
    if not 0 < value <= 65535:
        raise ValueError(f"--simulator {text!r}: port must be 1..65535")
    return host, value


# --- the thrust model ---------------------------------------------------------------------------

def thrust_from_command(u: float, factor: float) -> float:
    """PX4's thrust model (THR_MDL_FAC = ``factor`` f): normalized thrust t = (1 − f) u + f u²
    of a rotor command u in [0, 1]. f = 0: thrust linear in the command; f = 1: thrust goes with
    the command squared (a motor model whose command is the rotor speed: Gazebo's, rotorpy's)."""
    return (1.0 - factor) * u + factor * u * u


def command_from_thrust(t: float, factor: float) -> float:
    """The inverse of ``thrust_from_command``: the command u in [0, 1] for the normalized thrust
    t (a rotor's thrust over its maximum, clipped to [0, 1]; NaN gives 0: never send NaN),
    u = (−(1 − f) + √((1 − f)² + 4 f t)) / (2 f), u = t when f = 0."""
    if not t > 0.0:  # also NaN
        return 0.0
    if t >= 1.0:
        return 1.0
    if factor <= 0.0:
        return t
    a = 1.0 - factor
    return (-a + math.sqrt(a * a + 4.0 * factor * t)) / (2.0 * factor)


def rotor_commands(rotor_fraction, factor: float) -> tuple[float, ...]:
    """Each rotor's thrust fraction (of thrust_max_N, PX4's order) -> its command."""
    return tuple(command_from_thrust(float(t), factor) for t in rotor_fraction)


# --- the clock: HIL_SENSOR time -> attitude ticks ------------------------------------------------

class TickClock:
    """Which attitude tick a HIL_SENSOR stamp reaches: the cascade runs at its own fixed rate
    (``attitude_hz``) on the simulator's clock whatever rate the simulator steps at (PX4 at
    250 Hz under Gazebo). ``due(stamp)`` returns the tick to run now, or None when the stamp
    has not reached the next one (a simulator faster than the attitude rate); a simulator
    slower than it skips ticks (the cascade's position stage still runs once per position
    period: ``Cascade.step``). Stamps within ``STAMP_JITTER_US`` before a tick are on it."""

    def __init__(self, attitude_hz: int) -> None:
        self.attitude_hz = int(attitude_hz)
        self.last_tick: int | None = None

    def tick_of(self, stamp_usec: int) -> int:
        return (int(stamp_usec) + STAMP_JITTER_US) * self.attitude_hz // 1_000_000

    def due(self, stamp_usec: int) -> int | None:
        tick = self.tick_of(stamp_usec)
        if self.last_tick is not None and tick <= self.last_tick:
            return None
        self.last_tick = tick
        return tick


class ImuIntegrator:
    """The HIL_SENSOR IMU samples between two attitude ticks -> one ImuSample over that time
    (as PX4's sensors module hands EKF2 integrated delta angle and delta velocity): each sample
    counts for the time since the previous stamp (the first for ``nominal_dt_s``); the result
    is the time-weighted mean specific force and body rate, ``dt_s`` the time covered."""

    def __init__(self, nominal_dt_s: float) -> None:
        self.nominal_dt_s = nominal_dt_s
        self.last_stamp: int | None = None
        self._clear()

    def _clear(self) -> None:
        self._dt = 0.0
        self._f = [0.0, 0.0, 0.0]
        self._w = [0.0, 0.0, 0.0]

    def add(self, stamp_usec: int, specific_force_m_s2, body_rate_rad_s) -> None:
        dt = (self.nominal_dt_s if self.last_stamp is None
              else max(0.0, (stamp_usec - self.last_stamp) / 1e6))
        self.last_stamp = stamp_usec
        if dt == 0.0:  # a repeated stamp: weigh it as one nominal step rather than drop it
            dt = 1e-6
        self._dt += dt
        for i in range(3):
            self._f[i] += dt * float(specific_force_m_s2[i])
            self._w[i] += dt * float(body_rate_rad_s[i])

    def take(self, stamp_usec: int) -> ImuSample | None:
        """The integrated sample ending at ``stamp_usec`` (None if nothing was added)."""
        if self._dt <= 0.0:
            return None
        dt = self._dt
        sample = ImuSample(int(stamp_usec), (self._f[0] / dt, self._f[1] / dt, self._f[2] / dt),
                           (self._w[0] / dt, self._w[1] / dt, self._w[2] / dt), dt)
        self._clear()
        return sample


# --- the connection ----------------------------------------------------------------------------

@dataclass
class ConnectResult:
    connected: bool
    reason: str = ""


class SimulatorConnection:
    """The TCP client link to a simulator: ``connect`` (retrying), ``recv`` (bytes), ``send``.

    ``fileno()`` lets the process's main loop wait on it beside its UDP links."""

    def __init__(self, host: str, port: int) -> None:
        self.host = host
        self.port = port
        self.sock: socket.socket | None = None
        self.bytes_in = 0
        self.bytes_out = 0

    def connect(self, timeout_s: float | None, stop=lambda: False,
                out=sys.stdout) -> ConnectResult:
        """Connect, retrying every RETRY_PERIOD_S while the simulator is not listening; print
        PX4's waiting message once. Gives up after ``timeout_s`` (None: never) or when
        ``stop()`` says so."""
        start = time.monotonic()
        told = False
        while True:
            sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            sock.settimeout(RETRY_PERIOD_S)
            try:
                sock.connect((self.host, self.port))
            except OSError as exc:
                sock.close()
                if not isinstance(exc, (ConnectionError, TimeoutError)):  # else: not listening
                    return ConnectResult(False, f"cannot connect to {self.host}:{self.port}: "
                                                f"{exc}")
                if not told:
                    print(f"autopilot: Waiting for simulator to accept connection on TCP port "
                          f"{self.port}", file=out, flush=True)
                    told = True
                waited = time.monotonic() - start
                if timeout_s is not None and waited >= timeout_s:
                    return ConnectResult(False, f"no simulator accepted a connection on "
                                                f"{self.host}:{self.port} within {timeout_s:g} s")
                if stop():
                    return ConnectResult(False, "stopped")
                left = RETRY_PERIOD_S if timeout_s is None else min(RETRY_PERIOD_S,
                                                                    timeout_s - waited)
                time.sleep(max(0.0, left))  # PX4's retry period (a wall-clock wait by design)
                continue
            sock.settimeout(None)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.setblocking(False)
            self.sock = sock
            print(f"autopilot: Simulator connected on TCP port {self.port}", file=out,
                  flush=True)
            return ConnectResult(True)

    def fileno(self) -> int:
        return self.sock.fileno() if self.sock is not None else -1

    def recv(self) -> bytes | None:
        """What waits on the stream (b"" when nothing does); None when the simulator closed."""
        try:
            data = self.sock.recv(RECV_BYTES)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            return None
        if not data:
            return None
        self.bytes_in += len(data)
        return data

    def send(self, data: bytes) -> bool:
        """Send all of ``data`` (the stream is non-blocking: wait for room, at most 1 s)."""
        if self.sock is None:
            return False
        view = memoryview(data)
        deadline = time.monotonic() + 1.0
        while view:
            try:
                n = self.sock.send(view)
            except (BlockingIOError, InterruptedError):
                if time.monotonic() > deadline:
                    return False
                select.select([], [self.sock], [], 0.05)
                continue
            except OSError:
                return False
            view = view[n:]
            self.bytes_out += n
        return True

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None
