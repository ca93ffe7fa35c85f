"""UDP endpoints on loopback (or a configured address), shared by every process of the pair.

Thin wrappers over ``socket``: bind (port 0 picks a free port), send without raising when the
peer is gone (UDP has no connection; an ICMP "port unreachable" must not kill a flight
controller), receive with a timeout; and PX4 SITL's port plan (``*_PORT_BASE``), which every
process of the pair and the ground-station tools share. No MAVLink here: bytes only.
"""

from __future__ import annotations

import os
import select
import socket
import struct
import time

MAX_DATAGRAM_BYTES = 65535

# PX4 SITL's UDP port plan; instance I adds I to every port (and has MAVLink system id I + 1).
SIM_PORT_BASE = 4560
"""The plant (simulator) binds it; the autopilot sends there."""
GCS_LOCAL_PORT_BASE = 18570
"""The autopilot's ground-station link binds it and answers every address that talks to it:
any number of scripts (every ``gcs`` command by default) call it here."""
GCS_REMOTE_PORT_BASE = 14550
"""The ground-station link sends here unasked: the one ground station that listens
(QGroundControl, or ``mavproxy.py --master=udp:127.0.0.1:14550``)."""
API_LOCAL_PORT_BASE = 14580
"""The autopilot's offboard-API link binds it and answers every address that talks to it."""
API_REMOTE_PORT_BASE = 14540
"""The offboard-API link sends here unasked (MAVSDK's ``udpin://0.0.0.0:14540``)."""

Address = tuple[str, int]

_DONTWAIT = getattr(socket, "MSG_DONTWAIT", 0)  # 0 where the system has no such flag


