"""The speed and timing bench of the SITL pair (issue 5): one entry point, one table, one JSON.

    python bench/run.py [--quick] [--json PATH]
    python bench/run.py --table PATH     # an earlier run's table, from its JSON

Figures (each the median over repeated runs, with ``NAME_min`` and ``NAME_max`` beside it in
the JSON; what each one measures and models is in ``bench/README.md``):

- ``lockstep_speed_factor``: ``sitl demo``'s flight (seed, UDP, lockstep, full speed, the
  ``gcs lissajous`` stream, its three processes on one CPU as ``--cpu auto`` puts them),
  simulated s per wall s from the first target on; ``lockstep_held_start_s`` the wall time t = 0
  was held before it (``gcs lissajous`` starting up); ``lockstep_unpinned_speed_factor`` the
  same with ``--cpu none``. The bench's flights write no telemetry log (``--no-log``), which
  the ``sitl demo`` command writes for its report: ``lockstep_logged_speed_factor`` (and
  ``lockstep_fast_logged_speed_factor_seed_gps``, on sensors with the kernels) is the flight
  with it;
- ``socket_floor_speed_factor``: right after each demo run, a bare UDP ping-pong between
  processes with the pair's datagram sizes and exchange rate (and the ground-station stream),
  on one CPU like the flight; ``floor_fraction`` = lockstep / floor, per run pair; and the
  unpinned pair of figures, ``socket_floor_unpinned_speed_factor`` and
  ``floor_fraction_unpinned``; ``socket_floor_pair_waits_speed_factor``, the same exchange
  waited for and sent as the pair does (``sendto``, ``recvfrom`` on unconnected sockets; the
  plant waits in an epoll, the autopilot in one blocking read while the pair steps), with
  ``floor_fraction_pair_waits`` and ``wait_style_cost_us`` (µs a step that way of waiting
  costs over the floor's one blocking ``recv`` on a connected socket);
  ``socket_floor_epoll_waits_speed_factor`` with the autopilot's epoll at every turn instead
  (as before its blocking read), ``autopilot_read_gain_us`` what the blocking read saves a
  step;
- ``inprocess_speed_factor``: the seed through ``sitl.runner.run_inprocess``;
  ``inprocess_fast_speed_factor`` (and ``_quad_x``): the same on the compiled loop
  (``fast=True``, ``sitl.fast_runner``);
- ``campaign_flights_per_min``, ``campaign_fast_flights_per_min``: the robustness campaign's
  flights per minute on a local pool of every usable CPU, reference and compiled;
- ``lockstep_fast_speed_factor``: ``sitl demo --fast`` (the same flight, compiled kernels);
- ``lockstep_busy_speed_factor``, ``lockstep_fast_busy_speed_factor``: ``sitl demo
  --busy-wait`` (and ``--fast``): plant and autopilot each on its own CPU, polling for each
  other instead of sleeping (``--cpu auto``'s two CPUs; on a machine of one CPU, not measured);
  ``socket_floor_busy_speed_factor`` the floor placed and polling so, ``floor_fraction_busy``
  = ``lockstep_busy_speed_factor`` / it; from the ``--fast --busy-wait`` flight's stamps
  (``--timing``, ``bench/step_phases.py``), ``lockstep_fast_busy_calm_speed_factor`` (as fast
  as the steps away from the 50 Hz telemetry and the ground station's answer to it) and
  ``lockstep_fast_busy_link_share`` (the share of the wall time above those: what the
  ground-station link costs the lockstep);
- ``lockstep_speed_factor_seed_gps``, ``inprocess_speed_factor_seed_gps``: the same two on
  ``seed_gps``, flown on its sensors and the onboard estimator; ``lockstep_fast_…`` and
  ``inprocess_fast_…_seed_gps`` with the kernels, ``lockstep_fast_busy_…_seed_gps`` with the
  kernels and ``--busy-wait``;
- ``realtime_*``: a seed pair at ``--speed 1`` with ``gcs lissajous`` streaming, both
  processes stamping every step (``--timing``): each loop's period p50/p99/max, missed
  deadlines, state-to-actuator latency;
- ``instances_speed_factor_N``: N pairs (onboard trajectory) side by side, aggregate.
- ``floor_fraction_ceiling``, ``lockstep_ceiling_speed_factor`` (``_fast_``, ``_seed_gps``):
  derived from the medians (``ceilings``): the most the pair on one CPU could reach if all it
  did beyond the in-process flight cost nothing and its exchange cost the socket floor's.
- ``host_python_ns``: ns per turn of a fixed pure-Python loop (none of this project's code), at
  the start and at the end of the run: how fast the host runs Python, to set figures from
  different machines side by side.

Progress goes to stderr; the table to stdout. Exit status 1 when a measurement failed (its
error is in the JSON's ``errors``), 0 otherwise (targets missed are reported, not an error).
"""

from __future__ import annotations

import argparse
import datetime
import json
import multiprocessing
import os
import platform
import socket
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from autopilot import timing  # noqa: E402
from autopilot.codec import Codec  # noqa: E402
from sitl.supervisor import busy_cpus  # noqa: E402

RECV_TIMEOUT_S = 5           # every blocking receive of the floor gives up after this
FLOOR_WALL_TIMEOUT_S = 60.0
PAIR_TIMEOUT_S = 120.0       # a pair that does not finish in this (beyond its own length) fails
TRAFFIC_TICKS = 1000         # one full period of every stream (HOME_POSITION at 0.5 Hz)
TELEMETRY_HZ = 50            # the autopilot's default fast-stream rate, and gcs lissajous' rate


def log(text: str) -> None:
    print(f"bench: {text}", file=sys.stderr, flush=True)


# --- the machine ----------------------------------------------------------------------------

def machine_info() -> dict:
    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = None
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT,
                                capture_output=True, text=True, timeout=5).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain"], cwd=ROOT,
                                    capture_output=True, text=True, timeout=5).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        commit, dirty = "unknown", None
    return {"cpu": model, "cores": os.cpu_count(), "usable_cores": usable,
            "python": platform.python_version(), "platform": platform.platform(),
            "loadavg_1min_at_start": load, "git_commit": commit, "git_dirty": dirty,
            "measured_at_utc": datetime.datetime.now(datetime.timezone.utc)
            .strftime("%Y-%m-%dT%H:%M:%SZ")}


def host_python_ns() -> float:
    """ns per turn of a fixed pure-Python loop (a float multiply-add, a dict store, a method
    call; none of this project's code), best of 5: how fast this host runs Python today, so
    figures from different machines (or one shared machine on different days) can be set side
    by side. Measured at the start and at the end of a run (the spread shows a host whose speed
    drifts while the bench runs)."""
    def turn(n: int) -> float:
        d: dict[int, float] = {}
        acc = 0.0
        append = [].append
        for i in range(n):
            acc = acc * 0.5 + i
            d[i & 15] = acc
            append(acc)
        return acc
    best = float("inf")
    for _ in range(5):
        t = time.perf_counter_ns()
        turn(200_000)
        best = min(best, (time.perf_counter_ns() - t) / 200_000)
    return best


