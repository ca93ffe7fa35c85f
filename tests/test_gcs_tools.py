"""The ``gcs`` subcommands as real processes against a real SITL pair (ground start).

Each pair runs the ``ground`` scenario (landed, disarmed, at the origin) on ephemeral ports at
4× real time; every ``gcs`` call is ``udpout`` to the autopilot's bound ground-station port, so
no fixed port is used. Every wait is bounded (subprocess timeouts, ``--timeout``), nothing
sleeps for a fixed time, and every process is stopped in a ``finally``.
"""

import json
import math
import queue
import re
import signal
import struct
import subprocess
import sys
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from autopilot.codec import Codec
from autopilot.gcs_server import PEER_TIMEOUT_S
from autopilot.udp import GCS_LOCAL_PORT_BASE, GCS_REMOTE_PORT_BASE, UdpEndpoint, wait_readable
from gcs_tools.cli import build_parser
from gcs_tools.client import (Vehicle, decode_param_value, default_master, encode_param_value,
                              enum_name, format_param, open_link)
from sitl.supervisor import Child, Pair, python_module
from tests.helpers import free_instance

SCENARIO = "ground_truth"
SPEED = 4.0
RUN_TIMEOUT_S = 90.0      # wall-clock bound on one gcs process
GCS_TIMEOUT_S = "20"      # the gcs --timeout: bound on each of its waits
INT32 = mavlink2.MAV_PARAM_TYPE_INT32
REAL32 = mavlink2.MAV_PARAM_TYPE_REAL32

SUBCOMMANDS = [["watch"], ["arm"], ["disarm"], ["mode"], ["takeoff"], ["land"], ["param"],
               ["param", "list"], ["param", "get"], ["param", "set"], ["lissajous"],
               ["record"], ["report"]]


def start_pair(data_dir, scenario: str = SCENARIO) -> Pair:
    """A ground-start pair on free ports, its parameters in ``data_dir`` (so a set never
    outlives the test), no telemetry log."""
    return Pair(scenario, speed=SPEED, plant_port=0, gcs_port=0, gcs_remote="none",
                api_port=0, api_remote="none", data_dir=str(data_dir),
                autopilot_extra=["--no-log"], echo=False)


@pytest.fixture
def pair(tmp_path):
    p = start_pair(tmp_path)
    try:
        yield p
    finally:
        p.stop()


@pytest.fixture(scope="module")
def shared_pair(tmp_path_factory):
    """For tests that only look (watch, param list/get): one pair for the module."""
    p = start_pair(tmp_path_factory.mktemp("shared_pair"))
    try:
        yield p
    finally:
        p.stop()


def master(p: Pair) -> str:
    host, port = p.gcs_address
    return f"udpout:{host}:{port}"


def gcs(*args: str, timeout_s: float = RUN_TIMEOUT_S) -> subprocess.CompletedProcess:
    """``python -m gcs_tools ARGS`` to completion; a hang fails the test (and kills it)."""
    return subprocess.run([sys.executable, "-m", "gcs_tools", *args], capture_output=True,
                          text=True, timeout=timeout_s, stdin=subprocess.DEVNULL)


def gcs_at(p: Pair, *args: str) -> subprocess.CompletedProcess:
    """A subcommand (``args[0]``, with ``param`` taking its action too) against pair ``p``."""
    n = 2 if args[0] == "param" else 1
    return gcs(*args[:n], "--master", master(p), "--timeout", GCS_TIMEOUT_S, *args[n:])


def explain(out: subprocess.CompletedProcess) -> str:
    return f"status {out.returncode}\nstdout:\n{out.stdout}\nstderr:\n{out.stderr}"


def param_value(p: Pair, name: str) -> str:
    out = gcs_at(p, "param", "get", name)
    assert out.returncode == 0, explain(out)
    m = re.search(rf"^{name} = (\S+)$", out.stdout, re.M)
    assert m, explain(out)
    return m.group(1)


# --- without a vehicle -------------------------------------------------------------------------

@pytest.mark.parametrize("sub", SUBCOMMANDS, ids=" ".join)
def test_every_subcommand_has_help_with_examples(sub):
    out = gcs(*sub, "--help", timeout_s=60)
    assert out.returncode == 0, explain(out)
    assert "examples:" in out.stdout
    if sub not in (["param"], ["record"], ["report"]):
        assert "--master" in out.stdout and "--timeout" in out.stdout
    if sub == ["record"]:
        assert "--master" in out.stdout and "--duration" in out.stdout


def test_top_level_help_lists_the_subcommands():
    out = gcs("--help", timeout_s=60)
    assert out.returncode == 0, explain(out)
    for name in ("watch", "arm", "disarm", "mode", "takeoff", "land", "param", "lissajous"):
        assert name in out.stdout


