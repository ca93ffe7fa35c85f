"""``--busy-wait``: the lockstep pair's processes poll instead of sleeping (``Readiness``'s busy
wait), each on its own CPU (``busy_cpus``); refused where it cannot work. The flight it flies
is the golden one, bit for bit: ``tests/test_bit_exact.py``. And the waits without it: the
epoll (``Readiness``) and the autopilot's blocking read of the simulator link
(``UdpEndpoint.recv_waiting``)."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import pytest

from autopilot import udp
from autopilot.udp import Readiness, UdpEndpoint
from sitl.supervisor import busy_cpus

WAIT_GUARD_S = 10.0  # a wait that should return at once is given this long, and must not use it


@pytest.fixture
def endpoints():
    a, b = UdpEndpoint(), UdpEndpoint()
    yield a, b
    a.close()
    b.close()


@pytest.mark.parametrize("busy", [False, True])
def test_a_waiting_datagram_is_seen_at_once_and_silence_waits_out_the_timeout(endpoints, busy):
    a, b = endpoints
    readiness = Readiness([a, b], busy=busy)
    try:
        start = time.monotonic()
        assert not readiness.wait(0.05)  # nothing sent: empty, after the timeout
        assert time.monotonic() - start >= 0.05
        assert not readiness.wait(0.0)
        a.send(b"x", b.address)
        start = time.monotonic()
        ready = readiness.wait(WAIT_GUARD_S)
        assert b.fileno() in ready and a.fileno() not in ready
        assert time.monotonic() - start < WAIT_GUARD_S / 2
        assert b.recv()[0] == b"x"
    finally:
        readiness.close()


def test_a_blocking_read_takes_a_datagram_at_once_waits_out_silence_and_recv_never_blocks(
        endpoints):
    """``recv_waiting`` after ``set_receive_timeout``: one datagram at once when it waits,
    else None after the timeout (in whole jiffies: not before it); ``recv`` on the same
    socket still returns at once."""
    a, b = endpoints
    b.set_receive_timeout(0.05)
    start = time.monotonic()
    assert b.recv() is None  # nothing waiting: at once, though the socket now blocks
    assert time.monotonic() - start < 0.04
    assert b.recv_waiting() is None  # nothing sent: None, after the timeout
    assert time.monotonic() - start >= 0.05
    a.send(b"x", b.address)
    a.send(b"y", b.address)
    start = time.monotonic()
    assert b.recv_waiting() == (b"x", a.address)
    assert b.recv() == (b"y", a.address)
    assert time.monotonic() - start < 0.04
    timer = threading.Timer(0.05, a.send, (b"late", b.address))
    try:
        b.set_receive_timeout(WAIT_GUARD_S)
        start = time.monotonic()
        timer.start()
        assert b.recv_waiting() == (b"late", a.address)  # a datagram arriving ends the wait
        assert 0.04 <= time.monotonic() - start < WAIT_GUARD_S / 2
    finally:
        timer.cancel()


@pytest.mark.parametrize("busy", [False, True])
def test_a_datagram_arriving_during_the_wait_ends_it(endpoints, busy):
    a, b = endpoints
    readiness = Readiness([b], busy=busy)
    timer = threading.Timer(0.05, a.send, (b"late", b.address))
    try:
        start = time.monotonic()
        timer.start()
        ready = readiness.wait(WAIT_GUARD_S)
        assert b.fileno() in ready
        assert 0.04 <= time.monotonic() - start < WAIT_GUARD_S / 2
    finally:
        timer.cancel()
        readiness.close()


def test_a_busy_wait_polls_then_sleeps_after_its_spin(endpoints, monkeypatch):
    """Within BUSY_SPIN_S the wait polls (zero timeouts); past it, it sleeps on the sockets for
    the rest of its timeout, so a long silence costs BUSY_SPIN_S of CPU, not the whole wait."""
    a, b = endpoints
    readiness = Readiness([b], busy=True)
    poll = readiness._poll
    timeouts = []

    def counted(timeout_s):
        timeouts.append(timeout_s)
        return poll(timeout_s)
    monkeypatch.setattr(readiness, "_poll", counted)
    try:
        cpu, wall = time.thread_time(), time.monotonic()
        assert not readiness.wait(0.3)
        cpu, wall = time.thread_time() - cpu, time.monotonic() - wall
        assert wall >= 0.3 and cpu < 0.1, (cpu, wall)
        assert len(timeouts) > 1 and set(timeouts[:-1]) == {0.0}  # polled, then
        assert 0.3 - udp.BUSY_SPIN_S - 0.05 < timeouts[-1] <= 0.3 - udp.BUSY_SPIN_S  # slept
        timeouts.clear()
        monkeypatch.setattr(udp, "BUSY_SPIN_S", 60.0)   # a spin longer than the silence:
        timer = threading.Timer(0.1, a.send, (b"x", b.address))  # a poll finds the datagram
        timer.start()
        try:
            assert b.fileno() in readiness.wait(WAIT_GUARD_S)
        finally:
            timer.cancel()
        assert len(timeouts) > 1 and set(timeouts) == {0.0}
    finally:
        readiness.close()


def test_busy_cpus_places_the_plant_and_the_autopilot_apart():
    assert busy_cpus(None) == (None, None) == busy_cpus("none")
    allowed = sorted(os.sched_getaffinity(0))
    if len(allowed) >= 2:
        plant, autopilot = busy_cpus("auto")
        assert plant != autopilot and {plant, autopilot} <= set(allowed)
        assert busy_cpus("auto", instance=1) != (plant, plant)
        assert busy_cpus(f"{allowed[1]},{allowed[0]}") == (allowed[1], allowed[0])
    for text, why in [(str(allowed[0]), "give two CPUs"), (f"{allowed[0]},{allowed[0]}",
                      "two different CPUs"), ("9999,0", "not one of the CPUs"),
                      ("a,b", "expected PLANT,AUTOPILOT")]:
        with pytest.raises(ValueError, match=why):
            busy_cpus(text)


def test_busy_cpus_refuses_a_machine_of_one_cpu():
    code = ("import os, sys; os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})\n"
            "from sitl.supervisor import busy_cpus\n"
            "try:\n    busy_cpus('auto')\nexcept ValueError as e:\n    print(e); sys.exit(3)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 3, out.stderr
    assert "--busy-wait needs two CPUs" in out.stdout


@pytest.mark.parametrize("argv, why", [
    (["--cpu", "0"], "give two CPUs, PLANT,AUTOPILOT"),
    (["--px4-api", "--scenario", "seed_gps"], "own UDP link, not --px4-api"),
])
def test_sitl_demo_refuses_a_busy_wait_it_cannot_fly(tmp_path, argv, why):
    out = subprocess.run([sys.executable, "-m", "sitl.cli", "demo", "--busy-wait", *argv,
                          "--quiet", "--out", str(tmp_path / "out")], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 2 and why in out.stderr, out.stderr
    assert not (tmp_path / "out").exists()  # refused before anything was written


@pytest.mark.parametrize("module, argv", [
    ("sitl_plant", ["--px4-api", "--scenario", "seed_gps", "--port", "0"]),
    ("autopilot", ["--simulator", "tcp:127.0.0.1:9", "--gcs-port", "0", "--api-port", "0",
                   "--no-log"]),
])
def test_the_processes_refuse_busy_wait_over_px4s_simulator_api(tmp_path, module, argv):
    out = subprocess.run([sys.executable, "-m", module, "--busy-wait", *argv,
                          *(["--data-dir", str(tmp_path)] if module == "autopilot" else [])],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, out.stdout + out.stderr
    assert "--busy-wait works on this project's own" in out.stderr