class UdpEndpoint:
    """A bound UDP socket. ``address`` is the (host, port) actually bound."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.address: Address = self.sock.getsockname()
        self.send_errors = 0

    def send(self, data: bytes, peer: Address) -> bool:
        """Send ``data`` to ``peer``; False (counted in ``send_errors``) where it could not go.
        Never blocks, whatever ``set_receive_timeout`` made of the socket."""
        try:
            self.sock.sendto(data, _DONTWAIT, peer)
            return True
        except OSError:
            self.send_errors += 1
            return False

    def recv(self) -> tuple[bytes, Address] | None:
        """One datagram if one is waiting, else None (never blocks, whatever
        ``set_receive_timeout`` made of the socket)."""
        try:
            return self.sock.recvfrom(MAX_DATAGRAM_BYTES, _DONTWAIT)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError:  # e.g. ECONNREFUSED reported from an earlier send
            return None

    def set_receive_timeout(self, timeout_s: float) -> None:
        """Make ``recv_waiting`` wait up to ``timeout_s`` for a datagram: the socket becomes
        blocking with SO_RCVTIMEO, which the kernel keeps in whole jiffies (1-10 ms each): the
        wait may end up to a jiffy before or after ``timeout_s``, so it suits only a timeout
        that nothing is timed by. ``recv`` and ``send`` still never block."""
        usec = max(1, round(timeout_s * 1e6))
        self.sock.setblocking(True)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO,
                             struct.pack("ll", usec // 1_000_000, usec % 1_000_000))

    def recv_waiting(self) -> tuple[bytes, Address] | None:
        """One datagram, waited for in one system call for at most the receive timeout
        (``set_receive_timeout``; without one, as ``recv``); None when none came."""
        try:
            return self.sock.recvfrom(MAX_DATAGRAM_BYTES)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError:
            return None

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()


def wait_readable(endpoints: list[UdpEndpoint], timeout_s: float) -> list[UdpEndpoint]:
    """The endpoints with a datagram waiting, after at most ``timeout_s`` seconds."""
    try:
        ready, _, _ = select.select(endpoints, [], [], max(0.0, timeout_s))
    except InterruptedError:
        return []
    return ready


def parse_address(text: str, default_host: str = "127.0.0.1") -> Address:
    """``"HOST:PORT"`` or ``"PORT"`` -> (host, port)."""
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = default_host, text
    try:
        value = int(port)
    except ValueError:
        raise ValueError(f"bad UDP address {text!r}: expected HOST:PORT") from None
    if not 0 <= value <= 65535:
        raise ValueError(f"bad UDP port in {text!r}")
    return (host or default_host, value)


BUSY_SPIN_S = 0.002
"""How long a busy wait (``Readiness(busy=True)``, ``--busy-wait``) polls before it sleeps on
its sockets for the rest of its timeout: ten times a lockstep hand-over here (0.1-0.2 ms for
the other process's part of a step, `bench/step_profile.py`); a process that waits longer is
waiting for something else (a ground station, a resend, a paced step, a peer without a CPU)."""


class Readiness:
    """Which of a fixed set of endpoints have a datagram waiting: ``wait_readable`` for a loop
    that asks about the same endpoints at every turn, on epoll where the system has it
    (registered once: no descriptor sets built per call), else on ``select``.

    busy : wait without sleeping first (``--busy-wait``): poll the endpoints with a zero
    timeout, yielding the CPU between polls to any other process that wants it
    (``os.sched_yield``: on an idle CPU it returns at once), until one is readable, the timeout
    has passed, or ``BUSY_SPIN_S`` has; then sleep on them for the rest of the timeout as
    without ``busy``. In a lockstep pair at full speed the peer answers well within
    ``BUSY_SPIN_S``, so a datagram is seen within a poll's few microseconds of its arrival
    instead of after the scheduler has woken the process (tens of microseconds on a VM, more
    when the CPU has gone idle), with its code and data still in that CPU's caches: the process
    keeps its CPU at 100 % while the pair flies. A pair that waits (for a ground station, a
    resend, a paced step) sleeps after ``BUSY_SPIN_S``, and so does a process whose peer has
    lost its CPU to other work. For a lockstep pair at full speed with a CPU for each process
    (``sitl demo --busy-wait``); with the peer on the same CPU it is slower than sleeping.

    epoll : the ``select.epoll`` the endpoints are registered with (None without epoll): its
    ``poll(timeout_s)`` is ``wait``'s answer as (fd, events) pairs, for a loop that needs only
    to know whether anything is readable (the plant's wait for its one peer).
    """

    def __init__(self, endpoints, busy: bool = False) -> None:
        self.endpoints = list(endpoints)
        self.busy = busy
        self.epoll = None
        if hasattr(select, "epoll"):
            self.epoll = select.epoll()
            for endpoint in self.endpoints:
                self.epoll.register(endpoint.fileno(), select.EPOLLIN)

    def wait(self, timeout_s: float) -> set[int] | list:
        """The file descriptors (``fileno()``) of the endpoints with a datagram waiting, after
        at most ``timeout_s`` seconds (a container: test with ``in``)."""
        if self.busy:
            return self._wait_busy(timeout_s)
        return self._poll(timeout_s)

    def _poll(self, timeout_s: float) -> set[int] | tuple:
        if self.epoll is None:
            return {e.fileno() for e in wait_readable(self.endpoints, timeout_s)}
        try:
            events = self.epoll.poll(max(0.0, timeout_s))
        except InterruptedError:
            return ()
        if len(events) == 1:
            return (events[0][0],)
        return {fd for fd, _ in events}

    def _wait_busy(self, timeout_s: float) -> set[int] | tuple:
        poll = self._poll
        ready = poll(0.0)
        if ready or timeout_s <= 0.0:
            return ready
        clock = time.monotonic
        start = clock()
        spin_until = start + (timeout_s if timeout_s < BUSY_SPIN_S else BUSY_SPIN_S)
        relax = os.sched_yield
        while True:
            relax()
            ready = poll(0.0)
            if ready:
                return ready
            now = clock()
            if now >= spin_until:
                break
        left = start + timeout_s - now
        return poll(left) if left > 0.0 else ready

    def close(self) -> None:
        if self.epoll is not None:
            self.epoll.close()
