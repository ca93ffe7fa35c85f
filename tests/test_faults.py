"""Faults: a lossy relay on either link, loss of every ground station (PX4's data-link-loss
failsafe), loss of the plant link, an autopilot restarted under a running plant, and the flight
log after a SIGKILL. Real processes over loopback UDP, each test well under 30 s of wall time.

The lossy relay (``sitl.relay``) sits between two processes: the autopilot's ``--sim``
or a ground station's ``udpout:`` points at it, and it forwards to the real port.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from autopilot.codec import Codec
from autopilot.commander import Commander
from autopilot.control.types import VehicleState
from autopilot.params import Parameters, build_table
from autopilot.process import PLANT_LINK_TIMEOUT_S
from autopilot.tlog import DEFAULT_FLUSH_PERIOD_S
from autopilot.px4_modes import FlightMode
from autopilot.trajectory import Lissajous
from autopilot.udp import UdpEndpoint, wait_readable
from gcs_tools.commands import END_CLOCK_WAIT_S
from sitl.demo import merge_samples
from gcs_tools.metrics import compute_metrics
from sitl.relay import Faults, LossyRelay
from sitl_plant.scenario import load_scenario
from sitl.supervisor import Child, Pair, python_module

WAIT_S = 30.0
LOOP_WAIT_S = 0.2  # the autopilot's loop waits at most this long for a datagram
SEED = load_scenario("seed")
HOVER_N = SEED.controller.mass_kg * SEED.controller.gravity_m_s2


# --- the relay itself ------------------------------------------------------------------------

def _through_relay(forward: Faults, back: Faults, seed: int, n: int = 400):
    """Send ``n`` numbered datagrams through a relay thread and echo each back from the target;
    returns (what the target got, what came back to the client, the relay's counters)."""
    target = UdpEndpoint()
    client = UdpEndpoint()
    relay = LossyRelay(target.address, forward, back, seed).start()
    got_target, got_client = [], []

    def drain(until_s):
        while time.monotonic() < until_s:
            ready = wait_readable([target, client], max(0.0, until_s - time.monotonic()))
            if target in ready:
                while (d := target.recv()) is not None:
                    got_target.append(int(d[0]))
                    target.send(d[0], relay.address)  # the target answers the relay
            if client in ready:
                while (d := client.recv()) is not None:
                    got_client.append(int(d[0]))
    try:
        for i in range(n):
            client.send(str(i).encode(), relay.address)
            drain(time.monotonic() + 0.001)
        drain(time.monotonic() + 0.5)
    finally:
        relay.stop()
        target.close()
        client.close()
    return got_target, got_client, relay.counters()


def test_relay_is_deterministic_given_a_seed_and_counts_what_it_did():
    faults = Faults(loss=0.3, duplicate=0.1, reorder=0.1)
    a = _through_relay(faults, Faults(loss=0.1), seed=1)
    b = _through_relay(faults, Faults(loss=0.1), seed=1)
    c = _through_relay(faults, Faults(loss=0.1), seed=2)
    assert a == b
    assert a[0] != c[0]
    got, back, counters = a
    fwd = counters["forward"]
    assert fwd["received"] == 400
    assert fwd["dropped"] == pytest.approx(0.3 * 400, abs=40)
    assert fwd["duplicated"] > 0 and fwd["reordered"] > 0
    assert fwd["forwarded"] == len(got) == 400 - fwd["dropped"] + fwd["duplicated"]
    assert len(got) > len(set(got))                       # duplicates arrived
    assert any(x > y for x, y in zip(got, got[1:]))       # and some out of order
    assert counters["back"]["received"] == len(got)
    assert len(back) == len(got) - counters["back"]["dropped"]


def test_relay_delay_and_jitter_per_direction():
    got, back, counters = _through_relay(Faults(delay_s=0.002, jitter_s=0.002), Faults(),
                                         seed=3, n=100)
    assert sorted(got) == list(range(100)) and back == got
    assert counters["forward"]["delayed"] == 100 and counters["back"]["delayed"] == 0


def test_relay_cli_prints_its_port_and_counters():
    relay = Child("relay", python_module("sitl.relay", "--listen", "0", "--to",
                                         "127.0.0.1:9", "--loss", "0.3", "--seed", "1"),
                  echo=False)
    try:
        m = relay.wait_for_line(r"listening on udp 127\.0\.0\.1:(\d+) -> 127\.0\.0\.1:9")
        assert int(m.group(1)) > 0
    finally:
        assert relay.stop() == 0
    line = next(x for x in relay.output if x.startswith("relay: stopped: "))
    counters = json.loads(line.split("relay: stopped: ", 1)[1])
    assert set(counters) == {"forward", "back"}


# --- the plant link through the relay --------------------------------------------------------

def _start_relay(to, *args: str) -> tuple[Child, str]:
    relay = Child("relay", python_module("sitl.relay", "--to", f"{to[0]}:{to[1]}",
                                         *args), echo=False)
    m = relay.wait_for_line(r"listening on udp (\S+):(\d+)")
    return relay, f"{m.group(1)}:{m.group(2)}"


def _relay_counters(relay: Child) -> dict:
    relay.stop()
    line = next(x for x in relay.output if x.startswith("relay: stopped: "))
    return json.loads(line.split("relay: stopped: ", 1)[1])


def _autopilot(sim: str, data_dir, *extra: str) -> Child:
    return Child("autopilot", python_module(
        "autopilot", "--scenario", "seed", "--sim", sim, "--gcs-port", "0", "--api-port", "0",
        "--gcs-remote", "none", "--api-remote", "none", "--data-dir", str(data_dir), *extra),
        echo=False)


FLIGHT_GUARD_S = 240.0
"""A plant-link flight that has not ended by then hangs. The lossy flights pay a resend timer
(1-1.5 ms) several thousand times, and a slow host's timers fire late: 45 s under the suite on the
2-vCPU AMD EPYC VM of 2026-12-21, 71 s alone later that day, the code of 2da70c9 as well."""


def fly_plant_link(tmp_path, name, relay_args=None, resend_s=0.05, duration_s=20.0):
    """The seed's onboard trajectory at full speed, the plant link through a relay with
    ``relay_args`` (None: direct). Returns (plant samples, plant summary, relay counters)."""
    samples, summary = tmp_path / f"{name}.npz", tmp_path / f"{name}.json"
    plant = Child("sitl-plant", python_module(
        "sitl_plant", "--scenario", "seed", "--port", "0", "--speed", "0", "--duration",
        repr(duration_s), "--resend", repr(resend_s), "--samples", str(samples), "--summary",
        str(summary)), echo=False)
    relay = autopilot = None
    counters = None
    try:
        m = plant.wait_for_line(r"flight controller on udp (\S+):(\d+)")
        sim = f"{m.group(1)}:{m.group(2)}"
        if relay_args is not None:
            relay, sim = _start_relay((m.group(1), int(m.group(2))), *relay_args)
        autopilot = _autopilot(sim, tmp_path / f"{name}-data", "--no-log",
                               "--onboard-trajectory")
        assert plant.wait(timeout_s=FLIGHT_GUARD_S) == 0
    finally:
        for child in (autopilot, plant):
            if child is not None:
                child.stop()
        if relay is not None:
            counters = _relay_counters(relay)
    return np.load(samples), json.loads(summary.read_text()), counters


@pytest.fixture(scope="module")
def lossless_flight(tmp_path_factory):
    return fly_plant_link(tmp_path_factory.mktemp("lossless"), "lossless")


PLANT_LINK_FAULTS = {
    # 30 % loss each way; every lost state or actuator message costs one resend (1 ms here, to
    # keep the test short)
    "loss30": (["--loss", "0.3", "--seed", "1"], 0.001),
    # 10 % loss, 10 % duplication, 10 % reordering both ways and 1 ms more on the way back
    "mixed": (["--loss", "0.1", "--duplicate", "0.1", "--reorder", "0.1", "--delay-ms-back", "1",
               "--seed", "2"], 0.0015),
}


@pytest.fixture(scope="module")
def lossy_flights(tmp_path_factory):
    """The PLANT_LINK_FAULTS flights, flown at the same time, each by its own plant, relay and
    autopilot: a lossy flight spends most of its wall time waiting (its resend timer, the
    relay's delay), little of it computing, so two side by side take the time of the longer
    one. Each flight is lockstep: its samples do not depend on what runs beside it."""
    with ThreadPoolExecutor(max_workers=len(PLANT_LINK_FAULTS)) as pool:
        futures = {name: pool.submit(fly_plant_link, tmp_path_factory.mktemp(name), name,
                                     relay_args, resend_s)
                   for name, (relay_args, resend_s) in PLANT_LINK_FAULTS.items()}
        return {name: future.result() for name, future in futures.items()}


def _same_flight(a, b) -> bool:
    return set(a.files) == set(b.files) and all(np.array_equal(a[k], b[k]) for k in a.files)


@pytest.mark.timeout(FLIGHT_GUARD_S + 60)  # the lossy flights come first
def test_thirty_percent_loss_on_the_plant_link_is_invisible_to_the_flight(lossless_flight,
                                                                          lossy_flights):
    """Every lost state or actuator message costs one resend (1 ms here, to keep the test
    short), answered from the autopilot's cache: the same flight, bit for bit."""
    ref, ref_summary, _ = lossless_flight
    samples, summary, counters = lossy_flights["loss30"]
    print(f"30 % loss: plant {summary}, relay {counters}")
    assert ref_summary["lost_datagrams"] == 0
    assert summary["sim_time_s"] == pytest.approx(20.0)
    dropped = counters["forward"]["dropped"] + counters["back"]["dropped"]
    assert dropped > 5000
    # one resend per drop, give or take a resend that came before a slow reply
    assert summary["lost_datagrams"] == pytest.approx(dropped, rel=0.05)
    assert _same_flight(samples, ref)


@pytest.mark.timeout(FLIGHT_GUARD_S + 60)  # the lossy flights come first
def test_loss_duplication_reordering_and_delay_on_the_plant_link(lossless_flight, lossy_flights):
    """10 % loss, 10 % duplication, 10 % reordering both ways and 1 ms more on the way back."""
    ref, _, _ = lossless_flight
    samples, summary, counters = lossy_flights["mixed"]
    print(f"mixed faults: plant {summary}, relay {counters}")
    assert summary["sim_time_s"] == pytest.approx(20.0)
    assert summary["lost_datagrams"] > 0 and summary["duplicate_datagrams"] > 0
    assert counters["back"]["delayed"] > 0 and counters["forward"]["reordered"] > 0
    assert _same_flight(samples, ref)


# --- the ground-station link through the relay -----------------------------------------------

GCS_LINK_FAULTS = {
    "lossless": (0.0, []),
    "loss10": (0.1, []),
    "loss30": (0.3, []),
    "mixed": (0.1, ["--duplicate", "0.1", "--reorder", "0.1", "--delay-ms", "5",
                    "--jitter-ms", "2"]),
}


@pytest.mark.parametrize("case", list(GCS_LINK_FAULTS))
def test_lissajous_stream_through_a_lossy_ground_station_link(tmp_path, case):
    """`gcs lissajous` (50 Hz targets) through a relay losing ``loss`` each way (and, "mixed",
    duplicating and reordering 10 % and delaying every datagram 5 ± 2 ms); the clock is held
    for the stream as in `sitl demo`. A lost target is bridged by the next one, a duplicated
    or late one changes nothing."""
    loss, extra = GCS_LINK_FAULTS[case]
    plant_npz, ap_npz = tmp_path / "plant.npz", tmp_path / "ap.npz"
    # The autopilot holds t = 0 until the first target (--hold-for-target), however long `gcs`
    # takes to start: its HEARTBEATs keep the plant's link meanwhile (tests/test_plant_link.py)
    pair = Pair("seed", plant_port=0, gcs_port=0, gcs_remote="none", duration_s=20.0,
                plant_extra=["--samples", str(plant_npz)],
                autopilot_extra=["--hold-for-target", "--samples", str(ap_npz), "--no-log"],
                echo=False)
    relay = gcs = None
    try:
        relay, address = _start_relay(pair.gcs_address, "--loss", str(loss), *extra,
                                      "--seed", "5")
        gcs = Child("gcs", python_module("gcs_tools", "lissajous", "--master",
                                         f"udpout:{address}", "--t0", "0", "--duration", "20"),
                    echo=False)
        started = time.monotonic()
        assert pair.plant.wait(timeout_s=60) == 0
        flown_s = time.monotonic() - started
        assert pair.autopilot.alive()
        # `gcs lissajous` ends when it sees the vehicle's clock reach the end, or, when the
        # datagram that shows it was lost (the plant has stopped: no later one comes, only
        # heartbeats), END_CLOCK_WAIT_S after the clock stood still: done either way
        plant_done = time.monotonic()
        assert gcs.wait(timeout_s=END_CLOCK_WAIT_S + 5.0) == 0
        gcs_after_s = time.monotonic() - plant_done
    finally:
        if gcs is not None:
            gcs.stop()
        pair.stop()
        counters = _relay_counters(relay) if relay is not None else None
    assert counters["forward"]["dropped"] >= 0.5 * loss * counters["forward"]["received"]
    metrics = compute_metrics(merge_samples(plant_npz, ap_npz, Lissajous()), wall_time_s=1.0,
                              transport="udp", scenario="seed")
    if extra:
        assert counters["forward"]["duplicated"] > 0 and counters["forward"]["reordered"] > 0
        assert counters["back"]["delayed"] > 0
    print(f"{case}: {metrics['max_pos_err_after_3s_m'] * 1000:.4f} mm after 3 s, "
          f"relay {counters}; "
          f"flight {flown_s:.1f} s of wall time; gcs done {gcs_after_s:.2f} s after the plant")
    assert metrics["sim_time_s"] == pytest.approx(20.0, abs=0.01)
    assert metrics["max_pos_err_after_3s_m"] <= 1.0e-3  # the seed's claim holds


# --- loss of every ground station: the data-link-loss failsafe -------------------------------

def _commander(action: int, timeout_s: float = 5.0, mode=FlightMode.OFFBOARD) -> Commander:
    params = Parameters(build_table(SEED.controller, 1))
    assert params.set("NAV_DLL_ACT", action).ok
    assert params.set("COM_DL_LOSS_T", timeout_s).ok
    return Commander(params, HOVER_N, mode=mode, armed=True,
                     onboard_trajectory=SEED.trajectory())


def _hover(z=-1.0):
    return VehicleState(position_m=(0.0, 0.0, z))


def _run(cmd: Commander, t0: float, t1: float, dt: float = 0.002):
    t = t0
    while t < t1:
        cmd.update(t, _hover(), HOVER_N)
        t += dt
    return t


@pytest.mark.parametrize("action, mode", [(1, FlightMode.LOITER), (3, FlightMode.LAND)])
def test_data_link_loss_takes_its_action_after_the_timeout_and_announces_regain(action, mode):
    cmd = _commander(action)
    _run(cmd, 0.0, 1.0)
    assert cmd.mode is FlightMode.OFFBOARD and not cmd.data_link_lost  # none heard: none lost
    cmd.on_gcs_message(1.0)
    _run(cmd, 1.0, 5.99)
    assert cmd.mode is FlightMode.OFFBOARD and not cmd.data_link_lost
    cmd.events.clear()
    _run(cmd, 5.99, 6.1)
    assert cmd.data_link_lost and cmd.mode is mode
    assert any("Connection to ground station lost" in text for _, text in cmd.events)
    cmd.events.clear()
    _run(cmd, 6.1, 8.0)
    assert cmd.events == []  # announced once
    cmd.on_gcs_message(8.0)
    assert cmd.events == [(mavlink2.MAV_SEVERITY_INFO, "Data link regained")]
    _run(cmd, 8.0, 9.0)
    assert cmd.mode is mode  # the mode stays until the operator changes it


def test_data_link_loss_disabled_only_announces_and_disarmed_never_trips():
    cmd = _commander(0)
    cmd.on_gcs_message(0.0)
    _run(cmd, 0.0, 6.0)
    assert cmd.data_link_lost and cmd.mode is FlightMode.OFFBOARD
    assert [t for _, t in cmd.events] == ["Connection to ground station lost"]
    idle = _commander(1, mode=FlightMode.POSCTL)
    idle.armed = False
    idle.on_gcs_message(0.0)
    _run(idle, 0.0, 6.0)
    assert not idle.data_link_lost and idle.mode is FlightMode.POSCTL


def test_data_link_loss_while_landing_keeps_landing():
    cmd = _commander(1)
    cmd.on_gcs_message(0.0)
    _run(cmd, 0.0, 1.0)
    cmd.land()
    _run(cmd, 1.0, 6.0)
    assert cmd.data_link_lost and cmd.mode is FlightMode.LAND


def test_nav_dll_act_refuses_the_actions_it_does_not_fly():
    params = Parameters(build_table(SEED.controller, 1))
    for value in (2, 4, 5, 6):
        assert not params.set("NAV_DLL_ACT", value).ok
    assert params.get("NAV_DLL_ACT") == 0 and params.get("COM_DL_LOSS_T") == 10.0
    assert not params.set("COM_DL_LOSS_T", 1.0).ok  # PX4's minimum is 5 s


def _write_params(data_dir, **values) -> None:
    params = Parameters(build_table(SEED.controller, 1), data_dir / "params.json")
    for name, value in values.items():
        assert params.set(name, value).ok
    params.save()


class Listener:
    """A ground station that only listens (after one HEARTBEAT to be learned as a peer)."""

    def __init__(self, address) -> None:
        self.endpoint = UdpEndpoint()
        self.codec = Codec(255, 190)
        self.address = address
        self.texts: list[tuple[float, str]] = []
        self.time_ms: list[tuple[float, int]] = []
        self.modes: list[int] = []
        self.health: list[tuple[float, int]] = []  # SYS_STATUS onboard_control_sensors_health
        self.endpoint.send(self.codec.encode_heartbeat(type=mavlink2.MAV_TYPE_GCS), address)

    def pump(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            if not wait_readable([self.endpoint], 0.05):
                continue
            while (got := self.endpoint.recv()) is not None:
                for msg in self.codec.parse(got[0]):
                    kind = msg.get_msgId()
                    now = time.monotonic()
                    if kind == mavlink2.MAVLINK_MSG_ID_STATUSTEXT:
                        self.texts.append((now, msg.text))
                    elif kind == mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                        self.time_ms.append((now, msg.time_boot_ms))
                    elif kind == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
                        self.modes.append(msg.custom_mode)
                    elif kind == mavlink2.MAVLINK_MSG_ID_SYS_STATUS:
                        self.health.append((now, msg.onboard_control_sensors_health))

    def pump_until(self, done, timeout_s: float = WAIT_S, what: str = "the condition") -> None:
        """Listen until ``done()`` holds; fail after ``timeout_s`` of wall time."""
        deadline = time.monotonic() + timeout_s
        while not done():
            assert time.monotonic() < deadline, f"no {what} within {timeout_s:g} s"
            self.pump(0.05)

    def sim_ms(self) -> int:
        """The vehicle's clock: the latest LOCAL_POSITION_NED's time_boot_ms (-1: none yet)."""
        return self.time_ms[-1][1] if self.time_ms else -1

    def text_after(self, pattern: str, since: float) -> float | None:
        return next((t for t, text in self.texts if t >= since and re.search(pattern, text)),
                    None)


def test_killed_ground_station_trips_the_data_link_loss_failsafe(tmp_path):
    """A `gcs watch` (1 Hz heartbeats) is the only ground station; killed, the vehicle holds
    COM_DL_LOSS_T (5 s of simulation time) later; a new one is announced as the link back."""
    data = tmp_path / "data"
    data.mkdir()
    _write_params(data, COM_DL_LOSS_T=5.0, NAV_DLL_ACT=1)
    pair = Pair("seed", speed=2, plant_port=0, gcs_port=0, gcs_remote="none",
                autopilot_extra=["--onboard-trajectory", "--no-log"], data_dir=str(data),
                echo=False)
    watch = None
    try:
        host, port = pair.gcs_address
        watch = Child("gcs", python_module("gcs_tools", "watch", "--master",
                                           f"udpout:{host}:{port}"), echo=False)
        watch.wait_for_line(r"OFFBOARD", WAIT_S)
        watch.proc.kill()
        watch.wait()
        m = pair.autopilot.wait_for_line(
            r"t = ([\d.]+) s: Connection to ground station lost: Mode AUTO.LOITER", WAIT_S)
        lost_at = float(m.group(1))
        listener = Listener(pair.gcs_address)  # a station comes back
        pair.autopilot.wait_for_line(r"Data link regained", WAIT_S)
        listener.pump(1.0)
        loiter = FlightMode.LOITER.custom_mode
        assert listener.modes and all(mode == loiter for mode in listener.modes)
        assert pair.autopilot.alive() and pair.plant.alive()
    finally:
        if watch is not None:
            watch.stop()
        pair.stop()
    assert lost_at > 5.0


# --- loss of the plant link ------------------------------------------------------------------

DETECT_MIN_S = PLANT_LINK_TIMEOUT_S - 0.05
"""The autopilot reports the plant lost PLANT_LINK_TIMEOUT_S after the last state it got, which
can have come a step (2 ms) before the stop: measured 1.06-1.10 s after SIGSTOP alone,
1.06-1.24 s beside three CPU hogs on 2 cores."""
DETECT_MAX_S = PLANT_LINK_TIMEOUT_S + LOOP_WAIT_S + 0.8
"""... and its loop looks at least every LOOP_WAIT_S (0.2 s): 1.2 s, plus 0.8 s for a loaded host
to wake it and the listener (the old bound, 1.5 s, left 0.26 s above the worst measured)."""


def test_plant_stopped_for_two_seconds_is_reported_and_the_flight_resumes(tmp_path):
    """SIGSTOP the plant until the autopilot has reported the loss (STATUSTEXT, SYS_STATUS
    unhealthy) and 2 s have passed, then SIGCONT: reported within DETECT_MIN_S..DETECT_MAX_S,
    the simulated clock frozen meanwhile, and the flight resumes."""
    pair = Pair("seed", speed=1, plant_port=0, gcs_port=0, gcs_remote="none",
                autopilot_extra=["--onboard-trajectory", "--no-log"], echo=False)
    try:
        pair.plant.wait_for_line(r"flight controller at", WAIT_S)
        listener = Listener(pair.gcs_address)
        listener.pump_until(lambda: listener.sim_ms() >= 500, what="telemetry")
        stopped = time.monotonic()
        os.kill(pair.plant.proc.pid, signal.SIGSTOP)
        try:
            at_stop_ms = listener.sim_ms()
            listener.pump_until(lambda: listener.text_after(r"Simulator link lost", stopped)
                                is not None and any(h == 0 for t, h in listener.health
                                                    if t > stopped)
                                and time.monotonic() >= stopped + 2.0,
                                what="report of the lost plant")
            frozen_ms = listener.sim_ms()
        finally:
            os.kill(pair.plant.proc.pid, signal.SIGCONT)
        resumed = time.monotonic()
        listener.pump_until(lambda: listener.text_after(r"Simulator link regained", resumed)
                            is not None and listener.sim_ms() >= frozen_ms + 1000,
                            what="regained link and a second of flight")
        listener.pump_until(lambda: listener.health[-1][0] > resumed
                            and listener.health[-1][1] != 0, what="healthy SYS_STATUS")
        pair.autopilot.wait_for_line(r"plant link lost", WAIT_S)
        pair.autopilot.wait_for_line(r"plant link back", WAIT_S)
        lost = listener.text_after(r"Simulator link lost", stopped)
        back = listener.text_after(r"Simulator link regained", resumed)
        detect_s = lost - stopped
        print(f"plant link loss reported {detect_s:.3f} s after SIGSTOP, regained "
              f"{back - resumed:.3f} s after SIGCONT; clock {at_stop_ms} ms at the stop, "
              f"{frozen_ms} ms after {resumed - stopped:.2f} s stopped")
        assert DETECT_MIN_S <= detect_s <= DETECT_MAX_S
        # no physics while the plant is stopped: the clock moved only by what was in flight
        # (a few 50 Hz telemetry periods), where 2 s at --speed 1 would be 2000 ms
        assert frozen_ms - at_stop_ms <= 100
        assert pair.autopilot.alive() and pair.plant.alive()
    finally:
        pair.stop()


def test_autopilot_restarted_under_a_running_plant_takes_up_the_flight(tmp_path):
    """Killed mid-flight, a new autopilot greets the plant within its link timeout; the plant
    adopts it and the lockstep goes on from the step it was waiting on."""
    samples = tmp_path / "plant.npz"
    plant = Child("sitl-plant", python_module(
        "sitl_plant", "--scenario", "seed", "--port", "0", "--speed", "2", "--duration", "8",
        "--samples", str(samples)), echo=False)
    first = second = None
    try:
        m = plant.wait_for_line(r"flight controller on udp (\S+):(\d+)")
        sim = f"{m.group(1)}:{m.group(2)}"
        first = _autopilot(sim, tmp_path / "a", "--no-log", "--onboard-trajectory")
        m = first.wait_for_line(r"ground-station link udp (\S+):(\d+)")
        listener = Listener((m.group(1), int(m.group(2))))
        plant.wait_for_line(r"flight controller at", WAIT_S)
        listener.pump_until(lambda: listener.sim_ms() >= 1700, what="1.7 s of flight")
        listener.endpoint.close()
        first.proc.kill()
        first.wait()
        second = _autopilot(sim, tmp_path / "b", "--no-log", "--onboard-trajectory")
        m = plant.wait_for_line(r"flight controller now at .* at t = ([\d.]+) s", WAIT_S)
        restart_t = float(m.group(1))
        assert plant.wait(timeout_s=WAIT_S) == 0
        assert second.alive()
    finally:
        for child in (second, first, plant):
            if child is not None:
                child.stop()
    s = np.load(samples)
    assert s["time_usec"][-1] == 8_000_000
    trajectory = SEED.trajectory()
    t = s["time_usec"] / 1e6
    err = np.array([math.dist(p, trajectory.setpoint(float(x)).position_m)
                    for x, p in zip(t, s["position_m"])])
    after = err[t > restart_t]
    print(f"autopilot restarted at t = {restart_t:.3f} s; tracking error after it: max "
          f"{after.max() * 1000:.3f} mm, at the end {after[-1] * 1000:.3f} mm")
    assert after.max() < 0.05 and after[-1] < 1e-3


# --- the flight log after SIGKILL ------------------------------------------------------------

LOG_LOSS_MAX_MS = round(DEFAULT_FLUSH_PERIOD_S * 1000) + 60
"""What a SIGKILL may take from the log, in simulation time at --speed 1: what was written
since the last flush, at most DEFAULT_FLUSH_PERIOD_S (0.5 s, the README's figure) of the
autopilot's running, plus a telemetry period (20 ms) and the plant's catch-up (MAX_LAG_S, 4 ms),
rounded up. Simulation time, because a stalled autopilot writes nothing while it is stalled:
the wall-clock gap to the kill would count a loaded host's stall as lost telemetry."""


def test_flight_log_survives_sigkill_up_to_its_last_flush(tmp_path):
    """Killed mid-flight, the autopilot's .tlog opens with pymavlink and holds the flight up to
    its last flush: its last LOCAL_POSITION_NED is at most LOG_LOSS_MAX_MS of simulated time
    before the last one the autopilot sent (seen by a ground station listening meanwhile)."""
    log = tmp_path / "flight.tlog"
    pair = Pair("seed", speed=1, plant_port=0, gcs_port=0, gcs_remote="none",
                autopilot_extra=["--onboard-trajectory", "--log", str(log)], echo=False)
    try:
        pair.plant.wait_for_line(r"flight controller at", WAIT_S)
        listener = Listener(pair.gcs_address)
        # mid-flight, after several flushes: 2.7 s of flight
        listener.pump_until(lambda: listener.sim_ms() >= 2700, what="2.7 s of flight")
        killed = time.time()
        pair.autopilot.proc.kill()
        pair.autopilot.wait()
        listener.pump(0.3)  # what was sent before the kill and is still on its way
        sent_ms = listener.sim_ms()
    finally:
        pair.stop()
    from pymavlink import mavutil
    reader = mavutil.mavlink_connection(str(log))
    last = last_position = None
    kinds = set()
    while (msg := reader.recv_match(blocking=False)) is not None:
        last = msg
        kinds.add(msg.get_type())
        if msg.get_type() == "LOCAL_POSITION_NED":
            last_position = msg
    assert last is not None and "LOCAL_POSITION_NED" in kinds
    lost_ms = sent_ms - last_position.time_boot_ms
    print(f"last logged message {killed - last._timestamp:.3f} s of wall time before the kill;"
          f" the log ends {lost_ms} ms of simulated time before the last state sent")
    assert 0 <= lost_ms <= LOG_LOSS_MAX_MS
    assert last._timestamp <= killed


def test_non_finite_actuator_commands_stop_their_rotor_and_are_counted(tmp_path):
    """A controller that sends NaN or ±inf rotor commands: the plant applies 0 N on those rotors
    (their safe output), counts each such step, and its state stays finite."""
    import json
    import math

    import numpy as np

    from autopilot.codec import Codec
    from autopilot.udp import UdpEndpoint, wait_readable
    from sitl.supervisor import ENDPOINT, Child, python_module

    summary, samples = tmp_path / "plant.json", tmp_path / "plant.npz"
    plant = Child("sitl-plant", python_module(
        "sitl_plant", "--scenario", "seed", "--port", "0", "--duration", "0.2", "--summary",
        str(summary), "--samples", str(samples)), echo=False)
    ap = UdpEndpoint("127.0.0.1", 0)
    codec = Codec(1, 1)
    bad = [math.nan, math.inf, -math.inf]
    sent_bad = 0
    try:
        m = plant.wait_for_line(r"waiting for the flight controller on " + ENDPOINT)
        peer = (m.group(1), int(m.group(2)))
        ap.send(codec.encode_heartbeat(), peer)
        deadline = time.monotonic() + 30.0
        answered: set[int] = set()
        while plant.alive() and time.monotonic() < deadline:
            if not wait_readable([ap], 0.2):
                continue
            got = ap.recv()
            if got is None:
                continue
            for msg in codec.parse(got[0]):
                if msg.get_type() != "ODOMETRY":
                    continue
                stamp, _ = Codec.decode_odometry(msg)
                k = stamp // 2000  # attitude tick at 500 Hz
                controls = [0.3] * 4
                if k % 10 < 3:  # 30 % of the steps carry a non-finite command on one rotor
                    controls[k % 4] = bad[k % 3]
                    if stamp not in answered and k < 100:  # the plant stops at tick 100:
                        sent_bad += 1                      # that answer is never applied
                answered.add(stamp)
                ap.send(codec.encode_actuators(stamp, controls, True, lockstep=True), peer)
        assert plant.wait(timeout_s=30.0) == 0
    finally:
        plant.stop()
        ap.close()
    counters = json.loads(summary.read_text())
    assert sent_bad > 0 and counters["bad_actuators"] == sent_bad
    state = np.load(samples)
    assert np.all(np.isfinite(state["position_m"])) and np.all(np.isfinite(state["attitude"]))
    # The stopped rotor gives 0 N: the seed's ideal actuators apply the sum of the rotor
    # thrusts, so a step with one rotor stopped and three at 0.3 has exactly 3/4 of the u1 of a
    # step with all four at 0.3 (full thrust on the bad rotor would give (3 x 0.3 + 1) / 1.2).
    # Sample k + 1 holds the wrench applied over step k (the plant records before it steps).
    thrust = state["thrust_N"]
    ticks = state["time_usec"] // 2000
    assert np.array_equal(ticks, np.arange(len(ticks)))
    good = [thrust[k + 1] for k in range(len(ticks) - 1) if k % 10 >= 3]
    stopped = [thrust[k + 1] for k in range(len(ticks) - 1) if k % 10 < 3]
    assert len(stopped) == sent_bad and good
    assert np.ptp(good) <= 1e-12 * good[0]  # every good step the same four commands
    assert np.allclose(stopped, 0.75 * good[0], rtol=1e-12, atol=0.0), (stopped[:3], good[0])
