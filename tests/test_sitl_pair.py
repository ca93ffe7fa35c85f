"""The SITL pair as real processes over real UDP sockets on loopback (ephemeral ports)."""

import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from autopilot.codec import Codec
from autopilot.udp import UdpEndpoint, wait_readable
from pymavlink.dialects.v20 import common as mavlink2
from sitl.demo import run_demo
from gcs_tools.metrics import SEED_CLAIMS
from sitl.supervisor import Child, Pair, pid_alive, python_module
from tests.helpers import free_instance

WAIT_S = 30.0


@pytest.fixture(scope="module")
def two_demos(tmp_path_factory):
    """The seed flown twice over UDP by `gcs lissajous`, as `sitl demo` does."""
    return [run_demo("seed", echo=False, workdir=tmp_path_factory.mktemp(f"demo{i}"))
            for i in range(2)]


def test_seed_over_udp_meets_the_seed_claims(two_demos):
    for metrics, _ in two_demos:
        assert metrics["transport"] == "udp"
        assert metrics["max_pos_err_after_3s_m"] <= 1.0e-3
        assert metrics["pos_err_below_1mm_from_s"] <= 3.0
        assert metrics["eta_err_below_1e-2_from_s"] <= 1.2
        assert metrics["tau_step_rms_after_3s_Nm"] <= 0.1
        assert all(c.passed(metrics) for c in SEED_CLAIMS)
        assert metrics["sim_time_s"] == pytest.approx(20.0)
        assert metrics["speed_factor"] > 1.0
        # t = 0 is held while gcs lissajous starts (a Python process: not instant), apart
        assert 0.0 < metrics["held_start_s"] < 60.0
        # A clean loopback link loses no datagram: the plant's resends are answered from the
        # autopilot's cache (counted needless) or made while it holds the state (counted
        # held), and those made before a loaded autopilot read a state it then held are shown
        # needless by the copies it acknowledged (PlantProcess._acknowledged; until then up to
        # 5 were allowed here, and one was counted once in a suite run on a loaded host). The
        # last step's late answers come after the flight: the plant waits for them
        # (PlantProcess.settle_resends).
        assert metrics["lost_datagrams"] == 0, metrics["lost_datagrams"]


def test_ground_station_streamed_runs_agree_within_a_micrometre(two_demos):
    (a, sa), (b, sb) = two_demos
    for key in ("max_pos_err_after_3s_m", "rms_pos_err_after_5s_m"):
        assert abs(a[key] - b[key]) <= 1e-6
    for key in ("pos_err_below_1mm_from_s", "eta_err_below_1e-2_from_s"):
        assert a[key] == pytest.approx(b[key], abs=0.01)
    n = min(len(sa["time_s"]), len(sb["time_s"]))
    assert np.max(np.abs(sa["position_m"][:n] - sb["position_m"][:n])) <= 1e-6