def cpu_steal_s() -> float:
    """Seconds of CPU time the hypervisor took from this VM (all CPUs, /proc/stat), or NaN."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


# --- the pair's traffic, measured ---------------------------------------------------------

class _Capture:
    """Stands in for a UdpEndpoint: keeps what is sent."""

    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def send(self, data: bytes, peer) -> bool:
        self.sent.append(bytes(data))
        return True


def measure_traffic(scenario_name: str = "seed", ticks: int = TRAFFIC_TICKS) -> dict:
    """The datagrams of the pair, tick by tick, from the real plant and autopilot objects
    stepped in-process (sockets replaced by captures; one ground station on the ``gcs`` link,
    as ``sitl demo``'s ``gcs lissajous``). Returns lists of sizes per tick: ``state`` (the
    plant's ODOMETRY + HIL_SENSOR datagram), ``actuator`` (HIL_ACTUATOR_CONTROLS), ``telemetry``
    (the gcs link's datagram, 0 when none that tick), and ``target`` (one
    SET_POSITION_TARGET_LOCAL_NED, sent by the ground station at ``TELEMETRY_HZ``)."""
    from autopilot.process import AutopilotProcess
    from autopilot.trajectory import Lissajous
    from pymavlink.dialects.v20 import common as mavlink2
    from sitl_plant.process import PlantProcess
    from sitl_plant.scenario import load_scenario

    scenario = load_scenario(scenario_name)
    nowhere = ("127.0.0.1", 9)
    with tempfile.TemporaryDirectory(prefix="bench-traffic-") as tmp:
        plant = PlantProcess(scenario, "127.0.0.1", 0, 0.0, None)
        ap = AutopilotProcess(scenario.airframe, 0, nowhere, ("127.0.0.1", 0), None, ("127.0.0.1", 0),
                              None, TELEMETRY_HZ, False, False, Path(tmp), None)
        try:
            sim, gcs = _Capture(), _Capture()
            ap.sim = sim
            ap.links[0].endpoint = gcs
            ap.links[0].peers.append(nowhere)
            scale = plant.thrust_scale_N
            sizes = {"state": [], "actuator": [], "telemetry": []}
            for tick in range(ticks):
                plant.tick = tick
                datagram = plant.state_datagram()
                sizes["state"].append(len(datagram))
                n_sim, n_gcs = len(sim.sent), len(gcs.sent)
                ap.on_state(*Codec.decode_state_datagram(datagram))
                replies = sim.sent[n_sim:]
                if len(replies) != 1:
                    raise RuntimeError(f"tick {tick}: {len(replies)} actuator replies")
                sizes["actuator"].append(len(replies[0]))
                tele = gcs.sent[n_gcs:]
                sizes["telemetry"].append(sum(len(d) for d in tele) if tele else 0)
                controls = Codec.decode_actuators(plant.codec.parse(replies[0])[0])[1]
                rotors = tuple(c * scale for c in controls[:4])
                for _ in range(plant.substeps):
                    plant.plant.step(rotors)
        finally:
            plant.endpoint.close()
            for endpoint in [*(link.endpoint for link in ap.links[1:])]:
                endpoint.close()
    gcs_codec = Codec(255, 190)
    target = gcs_codec.encode_set_position_target_local_ned(
        0, 1, mavlink2.MAV_COMP_ID_AUTOPILOT1, Lissajous().setpoint(1.0))
    sizes["target"] = len(target)
    sizes["attitude_hz"] = scenario.controller.attitude_hz
    sizes["telemetry_every_ticks"] = scenario.controller.attitude_hz // TELEMETRY_HZ
    return sizes


# --- the socket floor ---------------------------------------------------------------------

def _udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    s.bind(("127.0.0.1", 0))
    return s


def _blocking(s: socket.socket, peer, cpu: int | None) -> None:
    """Connected and blocking (the fastest receive plain Python has), bounded by SO_RCVTIMEO
    so a lost peer ends in BlockingIOError after RECV_TIMEOUT_S instead of hanging; pinned to
    ``cpu`` unless None."""
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    s.connect(peer)
    s.setblocking(True)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("ll", RECV_TIMEOUT_S, 0))


def _busy_recv(sock: socket.socket):
    """``sock.recv`` that polls instead of blocking (``--busy-wait``'s way: a zero-timeout try,
    ``os.sched_yield`` between tries), giving up with BlockingIOError after RECV_TIMEOUT_S."""
    recv, dontwait, clock, relax = sock.recv, socket.MSG_DONTWAIT, time.monotonic, os.sched_yield

    def busy(size: int) -> bytes:
        deadline = None
        while True:
            try:
                return recv(size, dontwait)
            except BlockingIOError:
                if deadline is None:
                    deadline = clock() + RECV_TIMEOUT_S
                elif clock() > deadline:
                    raise
                relax()
    return busy


def _floor_plant(sock, peer, states, warmup, n, cpu, busy, conn) -> None:
    try:
        _blocking(sock, peer, cpu)
        send, recv, k = sock.send, _busy_recv(sock) if busy else sock.recv, len(states)
        for i in range(warmup):
            send(states[i % k])
            recv(65535)
        t0 = time.perf_counter_ns()
        for i in range(warmup, warmup + n):
            send(states[i % k])
            recv(65535)
        conn.send(("ok", time.perf_counter_ns() - t0))
    except BaseException as exc:  # noqa: BLE001 - reported to the parent
        conn.send(("error", repr(exc)))


def _floor_autopilot(sock, peer, gcs_sock, gcs_peer, actuators, telemetry, total, cpu, busy,
                     conn) -> None:
    try:
        _blocking(sock, peer, cpu)
        send, recv, k = sock.send, _busy_recv(sock) if busy else sock.recv, len(actuators)
        if gcs_sock is None:
            for i in range(total):
                recv(65535)
                send(actuators[i % k])
        else:
            _blocking(gcs_sock, gcs_peer, None)
            gsend, grecv, dontwait = gcs_sock.send, gcs_sock.recv, socket.MSG_DONTWAIT
            for i in range(total):
                recv(65535)
                send(actuators[i % k])
                tele = telemetry[i % k]
                if tele:
                    gsend(tele)
                    try:
                        while True:
                            grecv(65535, dontwait)  # the ground station's targets
                    except BlockingIOError:
                        pass
        conn.send(("ok", 0))
    except BaseException as exc:  # noqa: BLE001
        conn.send(("error", repr(exc)))


def _floor_gcs(sock, peer, target, n_telemetry, cpu, conn) -> None:
    try:
        _blocking(sock, peer, cpu)
        for _ in range(n_telemetry):
            sock.recv(65535)
            sock.send(target)
        conn.send(("ok", 0))
    except BaseException as exc:  # noqa: BLE001
        conn.send(("error", repr(exc)))


def _epoll_recv(socks, timeout_s: float):
    """The pair's way of waiting (``autopilot.udp.Readiness``, the plant's ``await_actuators``):
    an epoll registered once on ``socks``; returns ``wait()`` -> the set of readable file
    descriptors, BlockingIOError after ``timeout_s`` with none."""
    import select
    epoll = select.epoll()
    for s in socks:
        epoll.register(s.fileno(), select.EPOLLIN)
    poll = epoll.poll

    def wait():
        events = poll(timeout_s)
        if not events:
            raise BlockingIOError("socket floor: nothing within the timeout")
        return {fd for fd, _ in events}
    return wait


def _pair_plant(sock, peer, states, warmup, n, cpu, conn) -> None:
    """The plant's exchange as it waits in the flight: ``sendto``, epoll, ``recvfrom``."""
    try:
        if cpu is not None:
            os.sched_setaffinity(0, {cpu})
        send, recv, wait, k = sock.sendto, sock.recvfrom, _epoll_recv([sock], RECV_TIMEOUT_S), \
            len(states)
        for i in range(warmup):
            send(states[i % k], peer)
            wait()
            recv(65535)
        t0 = time.perf_counter_ns()
        for i in range(warmup, warmup + n):
            send(states[i % k], peer)
            wait()
            recv(65535)
        conn.send(("ok", time.perf_counter_ns() - t0))
    except BaseException as exc:  # noqa: BLE001 - reported to the parent
        conn.send(("error", repr(exc)))