@pytest.mark.parametrize("args", [
    ["arm", "--master", "tcp:127.0.0.1:5760"],
    ["mode", "SPORT", "--master", "udpout:127.0.0.1:9"],
    ["param", "get", "A_NAME_LONGER_THAN_16", "--master", "udpout:127.0.0.1:9"],
    ["param", "set", "SMC_K1", "three", "--master", "udpout:127.0.0.1:9"],
    ["takeoff", "--alt", "-1", "--master", "udpout:127.0.0.1:9"],
    ["watch", "--count", "0", "--master", "udpout:127.0.0.1:9"],
    ["lissajous", "--telemetry-rate", "0", "--master", "udpout:127.0.0.1:9"],
    ["lissajous", "--rate", "200", "--telemetry-rate", "1", "--master", "udpout:127.0.0.1:9"],
    ["arm", "--bogus"],
], ids=lambda a: " ".join(a[:3]))
def test_usage_errors_exit_2(args):
    out = gcs(*args, timeout_s=60)
    assert out.returncode == 2, explain(out)
    assert "error" in out.stderr


def test_a_silent_vehicle_times_out_with_status_1():
    mute = UdpEndpoint("127.0.0.1", 0)  # bound, never answers
    try:
        host, port = mute.address
        out = gcs("arm", "--master", f"udpout:{host}:{port}", "--timeout", "1", timeout_s=60)
    finally:
        mute.close()
    assert out.returncode == 1, explain(out)
    assert "no vehicle heartbeat heard within 1 s" in out.stderr


def test_integer_params_travel_bytewise_as_px4_sends_them():
    raw = encode_param_value(4, INT32)
    assert struct.pack("<f", raw) == struct.pack("<i", 4)
    assert decode_param_value(raw, INT32) == 4
    assert decode_param_value(encode_param_value(-7, INT32), INT32) == -7
    assert decode_param_value(encode_param_value(3.0, INT32), INT32) == 3
    assert decode_param_value(2.5, REAL32) == 2.5
    assert format_param(decode_param_value(0.1, REAL32), REAL32) == "0.1"
    assert format_param(2.0, REAL32) == "2.0"
    with pytest.raises(ValueError):
        encode_param_value(2.5, INT32)
    with pytest.raises(ValueError):
        encode_param_value(2**31, INT32)
    assert enum_name("MAV_RESULT", mavlink2.MAV_RESULT_DENIED) == "DENIED"


class LossyParamVehicle:
    """A stand-in vehicle whose PARAM_REQUEST_LIST answer loses one PARAM_VALUE: only a
    re-request by index completes the list. Answers every message with a HEARTBEAT."""

    PARAMS = [("A_GAIN", 1.5, REAL32), ("B_COUNT", 7, INT32), ("C_GAIN", 0.25, REAL32)]
    LOST = 1

    def __init__(self) -> None:
        self.endpoint = UdpEndpoint("127.0.0.1", 0)
        self.codec = Codec(1, mavlink2.MAV_COMP_ID_AUTOPILOT1)
        self.mav = self.codec._mav
        self.read_by_index: list[int] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _value(self, index: int) -> bytes:
        name, value, kind = self.PARAMS[index]
        return self.codec._pack(self.mav.param_value_encode(
            name.encode(), encode_param_value(value, kind), kind, len(self.PARAMS), index))

    def _run(self) -> None:
        while not self.stop.is_set():
            if not wait_readable([self.endpoint], 0.05):
                continue
            got = self.endpoint.recv()
            while got is not None:
                data, addr = got
                for msg in self.codec.parse(data):
                    out = self.codec.encode_heartbeat(autopilot=mavlink2.MAV_AUTOPILOT_PX4)
                    if msg.get_type() == "PARAM_REQUEST_LIST":
                        out += b"".join(self._value(i) for i in range(len(self.PARAMS))
                                        if i != self.LOST)
                    elif msg.get_type() == "PARAM_REQUEST_READ" and msg.param_index >= 0:
                        self.read_by_index.append(msg.param_index)
                        out += self._value(msg.param_index)
                    self.endpoint.send(out, addr)
                got = self.endpoint.recv()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=5)
        self.endpoint.close()


def test_param_list_re_requests_a_lost_value_by_index():
    fake = LossyParamVehicle()
    try:
        host, port = fake.endpoint.address
        out = gcs("param", "list", "--json", "--master", f"udpout:{host}:{port}",
                  "--timeout", "10", timeout_s=60)
    finally:
        fake.close()
    assert out.returncode == 0, explain(out)
    assert json.loads(out.stdout) == {"A_GAIN": 1.5, "B_COUNT": 7, "C_GAIN": 0.25}
    assert fake.read_by_index and set(fake.read_by_index) == {LossyParamVehicle.LOST}