def test_sitl_demo_writes_the_log_and_the_report(tmp_path):
    """`sitl demo` as a user runs it: the figures, the telemetry log and the seed's pictures."""
    out = tmp_path / "demo"
    run = subprocess.run([sys.executable, "-m", "sitl.cli", "demo", "--quiet", "--out",
                          str(out)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "seed claims: all pass" in run.stdout
    from pymavlink import mavutil
    log = mavutil.mavlink_connection(str(out / "flight.tlog"))
    seen = set()
    while (msg := log.recv_match(blocking=False)) is not None:
        seen.add(msg.get_type())
    assert {"HEARTBEAT", "LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED", "DEBUG_VECT",
            "NAMED_VALUE_FLOAT"} <= seen
    for name in ("path_3d", "tracking_error", "attitude_error", "inputs"):
        assert (out / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    claims = (out / "claims.md").read_text()
    assert "| `max_pos_err_after_3s_m` |" in claims and "| fail |" not in claims
    import json
    assert json.loads((out / "metrics.json").read_text())["max_pos_err_after_3s_m"] <= 1e-3


def fly_onboard(tmp_path, name, speed, duration_s=1.0, reads=None):
    """Plant + autopilot flying the scenario's trajectory onboard (a source inside the
    lockstep); returns the plant's samples. ``reads``: a list that gets the autopilot's
    (datagrams read in one call, read after a wait on every link) from its stop line."""
    samples = tmp_path / f"{name}.npz"
    pair = Pair("seed", speed=speed, plant_port=0, gcs_port=0, gcs_remote="none",
                duration_s=duration_s, plant_extra=["--samples", str(samples)],
                autopilot_extra=["--onboard-trajectory"], echo=False)
    try:
        assert pair.plant.wait(timeout_s=120) == 0
    finally:
        pair.stop()
    if reads is not None:
        m = re.search(r"simulator link: (\d+) datagrams read in one call, (\d+) after a wait",
                      "".join(pair.autopilot.output))
        assert m, "".join(pair.autopilot.output)[-2000:]
        reads.extend(int(g) for g in m.groups())
    return np.load(samples)


def test_onboard_lockstep_runs_repeat_bit_for_bit_at_any_speed(tmp_path):
    """The same flight at full speed, where the autopilot reads the simulator link in one
    blocking call while the pair steps, and paced, where it waits on every link at each turn
    (AutopilotProcess.run): bit for bit."""
    fast_reads, paced_reads = [], []
    a = fly_onboard(tmp_path, "a", speed=0, reads=fast_reads)
    b = fly_onboard(tmp_path, "b", speed=0)
    c = fly_onboard(tmp_path, "c", speed=1, reads=paced_reads)
    assert len(a["time_usec"]) == 501
    for other in (b, c):
        assert np.array_equal(a["time_usec"], other["time_usec"])
        assert np.array_equal(a["position_m"], other["position_m"])
        assert np.array_equal(a["attitude"], other["attitude"])
    # at full speed most of the 500 states come by the blocking read (496 of 501 measured
    # alone); paced, by the wait on every link (0 of 501: the read comes only after a turn
    # that found its state already waiting, a late wake-up on a loaded machine)
    assert fast_reads[0] > 0.5 * sum(fast_reads) and sum(fast_reads) >= 500, fast_reads
    assert paced_reads[0] < 0.5 * sum(paced_reads) and sum(paced_reads) >= 500, paced_reads


def start_sitl(*extra):
    return Child("sitl", python_module("sitl.cli", "run", "--scenario", "seed",
                                       "--speed", "1", *extra), echo=False)


def sitl_pids(sitl):
    m = sitl.wait_for_line(r"sitl-plant pid (\d+), autopilot pid (\d+)", WAIT_S)
    return int(m.group(1)), int(m.group(2))


def wait_gone(pid, timeout_s=WAIT_S):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not pid_alive(pid):
            return True
        time.sleep(0.05)
    return False


def reap_zombie_free(pid):
    """True when ``pid`` is gone or a zombie (exited, waiting to be reaped by its parent)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


@pytest.mark.parametrize("victim", ["plant", "autopilot"])
def test_killing_either_process_stops_sitl_and_leaves_no_orphan(victim):
    sitl = start_sitl("--free-ports")
    try:
        plant_pid, ap_pid = sitl_pids(sitl)
        sitl.wait_for_line(r"pair running", WAIT_S)
        os.kill(plant_pid if victim == "plant" else ap_pid, signal.SIGKILL)
        code = sitl.wait(timeout_s=WAIT_S)
        assert code != 0
        assert any(re.search(r"(sitl-plant|autopilot) exited with status", line)
                   for line in sitl.output)
        for pid in (plant_pid, ap_pid):
            assert wait_gone(pid) or reap_zombie_free(pid)
    finally:
        sitl.stop()


def test_sigterm_to_sitl_stops_both_cleanly():
    sitl = start_sitl("--free-ports")
    try:
        plant_pid, ap_pid = sitl_pids(sitl)
        sitl.wait_for_line(r"pair running", WAIT_S)
        sitl.proc.send_signal(signal.SIGTERM)
        assert sitl.wait(timeout_s=WAIT_S) == 0
        assert any("stopped both processes" in line for line in sitl.output)
        for pid in (plant_pid, ap_pid):
            assert wait_gone(pid) or reap_zombie_free(pid)
    finally:
        sitl.stop()


def test_the_supervisor_never_waits_on_its_stop_event():
    """``sitl run``'s SIGTERM and SIGINT handlers set the stop event in the main thread, which
    also runs ``Pair.watch``. ``Event.wait`` holds the event's non-reentrant lock at moments,
    so a signal landing then would deadlock ``sitl`` in its handler's ``Event.set``.
    ``watch`` polls ``is_set`` instead, which takes no lock; here an event that refuses to be
    waited on stops it."""
    import threading
    from types import SimpleNamespace

    class NoWait(threading.Event):
        def wait(self, timeout=None):
            raise AssertionError("Pair.watch waited on the stop event")

    stop = NoWait()
    stopped = []
    pair = SimpleNamespace(children=lambda: [], stop=lambda: stopped.append(True))
    timer = threading.Timer(0.3, stop.set)
    timer.start()
    try:
        assert Pair.watch(pair, stop) == ("sitl", 0) and stopped == [True]
    finally:
        timer.cancel()


def test_each_process_notices_the_other_die():
    pair = Pair("seed", speed=1, plant_port=0, gcs_port=0, gcs_remote="none",
                plant_extra=["--link-timeout", "1.0"], echo=False)
    try:
        pair.plant.wait_for_line(r"flight controller at", WAIT_S)
        pair.autopilot.proc.kill()
        pair.plant.wait_for_line(r"flight controller link lost", WAIT_S)
        assert pair.plant.wait(timeout_s=WAIT_S) == 3
    finally:
        pair.stop()
    pair = Pair("seed", speed=1, plant_port=0, gcs_port=0, gcs_remote="none", echo=False)
    listener = UdpEndpoint("127.0.0.1", 0)
    try:
        pair.plant.wait_for_line(r"flight controller at", WAIT_S)
        # the lockstep runs (the autopilot has heard the plant) once its telemetry, sent from
        # its steps, comes to a ground station
        listener.send(Codec(255, 190).encode_heartbeat(type=mavlink2.MAV_TYPE_GCS),
                      pair.gcs_address)
        assert listen_telemetry(listener, Codec(255, 190), WAIT_S, until_any=True) == {1}
        pair.plant.proc.kill()
        pair.autopilot.wait_for_line(r"plant link lost", WAIT_S)
        assert pair.autopilot.alive()  # a flight controller reports; it does not crash
    finally:
        listener.close()
        pair.stop()


def listen_telemetry(endpoint, codec, seconds, until_any=False):
    """System ids heard (in LOCAL_POSITION_NED) on ``endpoint`` within ``seconds``, or, with
    ``until_any``, until the first one."""
    ids = set()
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and not (until_any and ids):
        if wait_readable([endpoint], 0.1):
            got = endpoint.recv()
            while got is not None:
                for msg in codec.parse(got[0]):
                    if msg.get_msgId() == mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                        ids.add(msg.get_srcSystem())
                got = endpoint.recv()
    return ids


def listen_all(endpoints, codec, seconds):
    """System ids heard (in LOCAL_POSITION_NED) on each of ``endpoints`` over the same
    ``seconds``."""
    ids = [set() for _ in endpoints]
    deadline = time.monotonic() + seconds
    while (left := deadline - time.monotonic()) > 0:
        ready = wait_readable(endpoints, min(left, 0.1))
        for endpoint, heard in zip(endpoints, ids):
            if endpoint not in ready:
                continue
            while (got := endpoint.recv()) is not None:
                heard.update(msg.get_srcSystem() for msg in codec.parse(got[0])
                             if msg.get_msgId() == mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    return ids


INSTANCE_ATTEMPTS = 5


def test_two_instances_side_by_side_without_crosstalk(tmp_path):
    """Instances shift every port and the system id (PX4's convention): each ground-station
    port (14550 + I) and each offboard-API port (14540 + I) hears only its own vehicle. The two
    instances are reserved as every fixed-port test reserves its own (``free_instance``: a lock
    per port, so no parallel test flies a pair whose port plan meets theirs, as instance I + 10's
    offboard-API remote 14540 + I + 10 meets instance I's ground-station remote 14550 + I), and
    their ports are free (below the ephemeral range, 32768 up, so no free-port socket of a
    parallel test takes one meanwhile); should a pair still lose a port race, the test tries
    other instances."""
    lost_race = None
    for _ in range(INSTANCE_ATTEMPTS):
        with free_instance(2) as base:
            listeners, pairs = [], []
            try:
                try:  # 14550 + I, 14540 + I, for I and I + 1: the ground stations listening
                    for i in (base, base + 1):
                        for port_base in (14550, 14540):
                            listeners.append(UdpEndpoint("127.0.0.1", port_base + i))
                    for instance in (base, base + 1):
                        pairs.append(Pair("seed", instance=instance, speed=1, echo=False,
                                          data_dir=str(tmp_path / str(instance))))
                except (OSError, RuntimeError) as exc:  # a port taken since it was checked
                    lost_race = exc
                    continue
                for pair, instance in zip(pairs, (base, base + 1)):
                    assert pair.sim_address[1] == 4560 + instance
                    assert pair.gcs_address[1] == 18570 + instance
                    assert pair.api_address[1] == 14580 + instance
                heard = listen_all(listeners, Codec(255, 190), 1.5)
                assert heard == [{base + 1}, {base + 1}, {base + 2}, {base + 2}]
                return
            finally:
                for pair in pairs:
                    pair.stop()
                for listener in listeners:
                    listener.close()
    pytest.fail(f"no instance with all its ports free in {INSTANCE_ATTEMPTS} attempts"
                f" (last: {lost_race})")


def test_gcs_lissajous_help_and_bad_master():
    out = subprocess.run([sys.executable, "-m", "gcs_tools", "lissajous", "--help"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "--z-direction" in out.stdout
    bad = subprocess.run([sys.executable, "-m", "gcs_tools", "lissajous", "--master", "tcp:x"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "expected udpout" in bad.stderr


def test_cpu_pinning_of_the_pair():
    """`--cpu auto` pins both processes to one CPU (instance % CPUs); a bad CPU is an error."""
    from sitl.supervisor import pick_cpu
    allowed = sorted(os.sched_getaffinity(0))
    assert pick_cpu("auto", 0) == allowed[0]
    assert pick_cpu("auto", len(allowed) + 1) == allowed[1 % len(allowed)]
    assert pick_cpu("none") is None and pick_cpu(None) is None
    with pytest.raises(ValueError, match="not one of the CPUs"):
        pick_cpu(max(allowed) + 1000)
    cpu = allowed[-1]
    pair = Pair("seed", speed=1, plant_port=0, gcs_port=0, gcs_remote="none", echo=False,
                cpu=cpu, autopilot_extra=["--no-log"])
    try:
        for child in pair.children():
            assert os.sched_getaffinity(child.proc.pid) == {cpu}
    finally:
        pair.stop()


PAUSE_S = 0.3


def test_a_paused_real_time_run_takes_up_its_schedule_instead_of_racing(tmp_path):
    """--speed 1: the autopilot paused (SIGSTOP) for 0.3 s; the plant then goes on at real time
    from where it was (one resync, about 0.3 s of lag), not 150 steps at full speed. Judged by
    the plant's own accounts, which hold on a loaded host too: the lag it took up is at least
    the pause, and the run's wall time is its simulated time plus that lag (a host that stalls
    the pair more adds resyncs and lag on both sides, never a difference)."""
    summary = tmp_path / "plant.json"
    pair = Pair("seed", speed=1, plant_port=0, gcs_port=0, gcs_remote="none", duration_s=1.5,
                plant_extra=["--summary", str(summary)],
                autopilot_extra=["--onboard-trajectory", "--no-log"], echo=False)
    try:
        pair.autopilot.wait_for_line(r"autopilot: parameters")
        pair.plant.wait_for_line(r"flight controller at")
        pid = pair.autopilot.proc.pid
        os.kill(pid, signal.SIGSTOP)
        try:
            time.sleep(PAUSE_S)  # the fault's length (a sleep never returns early), not a wait
        finally:
            os.kill(pid, signal.SIGCONT)
        assert pair.plant.wait(timeout_s=WAIT_S) == 0
    finally:
        pair.stop()
    import json
    counters = json.loads(summary.read_text())
    print(f"paused {PAUSE_S} s: plant {counters}; wall - sim - lag = "
          f"{counters['wall_time_s'] - counters['sim_time_s'] - counters['lag_s']:.4f} s")
    assert counters["sim_time_s"] == pytest.approx(1.5)
    assert counters["resyncs"] >= 1
    # the pause less a step in flight and MAX_LAG_S; measured 0.300 s alone, 0.72 s on a busy
    # host (nine more resyncs: the old upper bound of 0.8 s was nearly met)
    assert counters["lag_s"] >= PAUSE_S - 0.05
    # wall = simulated + lag, up to the last step's lateness (< MAX_LAG_S) and the time to
    # write the summary; measured 0.0000-0.0002 s, at 0.300 s and at 0.72 s of lag
    assert counters["wall_time_s"] == pytest.approx(counters["sim_time_s"] + counters["lag_s"],
                                                    abs=0.1)
    # the lost wall time is not made up (over the whole run: speed_factor leaves out the held
    # start, the wait for the first step's answer, which is where a pause right after the
    # greeting falls)
    assert counters["sim_time_s"] / counters["wall_time_s"] < 0.9