def _pair_autopilot(sock, gcs_sock, api_sock, gcs_peer, actuators, telemetry, total, cpu,
                    style, conn) -> None:
    """The autopilot's turn as in the flight. ``style`` "epoll": one epoll over its simulator
    link and its two ground-station links, then ``recvfrom`` and ``sendto`` on each that is
    readable (the answer and the telemetry on the simulator's turn, the ground station's
    targets drained on its). "read": while the pair steps (``AutopilotProcess.run``), one
    blocking ``recvfrom`` of the simulator link a turn, the ground-station links looked at (an
    epoll that does not wait) every ``LINK_POLL_TURNS`` turns."""
    try:
        if cpu is not None:
            os.sched_setaffinity(0, {cpu})
        links = [s for s in (gcs_sock, api_sock) if s is not None]
        k = len(actuators)
        sim_fd = sock.fileno()
        gcs_fd = gcs_sock.fileno() if gcs_sock is not None else None
        recv, send = sock.recvfrom, sock.sendto

        def answer(done: int, addr) -> None:
            send(actuators[done % k], addr)
            tele = telemetry[done % k]
            if tele and gcs_sock is not None:
                gcs_sock.sendto(tele, gcs_peer)

        def drain_gcs() -> None:
            try:
                while True:
                    gcs_sock.recvfrom(65535)  # the ground station's targets
            except BlockingIOError:
                pass

        if style == "read":
            from autopilot.process import LINK_POLL_TURNS
            _blocking_read(sock)
            import select
            links_epoll = select.epoll()
            for s in links:
                links_epoll.register(s.fileno(), select.EPOLLIN)
            links_ready = links_epoll.poll
            for done in range(total):
                _, addr = recv(65535)
                answer(done, addr)
                if done % LINK_POLL_TURNS == LINK_POLL_TURNS - 1:
                    for fd, _ in links_ready(0.0):
                        if fd == gcs_fd:
                            drain_gcs()
        else:
            wait = _epoll_recv([sock] + links, RECV_TIMEOUT_S)
            done = 0
            while done < total:
                ready = wait()
                if sim_fd in ready:
                    _, addr = recv(65535)
                    answer(done, addr)
                    done += 1
                if gcs_fd in ready:
                    drain_gcs()
        conn.send(("ok", 0))
    except BaseException as exc:  # noqa: BLE001
        conn.send(("error", repr(exc)))


def _blocking_read(s: socket.socket) -> None:
    """Blocking, its receive bounded by SO_RCVTIMEO (RECV_TIMEOUT_S: BlockingIOError after it)."""
    s.setblocking(True)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("ll", RECV_TIMEOUT_S, 0))


def _forked(jobs, timeout_s: float, label: str) -> list:
    """Run each (target, args) of ``jobs`` in a forked process, called as ``target(*args,
    conn)``, where ``conn`` is the pipe on which it sends ("ok", value) or ("error", text).
    Returns the values in the jobs' order; raises when one failed or when they have not all
    answered within ``timeout_s``. Every process is joined (killed if it must be)."""
    ctx = multiprocessing.get_context("fork")
    conns, procs = [], []
    try:
        for target, args in jobs:
            parent, child = ctx.Pipe(duplex=False)
            proc = ctx.Process(target=target, args=(*args, child), daemon=True)
            proc.start()
            child.close()
            conns.append(parent)
            procs.append(proc)
        deadline = time.monotonic() + timeout_s
        values = []
        for conn in conns:
            if not conn.poll(max(0.0, deadline - time.monotonic())):
                raise TimeoutError(f"{label}: a process did not finish in time")
            status, value = conn.recv()
            if status != "ok":
                raise RuntimeError(f"{label}: {value}")
            values.append(value)
        return values
    finally:
        for proc in procs:
            proc.join(timeout=5.0)
            if proc.is_alive():
                proc.kill()
                proc.join(timeout=5.0)


def socket_floor(traffic: dict, round_trips: int, with_gcs: bool = True,
                 cpus: tuple[int | None, int | None, int | None] = (None, None, None),
                 warmup: int = 500, busy: bool = False, pair_waits: str | None = None) -> dict:
    """The bare ping-pong: a "plant" process sends a datagram of the state's size and blocks
    for one of the actuator message's size from an "autopilot" process, ``round_trips`` times
    (after ``warmup``); with ``with_gcs`` the autopilot also sends the telemetry datagrams of
    the measured schedule to a third, "ground station" process, which answers each with one
    target datagram, drained by the autopilot. No encoding, no decoding, no Python work
    beyond the socket calls. ``cpus``: the CPU of the plant, autopilot and ground-station
    process (None: wherever the scheduler puts it, as the pair runs). ``busy``: the plant and
    the autopilot poll for each other's datagram instead of blocking (``--busy-wait``'s floor;
    give them a CPU each). ``pair_waits``: the plant and the autopilot wait and send as the
    flight's do instead, on unconnected sockets with ``sendto`` and ``recvfrom``: the plant
    waits in an epoll; the autopilot, "read", as it does while the pair steps (one blocking
    read, its ground-station links looked at every ``LINK_POLL_TURNS`` turns) or, "epoll", in
    one epoll over its three endpoints at every turn (as before 2026-12-25, and as it still does
    when paced or holding). What their way of waiting costs beyond the fastest exchange plain
    Python has (one blocking ``recv`` on a connected socket). Returns round trips per wall
    second and the speed factor."""
    if pair_waits not in (None, "read", "epoll"):
        raise ValueError(f"socket_floor: pair_waits {pair_waits!r}: read, epoll or None")
    if pair_waits and busy:
        raise ValueError("socket_floor: pair_waits blocks; busy polls")
    k = len(traffic["state"])
    states = [b"s" * n for n in traffic["state"]]
    actuators = [b"a" * n for n in traffic["actuator"]]
    tele = [b"t" * n if n else b"" for n in traffic["telemetry"]]
    total = warmup + round_trips
    n_tele = sum(1 for i in range(total) if traffic["telemetry"][i % k])
    plant_sock, ap_sock = _udp(), _udp()
    gcs_sock = ap_gcs_sock = None
    if with_gcs:
        gcs_sock, ap_gcs_sock = _udp(), _udp()
    api_sock = _udp() if pair_waits else None  # the offboard-API link: registered, silent
    for s in (plant_sock, ap_sock, ap_gcs_sock, api_sock):
        if pair_waits and s is not None:
            s.setblocking(False)
    if pair_waits:
        jobs = [(_pair_autopilot, (ap_sock, ap_gcs_sock, api_sock,
                                   gcs_sock.getsockname() if with_gcs else None, actuators,
                                   tele, total, cpus[1], pair_waits))]
    else:
        jobs = [(_floor_autopilot, (ap_sock, plant_sock.getsockname(), ap_gcs_sock,
                                    gcs_sock.getsockname() if with_gcs else None, actuators,
                                    tele, total, cpus[1], busy))]
    if with_gcs:
        jobs.append((_floor_gcs, (gcs_sock, ap_gcs_sock.getsockname(), b"g" * traffic["target"],
                                  n_tele, cpus[2])))
    if pair_waits:
        jobs.append((_pair_plant, (plant_sock, ap_sock.getsockname(), states, warmup,
                                   round_trips, cpus[0])))
    else:
        jobs.append((_floor_plant, (plant_sock, ap_sock.getsockname(), states, warmup,
                                    round_trips, cpus[0], busy)))
    try:
        wall_ns = _forked(jobs, FLOOR_WALL_TIMEOUT_S, "socket floor")[-1]
    finally:
        for s in (plant_sock, ap_sock, gcs_sock, ap_gcs_sock, api_sock):
            if s is not None:
                s.close()
    rate = round_trips / (wall_ns / 1e9)
    return {"round_trips_per_s": rate, "speed_factor": rate / traffic["attitude_hz"]}