class ClockVehicle:
    """A stand-in vehicle for `gcs lissajous`: once the gcs has talked to it, it shows its clock
    by LOCAL_POSITION_NED every 20 ms of vehicle time at ``speed`` times real time, from 0 to
    ``last_ms``, and then no more (the datagram of the final time lost, the simulation stopped)
    while its 1 Hz HEARTBEAT goes on; with ``later_ms``, 0.2 s after that one SYSTEM_TIME of
    that time (a vehicle still running, whose state datagram at the end was lost). With
    ``jump = (at_ms, pause_s, to_ms)``, after its clock message of at_ms it is silent for
    pause_s of wall time and then goes on from to_ms. It ACKs every COMMAND_LONG as accepted,
    and keeps the stamps of the targets it gets and the arrival time of every message."""

    def __init__(self, last_ms: int, later_ms: int | None = None, speed: float = 2.0,
                 jump: tuple[int, float, int] | None = None) -> None:
        self.endpoint = UdpEndpoint("127.0.0.1", 0)
        self.codec = Codec(1, mavlink2.MAV_COMP_ID_AUTOPILOT1)
        self.last_ms, self.later_ms, self.speed = last_ms, later_ms, speed
        self.jump = jump
        self.target_ms: list[int] = []
        self.arrivals: list[tuple[float, str]] = []  # (monotonic s, message type) of each
        self.stopped_at: float | None = None   # monotonic s of the last clock message
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        peer, clock_ms, next_clock, next_hb, later_at = None, 0, 0.0, 0.0, None
        while not self.stop.is_set():
            now = time.monotonic()
            if peer is not None:
                if now >= next_hb:
                    self.endpoint.send(self.codec.encode_heartbeat(
                        autopilot=mavlink2.MAV_AUTOPILOT_PX4), peer)
                    next_hb = now + 1.0
                if clock_ms <= self.last_ms and now >= next_clock:
                    self.endpoint.send(self.codec.encode_local_position_ned(
                        clock_ms, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), peer)
                    if clock_ms == self.last_ms:
                        self.stopped_at = time.monotonic()
                        later_at = self.stopped_at + 0.2
                    clock_ms += 20
                    next_clock = now + 0.020 / self.speed
                    if self.jump is not None and clock_ms - 20 == self.jump[0]:
                        next_clock += self.jump[1]
                        clock_ms = self.jump[2]
                if self.later_ms is not None and later_at is not None and now >= later_at:
                    self.endpoint.send(self.codec.encode_system_time(0, self.later_ms), peer)
                    later_at = None
            if not wait_readable([self.endpoint], 0.005):
                continue
            while (got := self.endpoint.recv()) is not None:
                data, peer = got
                for msg in self.codec.parse(data):
                    kind = msg.get_type()
                    self.arrivals.append((time.monotonic(), kind))
                    if kind == "SET_POSITION_TARGET_LOCAL_NED":
                        self.target_ms.append(msg.time_boot_ms)
                    elif kind == "COMMAND_LONG":  # mode, arm: accepted
                        self.endpoint.send(self.codec.encode_command_ack(
                            msg.command, mavlink2.MAV_RESULT_ACCEPTED, msg.get_srcSystem(),
                            msg.get_srcComponent()), peer)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=5)
        self.endpoint.close()


def fly_lissajous_at(fake: ClockVehicle, duration_s: str) -> tuple[subprocess.CompletedProcess,
                                                                  float]:
    """`gcs lissajous` from t = 0 against ``fake``: (its result, wall s from the fake's last
    clock message to the gcs's exit). A hang fails the test (subprocess timeout)."""
    host, port = fake.endpoint.address
    try:
        out = gcs("lissajous", "--master", f"udpout:{host}:{port}", "--t0", "0", "--duration",
                  duration_s, "--timeout", "10", timeout_s=30)
        ended = time.monotonic()
    finally:
        fake.close()
    assert fake.stopped_at is not None, explain(out)
    return out, ended - fake.stopped_at


def test_lissajous_ends_when_the_telemetry_of_its_final_time_is_lost():
    """The vehicle's clock stops 20 ms short of the end (that datagram lost) while its
    heartbeats keep it heard: `gcs lissajous` ends END_CLOCK_WAIT_S after the clock stood
    still, every target sent, status 0 (before, it waited for ever)."""
    from gcs_tools.commands import END_CLOCK_WAIT_S
    fake = ClockVehicle(last_ms=980)
    out, after_s = fly_lissajous_at(fake, "1")
    assert out.returncode == 0, explain(out)
    assert "clock stood still at t = 0.980 s" in out.stdout, explain(out)
    assert max(fake.target_ms) == 1000      # the stream went to its end
    print(f"lost final telemetry: gcs exited {after_s:.2f} s after the vehicle's clock stopped")
    assert END_CLOCK_WAIT_S - 0.05 <= after_s < END_CLOCK_WAIT_S + 5.0


def test_lissajous_ends_on_a_later_clock_message_than_its_lost_final_state():
    """The state at the end is lost but the vehicle runs on: a later SYSTEM_TIME (any message
    with the vehicle's time) ends the flight at once, as reached."""
    fake = ClockVehicle(last_ms=980, later_ms=1500)
    out, after_s = fly_lissajous_at(fake, "1")
    assert out.returncode == 0, explain(out)
    assert "stood still" not in out.stdout, explain(out)
    assert "vehicle at t = 1.500 s" in out.stdout, explain(out)
    assert max(fake.target_ms) == 1000