def alternated_floors(traffic: dict, round_trips: int, cpus, styles, parts: int = 3) -> list:
    """``socket_floor`` with ``pair_waits`` of each of ``styles``, each flown in ``parts``
    slices of ``round_trips / parts`` alternated with the others' (so a host that changes
    speed within seconds weighs on all alike); per style, the slice at its median speed."""
    trips = max(1, round_trips // parts)
    runs: dict[str, list] = {style: [] for style in styles}
    for _ in range(parts):
        for style in styles:
            runs[style].append(socket_floor(traffic, trips, with_gcs=True, cpus=cpus,
                                            pair_waits=style))
    return [sorted(runs[style], key=lambda r: r["speed_factor"])[parts // 2]
            for style in styles]


# --- the bare pair: the same computation over bare sockets -------------------------------

BARE_STATE = struct.Struct("<13d")   # position, velocity, attitude (x, y, z, w), body rate
BARE_ROTORS = struct.Struct("<4d")   # rotor thrusts, N


def _bare_plant(sock, peer, ticks, cpu, barrier, conn) -> None:
    """The plant's side of the bare pair: the seed's physics, the state as 13 doubles."""
    try:
        from sitl_plant.plant import make_plant
        from sitl_plant.scenario import load_scenario
        _blocking(sock, peer, cpu)
        scenario = load_scenario("seed")
        plant = make_plant(scenario)
        substeps = scenario.physics_steps_per_attitude_step
        send, recv, pack, unpack = sock.send, sock.recv, BARE_STATE.pack, BARE_ROTORS.unpack
        barrier.wait(FLOOR_WALL_TIMEOUT_S)
        t0 = time.monotonic_ns()
        for _ in range(ticks):
            st = plant.state
            send(pack(*st.position_m, *st.velocity_m_s, *st.attitude, *st.body_rate_rad_s))
            rotors = unpack(recv(64))
            for _ in range(substeps):
                plant.step(rotors)
        conn.send(("ok", (t0, time.monotonic_ns(), plant.state.position_m,
                          plant.state.attitude)))
    except BaseException as exc:  # noqa: BLE001 - reported to the parent
        conn.send(("error", repr(exc)))


def _bare_controller(sock, peer, ticks, cpu, conn) -> None:
    """The controller's side: the seed's cascade on the received state, the rotor thrusts
    back as 4 doubles; the seed's trajectory as the setpoint."""
    try:
        from autopilot.control.cascade import Cascade
        from autopilot.control.types import VehicleState
        from sitl_plant.scenario import load_scenario
        _blocking(sock, peer, cpu)
        scenario = load_scenario("seed")
        cascade = Cascade(scenario.controller)
        trajectory = scenario.trajectory()
        hz, divider = scenario.controller.attitude_hz, cascade.position_divider
        send, recv, pack, unpack = sock.send, sock.recv, BARE_ROTORS.pack, BARE_STATE.unpack
        setpoint = None
        for tick in range(ticks):
            v = unpack(recv(256))
            state = VehicleState(v[0:3], v[3:6], v[6:10], v[10:13])
            if tick == 0:
                cascade.reset(state)
            if tick % divider == 0:
                setpoint = trajectory.setpoint(tick / hz)
            send(pack(*cascade.step(tick, state, setpoint).rotor_thrust_N))
        conn.send(("ok", None))
    except BaseException as exc:  # noqa: BLE001
        conn.send(("error", repr(exc)))


def bare_pairs(n: int, duration_s: float, cpus: list[int | None]) -> dict:
    """``n`` bare pairs side by side, pair i on CPU ``cpus[i % len(cpus)]`` (both processes),
    each flying ``duration_s`` of the seed: the in-process flight's physics and cascade split
    over two forked processes that exchange the state and the rotor thrusts as packed doubles
    over connected loopback UDP, once per attitude step; no MAVLink, no commander, no ground
    station, no logging. All start together (a barrier). Returns ``speed_factor``, the
    aggregate: simulated seconds of all pairs over the wall time from the first start to the
    last end; and ``final``, each pair's (position, attitude) at its end (the in-process
    flight's, bit for bit: ``tests/test_bench.py``)."""
    from sitl_plant.scenario import load_scenario
    hz = load_scenario("seed").controller.attitude_hz
    ticks = round(duration_s * hz)
    barrier = multiprocessing.get_context("fork").Barrier(n)
    jobs, socks = [], []
    for i in range(n):
        cpu = cpus[i % len(cpus)]
        plant_sock, ctl_sock = _udp(), _udp()
        socks += [plant_sock, ctl_sock]
        jobs.append((_bare_controller, (ctl_sock, plant_sock.getsockname(), ticks, cpu)))
        jobs.append((_bare_plant, (plant_sock, ctl_sock.getsockname(), ticks, cpu, barrier)))
    try:
        spans = _forked(jobs, FLOOR_WALL_TIMEOUT_S + n * duration_s, "bare pairs")[1::2]
    finally:
        for sock in socks:
            sock.close()
    wall_s = (max(span[1] for span in spans) - min(span[0] for span in spans)) / 1e9
    return {"speed_factor": n * ticks / hz / wall_s, "final": [span[2:] for span in spans]}


# --- lockstep, in-process -----------------------------------------------------------------

class _Tail:
    """Keeps the children's last output lines (to explain a failed run) instead of echoing."""

    def __init__(self, keep: int = 20) -> None:
        self.lines: list[str] = []
        self.keep = keep

    def write(self, line: str) -> None:
        self.lines = (self.lines + [line.rstrip("\n")])[-self.keep:]

    def flush(self) -> None:
        pass


def lockstep_run(cpu, scenario: str = "seed", fast: bool = False,
                 busy_wait: bool = False, phases: bool = False, logged: bool = False) -> dict:
    """`sitl demo`'s flight of ``scenario``; ``cpu``: its processes pinned there (``sitl demo``'s
    default ``--cpu auto``), or None (unpinned, ``--cpu none``); ``fast``: ``sitl demo --fast``
    (the plant's physics and the autopilot's cascade and predict compiled); ``busy_wait``:
    ``sitl demo --busy-wait``, ``cpu`` then (the plant's CPU, the autopilot's) or None. Its
    figures: ``speed_factor`` (from the first target on) and ``held_start_s`` (t = 0 held while
    gcs lissajous starts); with ``phases``, both processes stamp every step (``--timing``) and
    ``calm_speed_factor`` is the speed if every step took as long as those away from the fast
    telemetry's burst and the ground station's answer (``autopilot.timing.calm_step_us``),
    ``link_share`` the share of the wall time above that (what the ground-station link costs
    the lockstep). ``logged``: the autopilot writes its telemetry log, as the ``sitl demo``
    command does for its report (the other flights of the bench run with ``--no-log``)."""
    from sitl.demo import run_demo
    from sitl_plant.scenario import load_scenario
    tail = _Tail()
    with tempfile.TemporaryDirectory(prefix="bench-phases-") as tmp:
        try:
            # as `sitl demo` runs it: gcs lissajous off the pair's CPU when another is idle
            metrics, _ = run_demo(scenario, echo=tail, cpu=cpu, fast=fast, busy_wait=busy_wait,
                                  gcs_cpu="auto" if cpu is not None else None,
                                  timing_dir=Path(tmp) if phases else None,
                                  log_path=Path(tmp) / "flight.tlog" if logged else None)
        except Exception as exc:
            raise RuntimeError(f"{exc}; last output: " + " | ".join(tail.lines)) from exc
        if phases:
            p = timing.lockstep_phases(timing.load(str(Path(tmp) / "plant.npz")),
                                       timing.load(str(Path(tmp) / "autopilot.npz")))
            attitude_hz = load_scenario(scenario).controller.attitude_hz
            calm_us = timing.calm_step_us(p, attitude_hz // TELEMETRY_HZ)
            metrics["calm_speed_factor"] = 1e6 / attitude_hz / calm_us
            metrics["link_share"] = 1.0 - calm_us / float(p["step"].mean())
    return metrics


def lockstep_speed_factor(cpu, scenario: str = "seed", fast: bool = False,
                          busy_wait: bool = False, logged: bool = False) -> float:
    """``lockstep_run``'s speed factor."""
    return float(lockstep_run(cpu, scenario, fast, busy_wait, logged=logged)["speed_factor"])


def inprocess_speed_factor(name: str = "seed", fast: bool = False) -> float:
    """Simulated s per wall s of ``run_inprocess`` on ``name``; ``fast``: the compiled loop
    (its compilation, or the loading of its cached machine code, is not in the wall time)."""
    from sitl.runner import run_inprocess
    from sitl_plant.scenario import load_scenario
    scenario = load_scenario(name)
    result = run_inprocess(scenario, fast=fast)
    return scenario.duration_s / result.wall_time_s


def campaign_throughput(flights: int, fast: bool | str) -> dict:
    """The robustness campaign (quad_x on drawn vehicles, 20 s flights) on a local pool of every
    usable CPU: flights per minute of wall time, from the pool's start to the last row (worker
    start-up, scenario loading, metrics and the results files included)."""
    from sitl.campaign import load_spec, run_campaign
    spec = load_spec("robustness")
    spec["flights"] = flights
    spec["fast"] = fast
    with tempfile.TemporaryDirectory(prefix="bench-campaign-") as tmp:
        done = run_campaign(spec, Path(tmp) / "out", progress=False)
    rows = done["rows"]
    bad = [r for r in rows if r["status"] != "ok"]
    if bad or len(rows) != flights:
        raise RuntimeError(f"campaign: {len(rows)} rows of {flights}, {len(bad)} failed: "
                           f"{bad[0]['error'] if bad else ''}")
    compiled = sum(bool(r.get("compiled")) for r in rows)
    return {"flights_per_min": 60.0 * flights / done["wall_time_s"], "compiled": compiled,
            "wall_s": done["wall_time_s"]}


# --- real time ------------------------------------------------------------------------------

def realtime_run(duration_s: float, keep_dir: Path | None = None) -> dict:
    """A seed pair at --speed 1 with ``gcs lissajous`` streaming (as ``sitl demo`` wires it,
    without --hold-for-target), both processes stamping every step."""
    from sitl.supervisor import Child, Pair, pick_cpu, python_module

    with tempfile.TemporaryDirectory(prefix="bench-rt-") as tmp:
        plant_npz, ap_npz = Path(tmp) / "plant.npz", Path(tmp) / "autopilot.npz"
        tail = _Tail()
        pair = Pair("seed", speed=1.0, plant_port=0, gcs_port=0, gcs_remote="none",
                    duration_s=duration_s, plant_extra=["--timing", str(plant_npz)],
                    autopilot_extra=["--timing", str(ap_npz), "--no-log"], echo=tail,
                    cpu=pick_cpu("auto"))  # as `sitl --speed 1` runs it
        gcs = None
        try:
            host, port = pair.gcs_address
            gcs = Child("gcs", python_module(
                "gcs_tools", "lissajous", "--master", f"udpout:{host}:{port}", "--t0", "0",
                "--duration", repr(duration_s), "--rate", repr(float(TELEMETRY_HZ))), False)
            status = pair.plant.wait(timeout_s=duration_s + PAIR_TIMEOUT_S)
            if status != 0:
                raise RuntimeError(f"sitl-plant exited with status {status}; last output: "
                                   + " | ".join(tail.lines))
        finally:
            if gcs is not None:
                gcs.stop()
            pair.stop()  # SIGTERM: the autopilot writes its stamps on the way out
        plant = timing.load(str(plant_npz))
        ap = timing.load(str(ap_npz))
        if keep_dir is not None:
            keep_dir.mkdir(parents=True, exist_ok=True)
            stamp = time.strftime("%H%M%S")
            for src in (plant_npz, ap_npz):
                (keep_dir / f"realtime_{stamp}_{src.name}").write_bytes(src.read_bytes())
    return realtime_figures(plant, ap)


def pacing_baseline(duration_s: float, hz: int = 500) -> dict:
    """What the machine allows a paced Python loop: the plant's pacing (sleep until
    ``start + k / hz``) with no work and no sockets, in this process. Its misses (same
    definition as ``realtime_missed_deadlines``) are the machine's and its load's, not the
    pair's."""
    from sitl_plant.process import MAX_LAG_S
    n = round(duration_s * hz)
    stamps = np.zeros(n, dtype=np.int64)
    dues = np.zeros(n, dtype=np.int64)
    start = pace = time.monotonic()
    for k in range(n):
        due = pace + k / hz
        delay = due - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        elif -delay > MAX_LAG_S:  # the plant's policy: take up the schedule anew
            pace -= delay
        stamps[k] = time.monotonic_ns()
        dues[k] = round(due * 1e9)
    rec = {"tick": np.arange(n), "state_sent_ns": stamps, "speed": 1.0, "attitude_hz": hz,
           "start_ns": round(start * 1e9), "due_ns": dues}
    missed, steps = timing.missed_deadlines(rec)
    stats = timing.period_stats_ms(stamps)
    return {"pacing_baseline_period_p99_ms": stats["p99"],
            "pacing_baseline_period_max_ms": stats["max"],
            "pacing_baseline_missed_deadlines_fraction": missed / steps}


def realtime_figures(plant: dict, ap: dict) -> dict:
    hz = float(plant["attitude_hz"])
    out = {}
    for name, stamps in (("plant", plant["state_sent_ns"]),
                         ("attitude", ap["actuator_sent_ns"]),
                         ("position", timing.position_stamps(ap))):
        stats = timing.period_stats_ms(stamps)
        for key in ("p50", "p99", "max"):
            out[f"realtime_{name}_period_{key}_ms"] = stats[key]
    missed, steps = timing.missed_deadlines(plant)
    out["realtime_missed_deadlines"] = missed
    out["realtime_missed_deadlines_fraction"] = missed / steps if steps else float("nan")
    out["realtime_steps"] = steps
    if "due_ns" in plant and float(plant["speed"]) > 0:  # pauses taken up anew (--max-lag)
        due = np.asarray(plant["due_ns"], dtype=np.int64)
        period_ns = 1e9 / (hz * float(plant["speed"]))
        jumps = np.diff(due) - period_ns
        out["realtime_resyncs"] = int(np.count_nonzero(jumps > 0.5 * period_ns))
        out["realtime_lag_s"] = float(jumps[jumps > 0.5 * period_ns].sum() / 1e9)
    lat = timing.latency_stats_ms(plant["state_sent_ns"], plant["actuator_received_ns"])
    out["state_to_actuator_latency_p50_ms"] = lat["p50"]
    out["state_to_actuator_latency_p99_ms"] = lat["p99"]
    out["state_to_actuator_latency_max_ms"] = lat["max"]
    # where the latency goes: the autopilot's step (state read -> actuator sent) and the
    # transit plant -> autopilot (the plant's send stamp -> the autopilot's read stamp)
    step = timing.latency_stats_ms(ap["state_received_ns"], ap["actuator_sent_ns"])
    out["realtime_autopilot_step_p50_ms"] = step["p50"]
    out["realtime_autopilot_step_p99_ms"] = step["p99"]
    _, ip, ia = np.intersect1d(plant["tick"], ap["tick"], return_indices=True)
    transit = timing.latency_stats_ms(plant["state_sent_ns"][ip], ap["state_received_ns"][ia])
    out["realtime_state_transit_p50_ms"] = transit["p50"]
    out["realtime_state_transit_p99_ms"] = transit["p99"]
    speed = float(plant["speed"])
    out["realtime_nominal_period_ms"] = 1000.0 / (hz * speed) if speed > 0 else float("nan")
    return out


# --- instances side by side -----------------------------------------------------------------

def instances_run(n: int, duration_s: float, cpus: list[int] | None = None) -> dict:
    """N seed pairs (onboard trajectory, lockstep, full speed) side by side. ``batch``: the sum
    of their simulated seconds over the wall time from the first plant's start to the last
    plant's end; ``steady``: the steps of all plants inside the window where all N run, per
    wall second of that window, in simulated seconds. The pairs are started concurrently (one
    thread each), so their clocks start within the spread of their start-up times rather than
    one start-up after another. ``cpus``: pair i pinned to ``cpus[i % len(cpus)]`` (None: as
    ``sitl --instance i`` pins it)."""
    from sitl.supervisor import Pair, pick_cpu

    with tempfile.TemporaryDirectory(prefix="bench-inst-") as tmp:
        paths = [Path(tmp) / f"plant{i}.npz" for i in range(n)]
        outcome: list = [None] * n
        timeout_s = duration_s + PAIR_TIMEOUT_S

        def fly(i: int) -> None:
            # the whole life of a pair in one thread: its children get PR_SET_PDEATHSIG from
            # the thread that starts them, so that thread must outlive them
            tail = _Tail()
            try:
                pair = Pair("seed", plant_port=0, gcs_port=0, gcs_remote="none",
                            duration_s=duration_s, echo=tail,
                            plant_extra=["--timing", str(paths[i])],
                            autopilot_extra=["--onboard-trajectory", "--no-log"],
                            cpu=(pick_cpu("auto", i) if cpus is None  # as `sitl --instance i`
                                 else cpus[i % len(cpus)]))
                try:
                    outcome[i] = pair.plant.wait(timeout_s=timeout_s)
                finally:
                    pair.stop()
                if outcome[i] != 0:
                    outcome[i] = RuntimeError(f"sitl-plant exited with status {outcome[i]}; "
                                              "last output: " + " | ".join(tail.lines))
            except BaseException as exc:  # noqa: BLE001 - reported below
                outcome[i] = exc

        threads = [threading.Thread(target=fly, args=(i,), daemon=True) for i in range(n)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=timeout_s + 30.0)
        for i, result in enumerate(outcome):
            if result != 0:
                raise RuntimeError(f"pair {i + 1} of {n}: "
                                   f"{'no result' if result is None else repr(result)}")
        runs = [timing.load(str(p)) for p in paths]
    hz = float(runs[0]["attitude_hz"])
    starts = [int(r["start_ns"]) for r in runs]
    ends = [int(r["state_sent_ns"][-1]) for r in runs]
    sim_s = sum(int(r["tick"][-1]) / hz for r in runs)
    batch = sim_s / ((max(ends) - min(starts)) / 1e9)
    lo, hi = max(starts), min(ends)
    steady = float("nan")
    if hi > lo:
        steps = sum(int(np.count_nonzero((r["state_sent_ns"] >= lo) & (r["state_sent_ns"] < hi)))
                    for r in runs)
        steady = steps / hz / ((hi - lo) / 1e9)
    return {"batch": batch, "steady": steady}


# --- the table ------------------------------------------------------------------------------

def ceilings(fig: dict) -> dict:
    """``floor_fraction_ceiling`` (and ``_unpinned``): the floor fraction the pair would reach
    if everything it does beyond the in-process flight's physics and cascade (MAVLink, the
    commander, the ground-station server, the process loops, the logging) cost nothing and
    each exchange cost what the bare socket floor's does: a step then takes 1 / (500 x
    inprocess) + 1 / (500 x floor) of wall time, so the fraction is inprocess / (floor +
    inprocess). ``lockstep_ceiling_speed_factor`` (``_fast_``, ``_seed_gps``): that step's
    speed factor, 1 / (1 / inprocess + 1 / floor), from ``inprocess_speed_factor`` (``_fast_``,
    ``_seed_gps``): the most the pair could fly that scenario at, on that path, on one CPU.
    Upper bounds, from the medians; empty when a section did not run."""
    out = {}
    inproc = fig.get("inprocess_speed_factor")
    for suffix in ("", "_unpinned"):
        floor = fig.get(f"socket_floor{suffix}_speed_factor")
        if inproc and floor:
            out[f"floor_fraction_ceiling{suffix}"] = inproc / (floor + inproc)
    # the same bound as a speed factor, for each in-process flight the pair's are measured
    # beside: what `sitl demo` (one CPU) could reach with a link that cost only the floor's
    floor = fig.get("socket_floor_speed_factor")
    for path in ("", "_fast"):
        for world in ("", "_seed_gps"):
            inproc = fig.get(f"inprocess{path}_speed_factor{world}")
            if inproc and floor:
                out[f"lockstep{path}_ceiling_speed_factor{world}"] = 1.0 / (1.0 / inproc
                                                                             + 1.0 / floor)
    return out


def _target_checks(fig: dict) -> list[tuple[str, str, bool | None]]:
    """(figure, target text, pass) for issue 5's targets."""
    def get(name):
        v = fig.get(name)
        return None if v is None or (isinstance(v, float) and np.isnan(v)) else v

    checks = []

    def check(name, text, predicate):
        v = get(name)
        checks.append((name, text, None if v is None else bool(predicate(v))))

    check("lockstep_speed_factor", ">= 30", lambda v: v >= 30)
    check("floor_fraction", ">= 0.4", lambda v: v >= 0.4)
    check("inprocess_speed_factor", ">= 50", lambda v: v >= 50)
    check("inprocess_fast_speed_factor", ">= 500", lambda v: v >= 500)
    check("lockstep_speed_factor_seed_gps", ">= 20", lambda v: v >= 20)
    check("lockstep_fast_speed_factor", ">= 30", lambda v: v >= 30)
    check("lockstep_fast_speed_factor_seed_gps", ">= 20", lambda v: v >= 20)
    check("lockstep_logged_speed_factor", ">= 30", lambda v: v >= 30)
    check("lockstep_fast_logged_speed_factor_seed_gps", ">= 20", lambda v: v >= 20)
    check("lockstep_busy_speed_factor", ">= 30", lambda v: v >= 30)
    check("lockstep_fast_busy_speed_factor", ">= 30", lambda v: v >= 30)
    check("lockstep_fast_busy_speed_factor_seed_gps", ">= 20", lambda v: v >= 20)
    nominal = fig.get("realtime_nominal_period_ms")
    for loop, period in (("plant", nominal), ("attitude", nominal),
                         ("position", None if nominal is None else 5 * nominal)):
        if period is not None:
            check(f"realtime_{loop}_period_p99_ms", f"within 10% of {period:g}",
                  lambda v, p=period: abs(v - p) <= 0.1 * p)
    check("realtime_missed_deadlines_fraction", "< 0.001", lambda v: v < 0.001)
    check("state_to_actuator_latency_p99_ms", "< 1", lambda v: v < 1.0)
    one = get("instances_speed_factor_1")
    two = get("instances_speed_factor_2")
    if one is not None:
        check("instances_speed_factor_2", f">= 1.6 x 1 pair ({1.6 * one:.3g})",
              lambda v: v >= 1.6 * one)
    if two is not None:
        check("instances_speed_factor_4", f">= 2 pairs ({two:.3g})", lambda v: v >= two)
    return checks


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, int):
        return str(v)
    if np.isnan(v):
        return "nan"
    return f"{v:.4g}"


def saved_table(path: str) -> str:
    """The table of a run's ``--json`` file, with ``ceilings`` and the targets' checks computed
    from its medians (a run made before a derived figure existed gets it too), then its
    machine line."""
    doc = json.loads(Path(path).read_text())
    machine = doc.get("machine", {})
    fig = {k: v for k, v in doc.items()
           if isinstance(v, (int, float)) and not isinstance(v, bool)}
    fig.update(ceilings(fig))
    return (table(fig, _target_checks(fig)) + f"\n\n{machine.get('cpu', '?')}, "
            f"{machine.get('cores', '?')} cores, Python {machine.get('python', '?')}; "
            f"{machine.get('measured_at_utc', '?')}, commit {machine.get('git_commit', '?')}")


def table(fig: dict, checks) -> str:
    targets = {name: (text, ok) for name, text, ok in checks}
    rows = ["| figure | median | min | max | target | result |", "|---|---|---|---|---|---|"]
    for name in fig:
        if name.endswith(("_min", "_max")) and name[:-4] in fig:
            continue
        text, ok = targets.get(name, ("", None))
        result = "" if not text else ("pass" if ok else "FAIL")
        rows.append(f"| `{name}` | {_fmt(fig[name])} | {_fmt(fig.get(name + '_min'))} | "
                    f"{_fmt(fig.get(name + '_max'))} | {text} | {result} |")
    return "\n".join(rows)


def summarize(samples: dict[str, list]) -> dict:
    """name -> [values] to name (median), name_min, name_max."""
    out = {}
    for name, values in samples.items():
        values = [v for v in values if v is not None and not
                  (isinstance(v, float) and np.isnan(v))]
        if not values:
            continue
        med = statistics.median(values)
        if all(isinstance(v, int) for v in values) and float(med).is_integer():
            med = int(med)
        out[name] = med
        out[name + "_min"] = min(values)
        out[name + "_max"] = max(values)
    return out


# --- main -----------------------------------------------------------------------------------

def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true",
                   help="fewer repeats and shorter runs (under a minute)")
    p.add_argument("--json", metavar="PATH", help="write the figures here")
    p.add_argument("--only", metavar="SECTIONS",
                   default="lockstep,inprocess,campaign,estimator,realtime,instances",
                   help="comma-separated subset of lockstep,inprocess,campaign,estimator,"
                        "realtime,instances")
    p.add_argument("--keep-timing", metavar="DIR",
                   help="keep the real-time runs' --timing stamps (.npz) in DIR")
    p.add_argument("--table", metavar="JSON",
                   help="measure nothing: print the table of an earlier run's --json file, "
                        "its derived figures (ceilings) and targets computed anew")
    args = p.parse_args(argv)
    if args.table:
        print(saved_table(args.table))
        return 0
    sections = set(args.only.split(","))
    quick = args.quick
    repeats = {"lockstep": 2 if quick else 5, "inprocess": 3 if quick else 5,
               "campaign": 1 if quick else 2,
               "estimator": 1 if quick else 3,
               "realtime": 1 if quick else 2, "instances": 1 if quick else 3}
    realtime_s = 10.0 if quick else 30.0
    instances_s = 10.0 if quick else 30.0
    counts = (1, 2, 4)
    wall0 = time.monotonic()
    machine = machine_info()
    log(f"{machine['cpu']}, {machine['cores']} cores, Python {machine['python']}; "
        f"{'quick' if quick else 'full'} run")
    samples: dict[str, list] = {}
    errors: list[str] = []

    def add(name, value):
        samples.setdefault(name, []).append(value)

    def guarded(label, fn):
        try:
            fn()
        except Exception as exc:  # noqa: BLE001 - one failed section must not lose the rest
            errors.append(f"{label}: {exc!r}")
            log(f"{label} FAILED: {exc!r}")
            traceback.print_exc(file=sys.stderr)

    add("host_python_ns", host_python_ns())
    log(f"host: {samples['host_python_ns'][0]:.1f} ns per turn of the fixed Python loop")
    traffic = measure_traffic("seed")
    tele = [n for n in traffic["telemetry"] if n]
    log(f"datagrams: state {sorted(set(traffic['state']))} B, actuator "
        f"{sorted(set(traffic['actuator']))} B, telemetry {len(tele)} per {TRAFFIC_TICKS} ticks "
        f"({min(tele)}-{max(tele)} B), target {traffic['target']} B; "
        f"{traffic['attitude_hz']} exchanges per simulated s")
    floor_trips = 10 * traffic["attitude_hz"] * (2 if quick else 4)
    usable = sorted(os.sched_getaffinity(0))
    cpu0, cpu1 = usable[0], (usable[1] if len(usable) > 1 else None)
    busy_pair = None if cpu1 is None else busy_cpus("auto")  # --busy-wait: a CPU each

    if "lockstep" in sections:
        def lockstep():
            for i in range(repeats["lockstep"]):
                try:
                    run = lockstep_run(cpu0)                    # `sitl demo` (--cpu auto)
                    lock = float(run["speed_factor"])
                    fast = lockstep_speed_factor(cpu0, fast=True)  # `sitl demo --fast`
                    logged = lockstep_speed_factor(cpu0, logged=True)  # with its tlog
                    loose = lockstep_speed_factor(None)        # `sitl demo --cpu none`
                    busy = busy_fast = None
                    if busy_pair is not None:                  # `sitl demo --busy-wait`
                        busy = lockstep_speed_factor(busy_pair, busy_wait=True)
                        busy_run = lockstep_run(busy_pair, fast=True, busy_wait=True,
                                                phases=True)
                        busy_fast = float(busy_run["speed_factor"])
                except RuntimeError as exc:  # one failed flight: note it, fly the next
                    errors.append(f"lockstep {i + 1}: {exc}")
                    log(f"lockstep {i + 1}/{repeats['lockstep']} FAILED: {exc}")
                    continue
                # the floor with the same placement as the flight: all on one CPU
                floor = socket_floor(traffic, floor_trips, with_gcs=True, cpus=(cpu0,) * 3)
                # and the same exchange waited for as the pair waits; and as it waited before
                # the autopilot's blocking read (an epoll at every turn on both sides)
                waits, epolls = alternated_floors(traffic, floor_trips, (cpu0,) * 3,
                                                  ("read", "epoll"))
                add("lockstep_speed_factor", lock)
                add("lockstep_fast_speed_factor", fast)
                add("lockstep_logged_speed_factor", logged)
                if busy is not None:
                    add("lockstep_busy_speed_factor", busy)
                    add("lockstep_fast_busy_speed_factor", busy_fast)
                    add("lockstep_fast_busy_calm_speed_factor", busy_run["calm_speed_factor"])
                    add("lockstep_fast_busy_link_share", busy_run["link_share"])
                    busy_floor = socket_floor(traffic, floor_trips, with_gcs=True,
                                              cpus=(*busy_pair, None), busy=True)
                    add("socket_floor_busy_speed_factor", busy_floor["speed_factor"])
                    add("floor_fraction_busy", busy / busy_floor["speed_factor"])
                add("lockstep_held_start_s", float(run["held_start_s"]))
                add("socket_floor_speed_factor", floor["speed_factor"])
                add("socket_floor_round_trips_per_s", floor["round_trips_per_s"])
                add("floor_fraction", lock / floor["speed_factor"])
                add("socket_floor_pair_waits_speed_factor", waits["speed_factor"])
                add("floor_fraction_pair_waits", lock / waits["speed_factor"])
                wait_cost_us = 1e6 / waits["round_trips_per_s"] - 1e6 / floor["round_trips_per_s"]
                add("wait_style_cost_us", wait_cost_us)
                add("socket_floor_epoll_waits_speed_factor", epolls["speed_factor"])
                read_gain_us = (1e6 / epolls["round_trips_per_s"]
                                - 1e6 / waits["round_trips_per_s"])
                add("autopilot_read_gain_us", read_gain_us)
                # unpinned, as the scheduler places them: flight and floor
                free = socket_floor(traffic, floor_trips, with_gcs=True)
                add("lockstep_unpinned_speed_factor", loose)
                add("socket_floor_unpinned_speed_factor", free["speed_factor"])
                add("floor_fraction_unpinned", loose / free["speed_factor"])
                # diagnostics: without the ground station; plant and autopilot on
                # different CPUs
                bare = socket_floor(traffic, floor_trips, with_gcs=False)["speed_factor"]
                add("socket_floor_pingpong_only_speed_factor", bare)
                one = floor
                line = ""
                if cpu1 is not None:
                    cross = socket_floor(traffic, floor_trips, with_gcs=False,
                                         cpus=(cpu0, cpu1, None))["speed_factor"]
                    add("socket_floor_cross_cpu_pingpong_speed_factor", cross)
                    line = f", plant and autopilot on different CPUs {cross:.1f}x"
                if busy is not None:
                    line += (f"; --busy-wait on two CPUs {busy:.3f}x, {busy_fast:.3f}x with "
                             f"--fast, its socket floor "
                             f"{busy_floor['speed_factor']:.1f}x")
                log(f"lockstep {i + 1}/{repeats['lockstep']}: {lock:.3f}x on one CPU, "
                    f"{logged:.3f}x with its telemetry log, {fast:.3f}x with --fast (t = 0 "
                    f"held {run['held_start_s']:.3f} s before the first target), "
                    f"{loose:.3f}x unpinned; socket floor {one['speed_factor']:.1f}x on one "
                    f"CPU ({floor['round_trips_per_s']:.0f} round trips/s), "
                    f"{waits['speed_factor']:.1f}x waited for as the pair waits "
                    f"({wait_cost_us:.1f} µs a step more; {epolls['speed_factor']:.1f}x with an "
                    f"epoll at every turn of the autopilot, {read_gain_us:.1f} µs more), "
                    f"{free['speed_factor']:.1f}x unpinned, without the ground station "
                    f"{bare:.1f}x{line}")
        guarded("lockstep", lockstep)

    if "inprocess" in sections:
        def inprocess():
            for i in range(repeats["inprocess"]):
                v = inprocess_speed_factor()
                add("inprocess_speed_factor", v)
                fast = inprocess_speed_factor(fast=True)
                add("inprocess_fast_speed_factor", fast)
                fast_x = inprocess_speed_factor("quad_x", fast=True)
                add("inprocess_fast_speed_factor_quad_x", fast_x)
                log(f"in-process {i + 1}/{repeats['inprocess']}: {v:.2f}x; compiled "
                    f"{fast:.1f}x (quad_x {fast_x:.1f}x)")
        guarded("inprocess", inprocess)

    if "campaign" in sections:
        def campaign():
            flights = 8 if quick else 40       # the reference: ~0.4 s a flight
            fast_flights = 10 * flights         # compiled: ~15 ms a flight, start-up weighs more
            for i in range(repeats["campaign"]):
                ref = campaign_throughput(flights, False)
                fast = campaign_throughput(fast_flights, "auto")
                add("campaign_flights_per_min", ref["flights_per_min"])
                add("campaign_fast_flights_per_min", fast["flights_per_min"])
                log(f"campaign {i + 1}/{repeats['campaign']}: robustness (20 s flights) on "
                    f"{len(usable)} CPUs: {ref['flights_per_min']:.0f} flights/min on the "
                    f"reference ({flights} flights), {fast['flights_per_min']:.0f} compiled "
                    f"({fast['compiled']} of {fast_flights} flights compiled)")
        guarded("campaign", campaign)

    if "estimator" in sections:
        def estimator():  # flying on sensors and the onboard estimator (README, "Flying on sensors")
            for i in range(repeats["estimator"]):
                lock = lockstep_speed_factor(cpu0, "seed_gps")
                lock_fast = lockstep_speed_factor(cpu0, "seed_gps", fast=True)
                lock_fast_logged = lockstep_speed_factor(cpu0, "seed_gps", fast=True,
                                                         logged=True)
                inproc = inprocess_speed_factor("seed_gps")
                inproc_fast = inprocess_speed_factor("seed_gps", fast=True)
                add("lockstep_speed_factor_seed_gps", lock)
                add("lockstep_fast_speed_factor_seed_gps", lock_fast)
                add("lockstep_fast_logged_speed_factor_seed_gps", lock_fast_logged)
                busy = ""
                if busy_pair is not None:
                    lock_busy = lockstep_speed_factor(busy_pair, "seed_gps", fast=True,
                                                      busy_wait=True)
                    add("lockstep_fast_busy_speed_factor_seed_gps", lock_busy)
                    busy = f", {lock_busy:.3f}x with --fast --busy-wait"
                add("inprocess_speed_factor_seed_gps", inproc)
                add("inprocess_fast_speed_factor_seed_gps", inproc_fast)
                log(f"estimator {i + 1}/{repeats['estimator']}: seed_gps over UDP {lock:.3f}x "
                    f"({lock_fast:.3f}x with --fast, {lock_fast_logged:.3f}x with its telemetry "
                    f"log{busy}), in-process {inproc:.2f}x "
                    f"({inproc_fast:.2f}x with its kernels)")
        guarded("estimator", estimator)

    if "realtime" in sections:
        def realtime():
            for i in range(repeats["realtime"]):
                log(f"real time {i + 1}/{repeats['realtime']}: {realtime_s:g} s at --speed 1 "
                    f"with gcs lissajous")
                base = pacing_baseline(5.0 if quick else 10.0)
                for k, v in base.items():
                    add(k, v)
                add("realtime_loadavg_1min_before", os.getloadavg()[0])
                steal = cpu_steal_s()
                figs = realtime_run(realtime_s, Path(args.keep_timing) if args.keep_timing
                                    else None)
                add("realtime_cpu_steal_s", cpu_steal_s() - steal)
                for k, v in figs.items():
                    add(k, v)
                log(f"  plant p99 {figs['realtime_plant_period_p99_ms']:.3f} ms, attitude p99 "
                    f"{figs['realtime_attitude_period_p99_ms']:.3f} ms, missed "
                    f"{figs['realtime_missed_deadlines']}/{figs['realtime_steps']}, latency p99 "
                    f"{figs['state_to_actuator_latency_p99_ms']:.3f} ms (a bare paced loop just "
                    f"before: missed {base['pacing_baseline_missed_deadlines_fraction']:.2%}, "
                    f"longest period {base['pacing_baseline_period_max_ms']:.1f} ms)")
        guarded("realtime", realtime)

    if "instances" in sections:
        def instances():
            for i in range(repeats["instances"]):
                for n in counts:
                    r = instances_run(n, instances_s)
                    add(f"instances_speed_factor_{n}", r["batch"])
                    add(f"instances_steady_speed_factor_{n}", r["steady"])
                    bare = bare_pairs(n, instances_s, usable)["speed_factor"]
                    add(f"instances_bare_speed_factor_{n}", bare)
                    log(f"instances {i + 1}/{repeats['instances']}: {n} pair(s) x "
                        f"{instances_s:g} s: {r['batch']:.2f}x aggregate ({r['steady']:.2f}x "
                        f"while all run); {n} bare pair(s): {bare:.2f}x")
                # what sharing a CPU costs: two pairs on the first CPU against one there
                shared = instances_run(2, instances_s, cpus=[cpu0])["batch"]
                bare = bare_pairs(2, instances_s, [cpu0])["speed_factor"]
                add("instances_one_cpu_speed_factor_2", shared)
                add("instances_bare_one_cpu_speed_factor_2", bare)
                log(f"instances {i + 1}/{repeats['instances']}: 2 pairs on one CPU: "
                    f"{shared:.2f}x aggregate; 2 bare pairs on one CPU: {bare:.2f}x")
        guarded("instances", instances)

    add("host_python_ns", host_python_ns())  # and at the end: did the host's speed drift?
    fig = summarize(samples)
    fig.update(ceilings(fig))
    checks = _target_checks(fig)
    print(table(fig, checks))
    print(f"\n{machine['cpu']}, {machine['cores']} cores, Python {machine['python']}, "
          f"{machine['platform']}; {machine['measured_at_utc']}, commit {machine['git_commit']}"
          f"{' (modified)' if machine['git_dirty'] else ''}; "
          f"{time.monotonic() - wall0:.0f} s")
    for e in errors:
        print(f"error: {e}")
    if args.json:
        doc = dict(fig)
        doc["machine"] = machine
        doc["repeats"] = {"lockstep_and_floor": repeats["lockstep"],
                          "inprocess": repeats["inprocess"], "campaign": repeats["campaign"],
                          "realtime": repeats["realtime"],
                          "instances": repeats["instances"]}
        doc["settings"] = {"quick": quick, "realtime_duration_s": realtime_s,
                           "instances_duration_s": instances_s,
                           "floor_round_trips": floor_trips,
                           "datagram_bytes": {"state": sorted(set(traffic["state"])),
                                              "actuator": sorted(set(traffic["actuator"])),
                                              "telemetry": sorted(set(tele)),
                                              "telemetry_per_1000_ticks": len(tele),
                                              "target": traffic["target"]},
                           "attitude_hz": traffic["attitude_hz"]}
        doc["targets"] = {name: {"target": text, "pass": ok} for name, text, ok in checks}
        doc["errors"] = errors
        doc["bench_wall_s"] = time.monotonic() - wall0
        Path(args.json).write_text(json.dumps(doc, indent=2) + "\n")
        log(f"wrote {args.json}")
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