def test_lissajous_takeover_sends_a_target_just_before_the_switch_to_offboard():
    """PX4 enters OFFBOARD only with a target within the last 0.5 s (ours too: Commander.
    stream_alive). In the 0.5 s pre-stream, the vehicle's clock goes silent for 1.5 s and
    then jumps from 0.3 s to 1 s (what the gcs sees when a loaded host pauses it: the backlog
    drained in one read, no target sent in between): `gcs lissajous --takeover` sends one
    target again just before DO_SET_MODE, as MAVSDK's Offboard.start does, instead of
    switching 1.5 s of wall time (0.7 s of vehicle time) after its last target (refused)."""
    fake = ClockVehicle(last_ms=3000, jump=(300, 1.5, 1000))
    host, port = fake.endpoint.address
    try:
        out = gcs("lissajous", "--takeover", "--master", f"udpout:{host}:{port}", "--duration",
                  "1", "--timeout", "10", timeout_s=60)
    finally:
        fake.close()
    assert out.returncode == 0, explain(out)
    switch = next(i for i, (_t, kind) in enumerate(fake.arrivals) if kind == "COMMAND_LONG")
    before = [t for t, kind in fake.arrivals[:switch] if kind == "SET_POSITION_TARGET_LOCAL_NED"]
    gap_s = fake.arrivals[switch][0] - before[-1]
    print(f"takeover: the last target {gap_s * 1e3:.1f} ms before DO_SET_MODE")
    assert gap_s < 0.5, gap_s


# --- against a pair: looking --------------------------------------------------------------------

def test_watch_prints_count_lines(shared_pair):
    out = gcs_at(shared_pair, "watch", "--count", "3", "--rate", "10")
    assert out.returncode == 0, explain(out)
    lines = [line for line in out.stdout.splitlines() if line.startswith("t ")]
    assert len(lines) == 3, explain(out)
    for line in lines:
        assert "disarmed" in line and "ON_GROUND" in line, line
        assert re.search(r"pos \[(\s*[+-]\d+\.\d{3}){3}\] m", line), line
    times = [float(line.split()[1]) for line in lines]
    assert times == sorted(times) and times[-1] > times[0], lines  # the clock runs


def test_param_list_has_the_gains_and_px4_params(shared_pair):
    out = gcs_at(shared_pair, "param", "list")
    assert out.returncode == 0, explain(out)
    names = {line.split()[0] for line in out.stdout.splitlines() if line.strip()}
    assert {"SMC_K1", "MIS_TAKEOFF_ALT", "COM_OBL_RC_ACT"} <= names
    m = re.search(r"^(\d+) parameters$", out.stdout, re.M)
    assert m and int(m.group(1)) == len(out.stdout.splitlines()) - 1, explain(out)

    out = gcs_at(shared_pair, "param", "list", "--json")
    assert out.returncode == 0, explain(out)
    table = json.loads(out.stdout)
    assert "SMC_K1" in table and "MIS_TAKEOFF_ALT" in table
    assert table["COM_OBL_RC_ACT"] == 4 and isinstance(table["COM_OBL_RC_ACT"], int)  # bytewise
    assert table["MIS_TAKEOFF_ALT"] == pytest.approx(2.5)


def test_param_get_of_an_integer_and_of_an_unknown_name(shared_pair):
    assert param_value(shared_pair, "COM_OBL_RC_ACT") == "4"
    out = gcs_at(shared_pair, "param", "get", "NO_SUCH_PARAM")
    assert out.returncode == 1, explain(out)
    assert "no PARAM_VALUE for NO_SUCH_PARAM" in out.stderr
    assert re.search(r"^vehicle: .*NO_SUCH_PARAM", out.stdout, re.M), explain(out)
    out = gcs_at(shared_pair, "param", "set", "NO_SUCH_PARAM", "1")
    assert out.returncode == 1 and "no PARAM_VALUE for NO_SUCH_PARAM" in out.stderr, explain(out)


def test_a_udpout_link_hears_only_the_vehicle_it_calls(shared_pair):
    """Another vehicle (system 1 too) that once had a peer on the port this link now has keeps
    sending to it: its datagrams are dropped and counted, never taken for this vehicle's."""
    with Vehicle(master(shared_pair), echo=None) as vehicle:
        stray = UdpEndpoint("127.0.0.1", 0)
        other = Codec(1, mavlink2.MAV_COMP_ID_AUTOPILOT1)
        try:
            frames = (other.encode_heartbeat(autopilot=mavlink2.MAV_AUTOPILOT_PX4)
                      + other._pack(other._mav.param_value_encode(
                          b"SMC_K1", 99.0, REAL32, 1, 0)))
            for _ in range(5):  # waiting in the socket before the vehicle's answer comes
                stray.send(frames, vehicle.endpoint.address)
            assert wait_readable([vehicle.endpoint], 2.0)
            got = vehicle.param_get("SMC_K1", timeout_s=float(GCS_TIMEOUT_S))
        finally:
            stray.close()
    assert got.value == pytest.approx(2.0) and vehicle.peer == shared_pair.gcs_address
    assert vehicle.strays >= 5


# --- against a pair: changing it -----------------------------------------------------------------

def test_param_set_round_trip_and_a_refused_set(pair):
    before = param_value(pair, "SMC_K1")
    out = gcs_at(pair, "param", "set", "SMC_K1", "3.0")
    assert out.returncode == 0, explain(out)
    assert "SMC_K1 = 3.0" in out.stdout
    assert param_value(pair, "SMC_K1") == "3.0"
    assert before != "3.0"

    out = gcs_at(pair, "param", "set", "SMC_K1", "1e9")
    assert out.returncode == 1, explain(out)
    assert "refused: SMC_K1 stays 3.0" in out.stdout
    assert param_value(pair, "SMC_K1") == "3.0"


def wait_disarmed(p: Pair, timeout_s: float) -> None:
    with Vehicle(master(p), echo=None) as vehicle:
        vehicle.wait_heartbeat(timeout_s)
        vehicle.wait_until(lambda: not vehicle.armed, timeout_s, "still armed")


def allow_slow_takeoff(p: Pair) -> None:
    """At 4× real time PX4's preflight auto-disarm (COM_DISARM_PRFLT, 10 s) is 2.5 s of wall
    clock, which a loaded machine can spend starting the next gcs process."""
    out = gcs_at(p, "param", "set", "COM_DISARM_PRFLT", "60")
    assert out.returncode == 0, explain(out)


def test_arm_takeoff_offboard_refused_land_disarmed(pair):
    allow_slow_takeoff(pair)
    out = gcs_at(pair, "mode", "POSCTL")
    assert out.returncode == 0 and "mode POSCTL: ACCEPTED" in out.stdout, explain(out)

    out = gcs_at(pair, "arm")
    assert out.returncode == 0 and "arm: ACCEPTED" in out.stdout, explain(out)

    out = gcs_at(pair, "takeoff", "--alt", "1.5", "--wait")
    assert out.returncode == 0, explain(out)
    assert "takeoff: ACCEPTED" in out.stdout
    m = re.search(r"takeoff: at (\d+\.\d+) m", out.stdout)  # printed to 0.01 m
    assert m and abs(float(m.group(1)) - 1.5) <= 0.21, explain(out)

    out = gcs_at(pair, "watch", "--count", "1")
    assert out.returncode == 0 and " armed" in out.stdout and "IN_AIR" in out.stdout, \
        explain(out)

    out = gcs_at(pair, "mode", "OFFBOARD")  # no setpoint stream: PX4 refuses
    assert out.returncode == 1, explain(out)
    assert "mode OFFBOARD: DENIED" in out.stdout
    assert re.search(r"^vehicle: .*[Oo]ffboard", out.stdout, re.M), explain(out)

    out = gcs_at(pair, "disarm")  # in the air, not forced: refused
    assert out.returncode == 1 and "disarm: DENIED" in out.stdout, explain(out)

    out = gcs_at(pair, "land", "--wait")
    assert out.returncode == 0, explain(out)
    assert "land: ACCEPTED" in out.stdout
    assert re.search(r"land: (disarmed|on the ground)", out.stdout), explain(out)
    wait_disarmed(pair, 30.0)  # COM_DISARM_LAND after the landing is detected

    out = gcs_at(pair, "watch", "--count", "1")
    assert out.returncode == 0 and "disarmed" in out.stdout and "ON_GROUND" in out.stdout, \
        explain(out)


def test_takeoff_without_altitude_climbs_to_mis_takeoff_alt_and_force_disarm(pair):
    allow_slow_takeoff(pair)
    out = gcs_at(pair, "arm", "--force")
    assert out.returncode == 0 and "arm: ACCEPTED" in out.stdout, explain(out)
    out = gcs_at(pair, "takeoff", "--wait")
    assert out.returncode == 0, explain(out)
    m = re.search(r"takeoff: at (\d+\.\d+) m", out.stdout)
    assert m and abs(float(m.group(1)) - 2.5) <= 0.21, explain(out)  # MIS_TAKEOFF_ALT
    out = gcs_at(pair, "land")
    assert out.returncode == 0 and "land: ACCEPTED" in out.stdout, explain(out)
    out = gcs_at(pair, "disarm", "--force")
    assert out.returncode == 0 and "disarm: ACCEPTED" in out.stdout, explain(out)


def test_takeoff_while_disarmed_is_refused_with_a_reason(pair):
    out = gcs_at(pair, "takeoff", "--alt", "1.0")
    assert out.returncode == 1, explain(out)
    assert "takeoff: DENIED" in out.stdout
    assert re.search(r"^vehicle: ", out.stdout, re.M), explain(out)


def test_lissajous_takeover_switches_to_offboard_arms_and_flies(pair):
    out = gcs_at(pair, "lissajous", "--takeover", "--duration", "4", "--z-direction", "up",
                 "--origin", "0,0,-2")
    assert out.returncode == 0, explain(out)
    assert "lissajous: mode OFFBOARD: ACCEPTED" in out.stdout
    assert "lissajous: arm: ACCEPTED" in out.stdout
    assert re.search(r"gcs: sent \d+ targets", out.stdout), explain(out)


def clock_periods_ms(address, count: int = 6, timeout_s: float = 20.0) -> dict[str, set[int]]:
    """The steps of ``time_boot_ms`` (ms of vehicle time) between consecutive LOCAL_POSITION_NED
    and between consecutive ATTITUDE_QUATERNION a new peer hears on the link at ``address``."""
    host, port = address
    stamps: dict[str, list[int]] = {"LOCAL_POSITION_NED": [], "ATTITUDE_QUATERNION": []}
    with Vehicle(f"udpout:{host}:{port}", echo=None) as v:
        deadline = time.monotonic() + timeout_s
        while min(map(len, stamps.values())) < count and time.monotonic() < deadline:
            for msg in v.pump(0.1):
                if msg.get_type() in stamps:
                    stamps[msg.get_type()].append(msg.time_boot_ms)
    assert min(map(len, stamps.values())) >= count, stamps
    return {kind: {b - a for a, b in zip(s, s[1:])} for kind, s in stamps.items()}


def test_lissajous_telemetry_rate_slows_its_links_clock_streams_and_no_other_link(pair):
    """``gcs lissajous --telemetry-rate 10`` on the offboard-API link (as ``sitl demo`` flies
    it): the vehicle accepts both rates, the script flies to its end on a clock heard every
    100 ms, and that link then streams LOCAL_POSITION_NED and ATTITUDE_QUATERNION at 10 Hz of
    vehicle time, while the ground-station link keeps its 50 Hz (a rate is the link's, as
    PX4's is its MAVLink instance's)."""
    assert clock_periods_ms(pair.api_address) == {"LOCAL_POSITION_NED": {20},
                                                  "ATTITUDE_QUATERNION": {20}}
    host, port = pair.api_address
    out = gcs("lissajous", "--master", f"udpout:{host}:{port}", "--timeout", GCS_TIMEOUT_S,
              "--duration", "1", "--telemetry-rate", "10")
    assert out.returncode == 0, explain(out)
    assert "lissajous: LOCAL_POSITION_NED at 10 Hz: ACCEPTED" in out.stdout, explain(out)
    assert "lissajous: ATTITUDE_QUATERNION at 10 Hz: ACCEPTED" in out.stdout, explain(out)
    assert "gcs: sent 51 targets" in out.stdout, explain(out)   # t0 .. t0 + 1 s at 50 Hz
    assert clock_periods_ms(pair.api_address) == {"LOCAL_POSITION_NED": {100},
                                                  "ATTITUDE_QUATERNION": {100}}
    assert clock_periods_ms(pair.gcs_address) == {"LOCAL_POSITION_NED": {20},
                                                  "ATTITUDE_QUATERNION": {20}}


SEED_CLAIM_M = 1.0e-3   # the seed: position error of the order of 1e-3 m after 2-3 s
LARGEST_ERROR = re.compile(r"largest tracking error after the first 3 s \(from telemetry\): "
                           r"(\d+\.\d+) mm")


@pytest.fixture
def seed_ground_pair(tmp_path):
    p = start_pair(tmp_path, "seed_ground")
    try:
        yield p
    finally:
        p.stop()


def test_lissajous_takeover_from_a_hover_tracks_within_the_seed_claim(seed_ground_pair):
    """In the seed's idealized world (`seed_ground`: ideal actuator, no envelope; on the
    rotor vehicle of `ground` the same flight measured 3.1 mm, an open question in issue 11).
    The README's flight: arm, take off to MIS_TAKEOFF_ALT, then `gcs lissajous --takeover
    --origin 0,0,-2.5 --z-direction up`: after the first 3 s the vehicle stays within the
    seed's 1 mm of the trajectory (what `gcs lissajous` prints, from the telemetry). Measured
    0.534-0.536 mm for this 8 s flight at 4x real time (0.553 mm over the README's 20 s at 1x),
    so a tracking twice as bad fails. (From the ground, as the test above flies, the climb's
    transient is still on at 3 s: 4.3-4.4 mm.)"""
    pair = seed_ground_pair
    allow_slow_takeoff(pair)
    out = gcs_at(pair, "arm")
    assert out.returncode == 0 and "arm: ACCEPTED" in out.stdout, explain(out)
    out = gcs_at(pair, "takeoff", "--wait")
    assert out.returncode == 0 and "takeoff: ACCEPTED" in out.stdout, explain(out)
    out = gcs_at(pair, "lissajous", "--takeover", "--duration", "8", "--z-direction", "up",
                 "--origin", "0,0,-2.5")
    assert out.returncode == 0, explain(out)
    assert "lissajous: mode OFFBOARD: ACCEPTED" in out.stdout, explain(out)
    m = LARGEST_ERROR.search(out.stdout)
    assert m, explain(out)
    largest_m = float(m.group(1)) / 1000.0
    print(f"takeover from a hover: largest tracking error after 3 s {largest_m * 1e3:.3f} mm")
    assert 0.0 < largest_m <= SEED_CLAIM_M, explain(out)


def worst_error_m(p: Pair, window_s: float, timeout_s: float = 60.0) -> tuple[float, float]:
    """Listen to the vehicle for ``window_s`` of its time; return (largest ‖p − target‖ over
    messages with equal stamps, vehicle time at the end)."""
    endpoint = UdpEndpoint("127.0.0.1", 0)
    codec = Codec(255, 190)
    positions: dict[int, tuple] = {}
    targets: dict[int, tuple] = {}
    start_ms = end_ms = None
    try:
        endpoint.send(codec.encode_heartbeat(type=mavlink2.MAV_TYPE_GCS,
                                             autopilot=mavlink2.MAV_AUTOPILOT_INVALID),
                      p.gcs_address)
        deadline = time.monotonic() + timeout_s
        while end_ms is None or start_ms is None or end_ms - start_ms < window_s * 1000:
            assert time.monotonic() < deadline, "the vehicle's clock did not advance"
            if not wait_readable([endpoint], 0.5):
                continue
            got = endpoint.recv()
            if got is None:
                continue
            for msg in codec.parse(got[0]):
                if msg.get_type() == "LOCAL_POSITION_NED":
                    ms, pos, _ = Codec.decode_local_position_ned(msg)
                    positions[ms] = pos
                    start_ms = ms if start_ms is None else start_ms
                    end_ms = ms
                elif msg.get_type() == "POSITION_TARGET_LOCAL_NED":
                    targets[msg.time_boot_ms] = (msg.x, msg.y, msg.z)
    finally:
        endpoint.close()
    errors = [math.dist(positions[ms], targets[ms]) for ms in positions if ms in targets]
    assert len(errors) > 10
    return max(errors), end_ms / 1000.0


def test_param_set_of_a_gain_changes_the_flight_and_a_refused_set_does_not(tmp_path):
    """The seed flown onboard (OFFBOARD, seed disturbances): ρ1 = 0 removes the switching
    term, and the disturbance shows in the error; a refused set leaves the flight alone.
    Every window is of the vehicle's time (its telemetry's clock): the pair runs at SPEED."""
    p = Pair("seed", speed=SPEED, plant_port=0, gcs_port=0, gcs_remote="none",
             data_dir=str(tmp_path), autopilot_extra=["--no-log", "--onboard-trajectory"],
             echo=False)
    try:
        worst_error_m(p, 4.0)                      # the initial transient (3 s)
        tuned, _ = worst_error_m(p, 2.0)
        assert tuned < 1e-3                        # the seed's claim, over UDP telemetry
        refused = gcs_at(p, "param", "set", "SMC_K1", "1e9")
        assert refused.returncode == 1 and "refused" in refused.stdout, explain(refused)
        after_refusal, _ = worst_error_m(p, 2.0)
        assert after_refusal < 1e-3
        out = gcs_at(p, "param", "set", "SMC_RHO1", "0")
        assert out.returncode == 0 and "SMC_RHO1 = 0" in out.stdout, explain(out)
        worst_error_m(p, 2.0)                      # let the new gain settle in
        detuned, _ = worst_error_m(p, 2.0)
        assert detuned > 10 * tuned, (tuned, detuned)
    finally:
        p.stop()


def test_record_then_report_as_a_user_runs_them(tmp_path):
    """`gcs record` a flight (as its own process, udpout to the autopilot), then `gcs report`
    it: the seed's pictures and claims from the recorded telemetry. `gcs record --duration`
    is wall time: 2 s at SPEED (4x) is the same 8 s of flight as 4 s at 2x."""
    p = Pair("seed", speed=SPEED, plant_port=0, gcs_port=0, gcs_remote="none",
             data_dir=str(tmp_path / "data"), autopilot_extra=["--no-log", "--onboard-trajectory"],
             echo=False)
    try:
        log = tmp_path / "flight.tlog"
        rec = gcs("record", str(log), "--master", master(p), "--duration", repr(8.0 / SPEED))
        assert rec.returncode == 0 and "recorded" in rec.stdout, explain(rec)
    finally:
        p.stop()
    out = gcs("report", str(log), "--out", str(tmp_path / "report"), "--window", "all")
    assert out.returncode == 0, explain(out)
    assert "| `max_pos_err_after_3s_m` |" in out.stdout
    for name in ("path_3d", "tracking_error", "attitude_error", "inputs", "rotors"):
        assert (tmp_path / "report" / f"{name}.png").read_bytes()[:4] == b"\x89PNG"
    claims = (tmp_path / "report" / "claims.md").read_text()
    assert "## Rotor commands" in claims and "From ACTUATOR_OUTPUT_STATUS (50 Hz" in claims


# --- the default link: side by side, past the peer timeout, across an autopilot restart ----------

def test_default_link_is_udpout_to_the_autopilot_for_every_command():
    """One default for every command, gcs record's included: udpout to 18570 + instance, from a
    port of its own, so any number open at once and 14550 + instance stays free."""
    assert default_master(3) == f"udpout:127.0.0.1:{GCS_LOCAL_PORT_BASE + 3}"
    for sub in (["watch"], ["arm"], ["param", "get", "X"], ["lissajous"], ["record", "f.tlog"]):
        args = build_parser().parse_args([*sub, "--instance", "3"])
        assert args.master is None and args.instance == 3  # main() uses default_master
    links = [open_link(default_master(3)) for _ in range(3)]
    try:
        ports = {endpoint.address[1] for endpoint, _ in links}
        assert len(ports) == 3 and GCS_REMOTE_PORT_BASE + 3 not in ports
        assert {peer for _, peer in links} == {("127.0.0.1", GCS_LOCAL_PORT_BASE + 3)}
    finally:
        for endpoint, _ in links:
            endpoint.close()


def _lines_until(child: Child, predicate, timeout_s: float, what: str) -> re.Match:
    """Read ``child``'s lines until ``predicate(line)`` returns a truthy value (returned)."""
    deadline = time.monotonic() + timeout_s
    while (remaining := deadline - time.monotonic()) > 0:
        try:
            line = child.lines.get(timeout=min(remaining, 0.2))
        except queue.Empty:
            assert child.alive(), f"{child.name} exited:\n{''.join(child.output)}"
            continue
        found = predicate(line)
        if found:
            return found
    raise AssertionError(f"{what} within {timeout_s:g} s; {child.name} printed:\n"
                         f"{''.join(child.output)[-3000:]}")


TLOG_POLL_S = 0.1  # gcs record flushes its log at least every 0.5 s


def _wait_logged(path, msg_type: str, timeout_s: float) -> None:
    """Until the .tlog at ``path`` (being written) holds a ``msg_type`` message."""
    from pymavlink import mavutil
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists():
            log = mavutil.mavlink_connection(str(path))
            try:
                if log.recv_match(type=msg_type) is not None:
                    return
            finally:
                log.close()
        time.sleep(TLOG_POLL_S)  # polling a file, bounded by the deadline
    raise AssertionError(f"no {msg_type} in {path} within {timeout_s:g} s")


def test_watch_and_record_keep_streaming_past_the_peer_timeout_and_an_autopilot_restart(
        tmp_path):
    """`gcs watch` and `gcs record` on their default link only listen; their 1 Hz heartbeats
    keep them peers for longer than PEER_TIMEOUT_S, and a restarted autopilot (same port)
    learns them again at their next heartbeat: both keep receiving, and exit 0 on Ctrl-C."""
    log = tmp_path / "listen.tlog"
    with free_instance() as instance:
        pair = Pair(SCENARIO, instance=instance, speed=1.0, data_dir=str(tmp_path / "data"),
                    autopilot_extra=["--no-log"], echo=False)
        listeners: list[Child] = []
        second = None
        try:
            flag = ["--instance", str(instance)]
            watch = Child("gcs watch", python_module("gcs_tools", "watch", *flag), echo=False)
            record = Child("gcs record", python_module("gcs_tools", "record", str(log), *flag),
                           echo=False)
            listeners = [watch, record]
            m = record.wait_for_line(r"sending to 127\.0\.0\.1:(\d+)")
            assert int(m.group(1)) == GCS_LOCAL_PORT_BASE + instance
            watch.wait_for_line(r"^t +\d+\.\d+ s ")
            _wait_logged(log, "LOCAL_POSITION_NED", RUN_TIMEOUT_S)  # both hear the first one
            pair.autopilot.proc.kill()                 # a crash: no goodbye
            pair.autopilot.wait(RUN_TIMEOUT_S)
            second = Child("autopilot", pair.autopilot.argv, echo=False)
            restart_t = float(pair.plant.wait_for_line(
                r"flight controller now at .* at t = ([\d.]+) s").group(1))
            restarted_at = time.monotonic()

            def fresh_line_after_the_timeout(line: str):
                m = re.match(r"^t +(\d+\.\d+) s ", line)
                return (m and float(m.group(1)) > restart_t and
                        time.monotonic() - restarted_at > PEER_TIMEOUT_S + 1.0)
            _lines_until(watch, fresh_line_after_the_timeout, RUN_TIMEOUT_S,
                         "no fresh status line a peer timeout after the restart")
            for child in listeners:
                child.proc.send_signal(signal.SIGINT)
                assert child.wait(RUN_TIMEOUT_S) == 0, "".join(child.output)
        finally:
            for child in (*listeners, second):
                if child is not None:
                    child.stop()
            pair.stop()
    from pymavlink import mavutil
    tlog = mavutil.mavlink_connection(str(log))
    stamps = []  # (wall s of the record, vehicle time_boot_ms) of every LOCAL_POSITION_NED
    while (msg := tlog.recv_match(type="LOCAL_POSITION_NED")) is not None:
        stamps.append((msg._timestamp, msg.time_boot_ms))
    after = [(wall, t_ms) for wall, t_ms in stamps if t_ms > restart_t * 1000.0]
    assert stamps[0][1] < restart_t * 1000.0 and after, "no telemetry on both sides of it"
    assert after[-1][0] - after[0][0] > PEER_TIMEOUT_S, "recording stopped within the timeout"
